"""Learned insertion (issue 38): the policy commands insertion and rotation; only a safety layer is around it.

The paper's interface (:mod:`.env` with :class:`~nav_policy.core.driver.InsertionDriver`) lets the policy turn the
wire while a driver advances it. Here the policy commands both, as peers such as stEVE do:

* **action** ``a = [a_insert, a_rotate]`` in [-1, 1]^2: insertion speed ``a_insert * max_insertion_mm_s``
  (forward) or ``a_insert * max_retraction_mm_s`` (back), rotation rate ``a_rotate * max_rotation_rad_s``;
  the order is the command topic's ``[insertion, rotation]``;
* **action repeat**: a decision holds for ``action_repeat`` control periods (the observation is still updated
  every period, so Omega's history means what it means in the paper's interface); at dt = 0.01 s and a repeat
  of 4 the policy decides at 25 Hz, and its discount reaches four times further in time;
* **observation**: the paper's Omega (11 floats, ``a_t`` the rotation action) and :data:`EXTRA_FEATURES`: the
  last insertion action, where the tip is relative to the next bifurcation, how far it is in that bifurcation's
  wrong branch and off the centerline (from the sensed shape and the controller's centerlines only, like Omega);
* **safety layer**: :class:`~guidewire_common.core.device_safety.DeviceSafety`, the device's own (speed limits,
  force limit with a short retraction); it never chooses a branch. The environment runs it as the device does;
  on the graph the device (``guidewire_sim_node`` or a real driver) runs it, so the controller does not.

:class:`RewardConfig` composes the reward: the paper's three terms (``paper_weight``) and optional terms beyond
the paper's: progress of the tip along the path (per diameter), terminal rewards and a time cost. Every term is
reported in ``info``. Numpy only (no ROS).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .observation import Observation, ObservationConfig, reward_terms

#: the features appended to Omega in the learned interface, in order
EXTRA_FEATURES = ('a_insert', 'junction_position', 'wrong_branch', 'centerline_offset')
#: ``junction_position``: (arc of the tip - arc of the next bifurcation) / its diameter, clipped to this range and
#: divided by its half width (so it lies in [-1, 1]; once no bifurcation is left it is the upper end)
JUNCTION_POSITION_RANGE = (-6.0, 2.0)
#: ``wrong_branch`` (diameters into the wrong branch) and ``centerline_offset`` (tip distance from the path
#: centerline / local radius) are clipped to [0, this]
DEPTH_CLIP = 2.0
#: per-step tip progress beyond this many diameters is a jump of the projection (a centerline update), not motion
PROGRESS_JUMP_DIAMETERS = 1.0


def _finite(owner: str, name: str, value: float, low: float = 0.0, strict: bool = True) -> None:
    ok = math.isfinite(value) and (value > low if strict else value >= low)
    if not ok:
        raise ValueError(f'{owner}.{name} must be finite and {">" if strict else ">="} {low:g}, got {value!r}')


@dataclass(frozen=True)
class LearnedInsertion:
    """The learned action interface. Speeds mm/s, rates rad/s."""

    max_insertion_mm_s: float = 20.0
    max_retraction_mm_s: float = 20.0
    max_rotation_rad_s: float = 2.0 * math.pi
    action_repeat: int = 4

    def __post_init__(self) -> None:
        for name in ('max_insertion_mm_s', 'max_retraction_mm_s', 'max_rotation_rad_s'):
            _finite('LearnedInsertion', name, getattr(self, name))
        if self.max_insertion_mm_s > 50 or self.max_retraction_mm_s > 50:
            raise ValueError('LearnedInsertion speeds must be <= 50 mm/s (the device limit)')
        if not (isinstance(self.action_repeat, int) and 1 <= self.action_repeat <= 50):
            raise ValueError(f'LearnedInsertion.action_repeat must be an int in [1, 50], got {self.action_repeat!r}')

    def command(self, action) -> tuple[float, float, float, float]:
        """``(insertion_mm_s, rotation_rad_s, a_insert, a_rotate)`` of an action (2,) (clipped to [-1, 1]).
        Raises ValueError on a non-finite or wrong-length action."""
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f'a learned-insertion action has 2 numbers [insertion, rotation], got {a.shape[0]}')
        if not np.all(np.isfinite(a)):
            raise ValueError(f'non-finite action {a.tolist()!r}')
        ai, ar = (min(max(float(x), -1.0), 1.0) for x in a)
        v = ai * (self.max_insertion_mm_s if ai >= 0 else self.max_retraction_mm_s)
        return v, ar * self.max_rotation_rad_s, ai, ar

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> LearnedInsertion:
        if not isinstance(data, dict):
            raise ValueError(f'a learned-insertion interface must be a dict, got {type(data).__name__}')
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f'unknown learned-insertion fields {sorted(unknown)}')
        return cls(**data)


def extra_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of :data:`EXTRA_FEATURES`."""
    return (np.array([-1.0, -1.0, 0.0, 0.0], np.float32),
            np.array([1.0, 1.0, DEPTH_CLIP, DEPTH_CLIP], np.float32))


def extra_features(ob: Observation, a_insert: float, local_radius_mm: float) -> np.ndarray:
    """:data:`EXTRA_FEATURES` (4,) float32 of one observation, the last insertion action and the path's radius
    at the tip's projection."""
    lo, hi = JUNCTION_POSITION_RANGE
    past = hi if not math.isfinite(ob.past_junction_diameters) else min(max(ob.past_junction_diameters, lo), hi)
    half = 0.5 * (hi - lo)
    position = (past - 0.5 * (hi + lo)) / half
    wrong = min(max(ob.wrong_branch_diameters, 0.0), DEPTH_CLIP)
    offset = min(ob.distance_to_centerline_mm / max(local_radius_mm, 1e-6), DEPTH_CLIP)
    return np.array([a_insert, position, wrong, offset], np.float32)


def local_diameter_mm(builder, ob: Observation) -> float:
    """The path's diameter at the tip's projection (``builder``: the episode's ObservationBuilder)."""
    return 2.0 * float(builder.path.radius_at(np.array([ob.s_tip_mm]))[0])


def learned_vector(builder, ob: Observation, a_insert: float) -> np.ndarray:
    """The learned interface's observation: Omega and :data:`EXTRA_FEATURES` (15,) float32."""
    return np.concatenate([ob.vector, extra_features(ob, a_insert, 0.5 * local_diameter_mm(builder, ob))])


@dataclass(frozen=True)
class RewardConfig:
    """``r = paper_weight * r_paper + progress_per_diameter * (tip progress along the path, diameters)
    - time_cost_per_s * dt + terminal``; ``terminal`` is ``success`` / ``failure`` / ``timeout`` on the last
    step. :meth:`paper` is the paper's reward alone (its per-step terms are mostly positive and it has no terminal
    term); :meth:`navigation` adds progress, terminal and time terms."""

    paper_weight: float = 1.0
    progress_per_diameter: float = 0.0
    success: float = 0.0
    failure: float = 0.0
    timeout: float = 0.0
    time_cost_per_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ('paper_weight', 'progress_per_diameter', 'success', 'failure', 'timeout', 'time_cost_per_s'):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f'RewardConfig.{name} must be finite, got {getattr(self, name)!r}')

    @classmethod
    def paper(cls) -> RewardConfig:
        return cls()

    @classmethod
    def navigation(cls) -> RewardConfig:
        """The learned controller's reward: 1 per diameter of path progress of the tip, +10 at the target, -5
        for a wrong branch or leaving the vessel, -10 at a timeout, -3 per second; none of the paper's terms.

        Why these: the paper's terms reward states (the tip bent away from the wrong branch, the tip near the
        local goal) at up to 1 per 10 ms step, so any weight of them above the time cost pays a policy to stand
        still there. And with a discount of 0.99 per 40 ms decision (a 4 s horizon) the time cost must outweigh
        a wrong branch within that horizon, and a timeout must be the worst end: with -10 for a wrong branch,
        -5 for a timeout and -1/s, the policy learned to dither before hard junctions (measured: 70 % of the
        validation episodes timed out at 50,000 steps)."""
        return cls(paper_weight=0.0, progress_per_diameter=1.0, success=10.0, failure=-5.0, timeout=-10.0,
                   time_cost_per_s=3.0)

    def terms(self, ob: Observation, rotation_action: float, progress_diameters: float, dt_s: float,
              outcome: str) -> dict[str, float]:
        """The weighted terms of one control period (their sum is the reward): the paper's three
        (``r_direction``, ``r_progress``, ``r_action``) and ``r_path``, ``r_time``, ``r_terminal``."""
        paper = reward_terms(ob.omega, ob.lambda_t, rotation_action)
        out = {k: self.paper_weight * v for k, v in paper.items()}
        out['r_path'] = self.progress_per_diameter * progress_diameters
        out['r_time'] = -self.time_cost_per_s * dt_s
        out['r_terminal'] = {'success': self.success, 'failure': self.failure,
                             'timeout': self.timeout}.get(outcome, 0.0)
        return out


REWARD_TERMS = ('r_direction', 'r_progress', 'r_action', 'r_path', 'r_time', 'r_terminal')


class PathProgress:
    """The tip's progress along the path between control periods, in local diameters (``Observation.s_tip_mm``
    is tracked continuously; a jump beyond :data:`PROGRESS_JUMP_DIAMETERS` is a centerline update, counted 0)."""

    def __init__(self) -> None:
        self._s: float | None = None

    def reset(self) -> None:
        self._s = None

    def update(self, s_tip_mm: float, diameter_mm: float) -> float:
        if self._s is None or not math.isfinite(s_tip_mm):
            self._s = s_tip_mm if math.isfinite(s_tip_mm) else None
            return 0.0
        d = (s_tip_mm - self._s) / max(diameter_mm, 1e-6)
        self._s = s_tip_mm
        return 0.0 if abs(d) > PROGRESS_JUMP_DIAMETERS else float(d)


@dataclass(frozen=True)
class TeacherWarmup:
    """Demonstrations for the replay buffer before learning starts (not the paper's; a training aid, never run
    around the trained policy): instead of uniform random actions, SAC's first ``learning_starts`` steps take
    the teacher's action plus Gaussian noise of ``noise`` (clipped to [-1, 1]), and a uniform random action with
    probability ``random_probability``. The teacher advances at ``insertion`` of full speed, backs off at full
    speed while the tip is in a wrong branch, and turns by the Omega rule (turn at full speed while omega >
    ``omega_threshold``, :class:`~nav_policy.core.policies.OmegaRule`)."""

    insertion: float = 0.5
    omega_threshold: float = -0.15
    noise: float = 0.3
    random_probability: float = 0.2

    def __post_init__(self) -> None:
        if not (0 < self.insertion <= 1 and -1 <= self.omega_threshold <= 1):
            raise ValueError('TeacherWarmup: need 0 < insertion <= 1 and omega_threshold in [-1, 1]')
        if not (math.isfinite(self.noise) and self.noise >= 0 and 0 <= self.random_probability <= 1):
            raise ValueError('TeacherWarmup: need noise >= 0 and random_probability in [0, 1]')

    def action(self, obs: np.ndarray) -> np.ndarray:
        """The teacher's action (2,) for a learned-interface observation (15,)."""
        o = np.asarray(obs, float).reshape(-1)
        omega, wrong = o[OMEGA_INDEX], o[OMEGA_SIZE + EXTRA_FEATURES.index('wrong_branch')]
        insert = -1.0 if wrong > 0.05 else self.insertion
        return np.array([insert, 1.0 if omega > self.omega_threshold else 0.0], np.float32)


#: where omega and the end of Omega are in the learned observation (Omega of the default ObservationConfig)
OMEGA_SIZE = ObservationConfig().size
OMEGA_INDEX = ObservationConfig().names().index('omega')
