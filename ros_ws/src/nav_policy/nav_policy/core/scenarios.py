"""Where episodes happen: the procedural training distribution (paper II-A.3) and the test anatomies.

A scenario gives, per episode, a simulator (vessel motion + wire), a target, and the centerlines the controller
sees (the *condition*): ``static`` (no motion), ``dynamic`` (the anatomy moves, the controller keeps the
preoperative centerlines), ``dynamic-update`` (the controller gets the current centerlines: the true ones, or
any provider such as the motion network's prediction).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from guidewire_sim.core.anatomy.procedural import (
    BifurcationGeometry,
    BifurcationSet,
    ShapeSetConfig,
    ShapeVariation,
    ShapeVariationConfig,
)
from guidewire_sim.core.anatomy.procedural_chain import ChainedVariation
from guidewire_sim.core.anatomy.tree import Insertion, VesselTree
from guidewire_sim.core.physics.simulator import SimConfig, Simulator
from guidewire_sim.core.physics.wire import HEART_WIRE, GuidewireConfig

CONDITIONS = ('static', 'dynamic', 'dynamic-update')
#: episodes in a moving anatomy start at a random phase in [0, this) seconds (>= one heart beat / breath)
MOTION_PHASE_RANGE_S = 4.0

#: a chained second Y is placed (outlet, roll) up to this many times until its centerlines stay this many vessel
#: diameters away from the rest of the first Y at all times (tubes one diameter apart)
CHAIN_PLACEMENT_TRIES = 8
CHAIN_MIN_CLEARANCE_DIAMETERS = 2.0

#: provider of the controller's centerlines: (simulator) -> (P, 3) points in all_points() order
CenterlineProvider = Callable[[Simulator], np.ndarray]


def _true_centerlines(sim: Simulator) -> np.ndarray:
    return sim.centerline_points_now()


@dataclass
class Episode:
    sim: Simulator
    target: str
    initial_rotation_rad: float
    centerlines: CenterlineProvider      # what the controller sees
    moving: bool                         # the true anatomy moves (the judge follows it)
    tree: VesselTree                     # topology and radii (rest shape)
    start_time_s: float = 0.0            # phase of the motion at the start of the episode


class _TiltedInsertion:
    """A tree motion whose introducer direction is tilted (the wire's orientation relative to the centerline)."""

    def __init__(self, motion, direction: np.ndarray) -> None:
        self._motion = motion
        t = motion.tree
        self.tree = VesselTree(t.name, Insertion(t.insertion.point, direction), t.branches, t.targets)
        self.max_displacement_mm = motion.max_displacement_mm

    def points_at(self, t_s: float) -> np.ndarray:
        return self._motion.points_at(t_s)

    def __getattr__(self, name: str):
        if name == '_motion':          # not set yet (unpickling, copying): no recursion
            raise AttributeError(name)
        return getattr(self._motion, name)     # e.g. a chain's clearance_mm


def tilt(direction: np.ndarray, max_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``direction`` tilted by a random angle in [0, max_deg] towards a random side."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    ref = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    phi = rng.uniform(0.0, 2 * math.pi)
    ang = math.radians(rng.uniform(0.0, max_deg))
    return math.cos(ang) * d + math.sin(ang) * (math.cos(phi) * e1 + math.sin(phi) * e2)


@dataclass(frozen=True)
class ProceduralConfig:
    """Training distribution: a random subset B_k of the procedural set, its continuous shape variation in time
    (period drawn in ``period_range_s``), a random target, a random initial rotation and introducer tilt.

    With probability ``chain_probability`` the episode's tree is two Ys in series
    (:class:`~guidewire_sim.core.anatomy.procedural_chain.ChainedVariation`): a second subset's Y, with a
    ``chain_inlet_mm`` inlet, continues a random outlet of the first, so the policy also meets a bifurcation
    behind a bend (0 = the paper's single Ys only)."""

    shapes: ShapeSetConfig = field(default_factory=ShapeSetConfig)
    #: chord lengths, diameter and target offsets of the Ys (the paper fixes only the 4 mm diameter)
    geometry: BifurcationGeometry = field(default_factory=BifurcationGeometry)
    period_range_s: tuple[float, float] = (2.0, 6.0)
    tilt_max_deg: float = 10.0
    wire: GuidewireConfig = HEART_WIRE
    chain_probability: float = 0.0
    chain_inlet_mm: float = 12.0

    def __post_init__(self) -> None:
        lo, hi = self.period_range_s
        if not (0 < lo <= hi < math.inf):
            raise ValueError(f'period_range_s must be 0 < lo <= hi (finite), not {self.period_range_s}')
        if not 0 <= self.tilt_max_deg < 45:
            raise ValueError('tilt_max_deg must be in [0, 45)')
        if not 0 <= self.chain_probability <= 1:
            raise ValueError('chain_probability must be in [0, 1]')
        if not 8.0 <= self.chain_inlet_mm <= 40.0:
            raise ValueError('chain_inlet_mm must be in [8, 40] mm')


class ProceduralScenarios:
    """Episodes on the procedural bifurcations, shapes varying in time (paper II-A.3)."""

    def __init__(self, config: ProceduralConfig = ProceduralConfig(), sim_config: SimConfig = SimConfig()) -> None:
        self.config = config
        self.sim_config = sim_config
        self.shapes = BifurcationSet(config.shapes, config.geometry)
        # the second Y of a chain: the same shape set with a short inlet (it continues an outlet of the first)
        self.chain_shapes = BifurcationSet(config.shapes, dataclasses.replace(config.geometry,
                                                                             inlet_length_mm=config.chain_inlet_mm))

    def sample(self, rng: np.random.Generator) -> Episode:
        cfg = self.config
        subset = self.shapes.sample_subset(rng)
        period_s = float(rng.uniform(*cfg.period_range_s))
        var = ShapeVariation(subset, ShapeVariationConfig(period_s=period_s, seed=int(rng.integers(2 ** 31))))
        if cfg.chain_probability > 0 and rng.random() < cfg.chain_probability:
            second = ShapeVariation(self.chain_shapes.sample_subset(rng),
                                    ShapeVariationConfig(period_s=period_s, seed=int(rng.integers(2 ** 31))))
            for _ in range(CHAIN_PLACEMENT_TRIES):    # a placement whose tubes stay apart (else the single Y)
                chain = ChainedVariation(var, second, int(rng.integers(1, 3)), float(rng.uniform(-math.pi, math.pi)))
                if chain.clearance_mm >= CHAIN_MIN_CLEARANCE_DIAMETERS * chain.first.geometry.diameter_mm:
                    var = chain
                    break
        motion = _TiltedInsertion(var, tilt(var.tree.insertion.direction, cfg.tilt_max_deg, rng))
        sim = Simulator(motion, cfg.wire, config=self.sim_config)
        target = str(rng.choice([t.name for t in motion.tree.targets]))
        return Episode(sim, target, float(rng.uniform(-math.pi, math.pi)), _true_centerlines, True,
                       motion.tree, float(rng.uniform(0.0, period_s)))


class AnatomyScenarios:
    """Episodes in one anatomy (heart, liver or any ``guidewire-anatomy/1`` tree) under a condition.

    ``motion``: the anatomy's motion (a TreeMotion; ignored for ``static``); ``centerlines``: provider for
    ``dynamic-update`` (default: the true current centerlines)."""

    def __init__(self, tree: VesselTree, wire: GuidewireConfig, condition: str, motion=None,
                 centerlines: CenterlineProvider | None = None, sim_config: SimConfig = SimConfig(),
                 targets: list[str] | None = None) -> None:
        if condition not in CONDITIONS:
            raise ValueError(f'unknown condition {condition!r}; choose from {CONDITIONS}')
        if condition != 'static' and motion is None:
            raise ValueError(f'condition {condition!r} needs a motion model')
        if not tree.targets:
            raise ValueError(f'anatomy {tree.name!r} has no targets')
        self.tree, self.wire, self.condition = tree, wire, condition
        self.targets = targets or [t.name for t in tree.targets]
        self.sim = Simulator(tree if condition == 'static' else motion, wire, config=sim_config)
        rest = tree.all_points()
        if condition == 'dynamic-update':
            self._provider = centerlines or _true_centerlines
        else:                   # static, or dynamic with the preoperative centerlines
            self._provider = lambda sim: rest

    def sample(self, rng: np.random.Generator) -> Episode:
        target = str(self.targets[int(rng.integers(len(self.targets)))])
        start = float(rng.uniform(0.0, MOTION_PHASE_RANGE_S)) if self.condition != 'static' else 0.0
        return Episode(self.sim, target, float(rng.uniform(-math.pi, math.pi)), self._provider,
                       self.condition != 'static', self.tree, start)
