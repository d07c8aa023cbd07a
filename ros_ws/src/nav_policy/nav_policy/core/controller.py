"""The navigation controller without the simulator: sensed wire shape + centerlines -> insertion and rotation.

:class:`NavigationController` is what :class:`~nav_policy.core.env.GuidewireNavEnv` wraps around the simulator,
taken out so that a node (``nav_policy_node``) can run it on the sensors of a real or simulated robot: per control
step it updates the paper's Omega (:class:`~nav_policy.core.observation.ObservationBuilder`) from the sensed
distal wire shape and the newest centerlines, asks the policy for the rotation, and asks the insertion driver
(:class:`~nav_policy.core.driver.InsertionDriver`) for the insertion speed, in the env's order:

    Omega_t = update(shape_t, centerlines_t, a_{t-1});  a_t = policy(Omega_t);  v_t = driver(tip_t, Omega_t)

and the rotation is ``a_t * max_rotation_rad_s`` unless the driver turns the wire itself (rotate on retract).
With ``ControllerConfig.learned`` (:mod:`.learned_insertion`) no driver runs: the policy's action
``[insertion, rotation]`` is the command, a new decision every ``action_repeat`` steps (the observation is updated
every step), as in the env; the device's safety layer is the device's, not the controller's.
Given the same shapes, centerlines and driver state it returns exactly the env's actions (tested).

Helpers for the node's inputs: :func:`sensed_shape` (the distal sensed length of a shape that may be shorter
than that, padded along the introducer) and :func:`identify_target` (which of the anatomy's targets a target
point is, the vessels moved or not).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .driver import DEFAULT_DRIVER, DriverConfig, InsertionDriver, driver_config
from .inference import deterministic_action
from .learned_insertion import LearnedInsertion, learned_vector
from .observation import Observation, ObservationBuilder, ObservationConfig
from .path_geometry import PathPolyline, wire_arc
from .shape_sources import SENSED_LENGTH_MM, distal_part


@dataclass(frozen=True)
class ControllerConfig:
    """``dt_s``: the control period (the Omega history and the driver's windows count steps of it; the policy
    was trained at 0.01 s). ``max_rotation_rad_s``: rotation of action 1 (the env's). ``sensed_length_mm``: the
    distal length of the wire the controller sees (the FBG's)."""

    dt_s: float = 0.01
    max_rotation_rad_s: float = 2.0 * math.pi
    driver: DriverConfig = field(default_factory=lambda: driver_config(DEFAULT_DRIVER))
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    sensed_length_mm: float = SENSED_LENGTH_MM
    #: None: the paper's interface (the policy rotates, ``driver`` inserts); else the policy inserts too
    learned: LearnedInsertion | None = None

    def __post_init__(self) -> None:
        for name in ('dt_s', 'max_rotation_rad_s', 'sensed_length_mm'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'ControllerConfig.{name} must be finite and > 0, got {v}')


@dataclass(frozen=True)
class ControlCommand:
    insertion_mm_s: float
    rotation_rad_s: float
    action: float                   # the policy's rotation action in [-1, 1] (in Omega even while the driver turns)
    observation: Observation
    driver_turning: bool            # the rotation is the driver's (rotate on retract), not the policy's
    insertion_action: float | None = None   # learned interface: the policy's insertion action in [-1, 1]


def policy_action(policy, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
    """The action of ``policy`` (an SB3 model, via ``predict``, or a callable ``obs -> action``) for ``obs``;
    deterministic SAC actions take :func:`~.inference.deterministic_action` (bit-identical, without predict's
    overhead)."""
    if hasattr(policy, 'predict'):
        if deterministic:
            return deterministic_action(policy, obs)
        return policy.predict(obs, deterministic=False)[0]
    return policy(obs)


class NavigationController:
    """Policy + insertion driver for one anatomy topology (a ``VesselTree``: branches, radii, targets).

    ``policy``: an SB3 model (``predict``) or a callable ``Omega -> action``; ``tip_length_mm``: the pre-curved
    tip length L of the wire in use. Call :meth:`start` at every episode (a new target, or the wire drawn back
    to the insertion point), then :meth:`step` once per control period."""

    def __init__(self, tree, tip_length_mm: float, policy, config: ControllerConfig = ControllerConfig()) -> None:
        if not (math.isfinite(tip_length_mm) and tip_length_mm > 0):
            raise ValueError('tip_length_mm must be > 0')
        self.tree, self.policy, self.config = tree, policy, config
        self.tip_length_mm = float(tip_length_mm)
        self.target: str | None = None
        self.steps = 0
        self._builder: ObservationBuilder | None = None
        self.driver: InsertionDriver | None = None
        self._action = 0.0
        self._a_insert = 0.0
        self._held: tuple[float, float, float, float] | None = None

    def start(self, target: str, rng: np.random.Generator) -> None:
        """A new episode towards ``target`` (a target name of the tree); ``rng`` drives the driver's speeds."""
        if target not in [t.name for t in self.tree.targets]:
            raise ValueError(f'target {target!r} is not in the anatomy {self.tree.name!r}')
        self.target = target
        self._builder = ObservationBuilder(self.tree, target, self.tip_length_mm, self.config.dt_s,
                                           self.config.observation)
        self.driver = InsertionDriver(self.config.driver, self.config.dt_s)
        self.driver.reset(rng)      # drawn in both interfaces, as the env does
        self._action = 0.0
        self._a_insert = 0.0
        self._held = None
        self.steps = 0

    @property
    def running(self) -> bool:
        return self._builder is not None

    def step(self, shape_mm: np.ndarray, centerline_points_mm: np.ndarray | None) -> ControlCommand:
        """One control step. ``shape_mm`` (K, 3): the sensed wire, proximal -> distal, at least the curved tip
        (:func:`sensed_shape`); ``centerline_points_mm`` (P, 3) in ``tree.all_points()`` order, or None when
        unchanged since the last step (the rest centerlines of the tree before any arrived). Raises
        ``ValueError`` on a malformed shape or centerlines (nothing of the controller's state changes then)."""
        if self._builder is None:
            raise RuntimeError('call start() before step()')
        shape = np.asarray(shape_mm, float)
        ob = self._builder.update(shape, centerline_points_mm, self._action)
        if self.config.learned is not None:
            return self._step_learned(ob)
        act = policy_action(self.policy, ob.vector)
        a = float(np.asarray(act, float).reshape(-1)[0])
        if not math.isfinite(a):
            raise ValueError(f'the policy returned a non-finite action {act!r}')
        a = min(max(a, -1.0), 1.0)
        v = self.driver.command(shape[-1], ob)
        turn = self.driver.rotation_rad_s
        rotation = a * self.config.max_rotation_rad_s if turn is None else float(turn)
        self._action = a
        self.steps += 1
        return ControlCommand(float(v), rotation, a, ob, turn is not None)

    def _step_learned(self, ob: Observation) -> ControlCommand:
        learned = self.config.learned
        if self._held is None or self.steps % learned.action_repeat == 0:
            act = policy_action(self.policy, learned_vector(self._builder, ob, self._a_insert))
            self._held = learned.command(act)      # ValueError on a non-finite or wrong-length action
        v, w, ai, ar = self._held
        self._action, self._a_insert = ar, ai
        self.steps += 1
        return ControlCommand(float(v), float(w), ar, ob, False, ai)


def sensed_shape(positions_mm: np.ndarray, insertion_direction: np.ndarray, length_mm: float,
                 spacing_mm: float = 2.5) -> np.ndarray:
    """The distal ``length_mm`` of a wire polyline (K, 3), proximal -> distal, for the controller.

    A robot's shape sensor (and the simulator's ``guidewire/shape_truth``) gives only the inserted wire; right
    after the insertion point that is shorter than the sensed length (even than the curved tip), while the rest
    lies straight in the introducer along ``insertion_direction``: it is added there, at ``spacing_mm``.
    Raises ``ValueError`` on a shape that is empty, not (K, 3), or not finite."""
    p = np.asarray(positions_mm, float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 1:
        raise ValueError(f'wire shape must be (K >= 1, 3), got {p.shape}')
    if not np.all(np.isfinite(p)):
        raise ValueError('wire shape contains NaN or inf')
    d = np.asarray(insertion_direction, float)
    d = d / max(np.linalg.norm(d), 1e-12)
    if len(p) > 1:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
        p = p[keep]                                   # repeated points carry no direction
    arc = wire_arc(p)
    missing = length_mm - arc[-1]
    if missing > 0:
        n = int(math.ceil(missing / spacing_mm))
        back = p[0] - d * (spacing_mm * np.arange(n, 0, -1))[:, None]
        return np.concatenate([back, p])
    return distal_part(p, arc, length_mm)


def identify_target(tree, point_mm: np.ndarray, centerline_points_mm: np.ndarray | None = None,
                    paths: dict | None = None) -> tuple[str, float]:
    """(name, distance mm) of the tree's target nearest to ``point_mm`` (3,), each target moved with its branch
    when ``centerline_points_mm`` (P, 3) are given. ``paths``: a dict the caller keeps, to reuse the per-target
    :class:`PathPolyline` between calls."""
    q = np.asarray(point_mm, float).reshape(3)
    if not np.all(np.isfinite(q)):
        raise ValueError('target point contains NaN or inf')
    if not tree.targets:
        raise ValueError(f'the anatomy {tree.name!r} has no targets')
    paths = {} if paths is None else paths
    best, best_d = None, math.inf
    for t in tree.targets:
        if centerline_points_mm is None:
            p = np.asarray(t.point, float)
        else:
            if t.name not in paths:
                paths[t.name] = PathPolyline(tree, t.name)
            paths[t.name].update(centerline_points_mm)
            p = paths[t.name].target_mm
        dist = float(np.linalg.norm(p - q))
        if dist < best_d:
            best, best_d = t.name, dist
    return best, best_d
