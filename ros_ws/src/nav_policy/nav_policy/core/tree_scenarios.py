"""Episodes on procedural vessel trees in general (issue 38): the learned controller's training distribution, its
validation trees and its held-out test trees.

* :class:`RandomTreeScenarios`: trees of :mod:`guidewire_sim.core.anatomy.random_trees` (chains of bifurcations,
  curved approaches, daughter angles 20-120 deg, diameters 3-8 mm) of one split (``train``, ``validation``,
  ``test``: disjoint seed ranges), the wire chosen by the root diameter (``wire_for_diameter``), moving with a
  random smooth field (:mod:`guidewire_sim.core.anatomy.random_motion`) with probability
  ``motion_probability``, a random target, initial rotation and introducer tilt. The episode's controller sees the
  true current centerlines (dynamic-update) when the tree moves.
* :class:`MixedScenarios`: a weighted mixture of scenario sources; :class:`TrainingMix` the training
  distribution: random trees and the paper's B_k Ys with their shape variation (:class:`ProceduralScenarios`).

Trees are drawn once and kept in an LRU cache; a simulator is built per episode (about 15 ms).
"""
from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from guidewire_sim.core.anatomy.motion import StaticMotion
from guidewire_sim.core.anatomy.random_motion import RandomMotionConfig, random_motion
from guidewire_sim.core.anatomy.random_trees import SPLITS, RandomTreeConfig, tree_for_split
from guidewire_sim.core.physics.simulator import SimConfig, Simulator
from guidewire_sim.core.scenes import WIRES, root_diameter_mm, wire_for_diameter

from .scenarios import Episode, ProceduralConfig, ProceduralScenarios, _TiltedInsertion, _true_centerlines, tilt

#: trees kept per scenario source (drawing one costs its growth and checks)
TREE_CACHE = 512


@dataclass(frozen=True)
class RandomTreeSource:
    """``count`` trees of ``split``, indices ``first_index`` ...; each episode draws one (uniformly)."""

    trees: RandomTreeConfig = field(default_factory=RandomTreeConfig)
    split: str = 'train'
    first_index: int = 0
    count: int = 2_000
    motion_probability: float = 0.5
    motion: RandomMotionConfig = field(default_factory=RandomMotionConfig)
    tilt_max_deg: float = 10.0

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f'unknown split {self.split!r}; choose from {sorted(SPLITS)}')
        if self.first_index < 0 or self.count < 1:
            raise ValueError('RandomTreeSource: first_index must be >= 0 and count >= 1')
        if not 0 <= self.motion_probability <= 1:
            raise ValueError('RandomTreeSource.motion_probability must be in [0, 1]')
        if not 0 <= self.tilt_max_deg < 45:
            raise ValueError('RandomTreeSource.tilt_max_deg must be in [0, 45)')


class _RestCenterlines:
    """The centerlines of a static tree (the controller's, whatever the simulator)."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = points

    def __call__(self, sim) -> np.ndarray:
        return self.points


class RandomTreeScenarios:
    """Episodes on the trees of a :class:`RandomTreeSource`."""

    def __init__(self, source: RandomTreeSource = RandomTreeSource(), sim_config: SimConfig = SimConfig()) -> None:
        self.source = source
        self.sim_config = sim_config
        self._trees: OrderedDict = OrderedDict()

    def tree(self, index: int):
        """Tree ``index`` (0 <= index < count) of the source."""
        src = self.source
        if not 0 <= index < src.count:
            raise IndexError(f'tree index {index} outside [0, {src.count})')
        if index not in self._trees:
            self._trees[index] = tree_for_split(src.split, src.first_index + index, src.trees)
            while len(self._trees) > TREE_CACHE:
                self._trees.popitem(last=False)
        self._trees.move_to_end(index)
        return self._trees[index]

    def sample(self, rng: np.random.Generator) -> Episode:
        src = self.source
        index = int(rng.integers(src.count))
        tree = self.tree(index)
        moving = bool(rng.random() < src.motion_probability)
        motion_seed = int(rng.integers(2 ** 31))
        direction = tilt(tree.insertion.direction, src.tilt_max_deg, rng)
        wire = WIRES[wire_for_diameter(root_diameter_mm(tree))]
        if moving:
            motion = random_motion(tree, np.random.default_rng(motion_seed), src.motion)
            start = float(rng.uniform(0.0, motion.field.period_s))
            provider = _true_centerlines
        else:
            motion = StaticMotion(tree)
            start = 0.0
            provider = _RestCenterlines(tree.all_points())
        # a simulator per episode (building one takes ~15 ms): the tilted introducer is the episode's own
        sim = Simulator(_TiltedInsertion(motion, direction), wire, config=self.sim_config)
        target = str(rng.choice([t.name for t in tree.targets]))
        return Episode(sim, target, float(rng.uniform(-math.pi, math.pi)), provider, moving, sim.tree, start)


class MixedScenarios:
    """Each episode from one of ``sources`` (objects with ``sample(rng)``), chosen with ``weights``."""

    def __init__(self, sources: list, weights: list[float]) -> None:
        w = np.asarray(weights, float)
        if len(sources) != len(w) or not len(w) or np.any(w < 0) or not w.sum() > 0:
            raise ValueError('MixedScenarios needs one non-negative weight per source, not all zero')
        self.sources = list(sources)
        self.p = w / w.sum()

    def sample(self, rng: np.random.Generator) -> Episode:
        k = int(rng.choice(len(self.sources), p=self.p))
        return self.sources[k].sample(rng)


@dataclass(frozen=True)
class TrainingMix:
    """The learned controller's training distribution: ``paper_fraction`` of the episodes on the paper's B_k Ys
    (and two Ys in series, ``paper.chain_probability``), the rest on random trees of the ``train`` split;
    ``validation_trees`` trees of the ``validation`` split judge the checkpoints."""

    random_trees: RandomTreeSource = field(default_factory=RandomTreeSource)
    paper: ProceduralConfig = field(default_factory=lambda: ProceduralConfig(chain_probability=0.3))
    paper_fraction: float = 0.25
    validation_trees: int = 20

    def __post_init__(self) -> None:
        if not 0 <= self.paper_fraction <= 1:
            raise ValueError('TrainingMix.paper_fraction must be in [0, 1]')
        if self.random_trees.split != 'train':
            raise ValueError("TrainingMix.random_trees must come from the 'train' split")
        if self.validation_trees < 1:
            raise ValueError('TrainingMix.validation_trees must be >= 1')


def build_mix(mix: TrainingMix) -> MixedScenarios:
    return MixedScenarios([RandomTreeScenarios(mix.random_trees), ProceduralScenarios(mix.paper)],
                          [1.0 - mix.paper_fraction, mix.paper_fraction])


def validation_scenarios(mix: TrainingMix) -> RandomTreeScenarios:
    """The checkpoints' judge: ``mix.validation_trees`` trees of the validation split, moving as in training."""
    return RandomTreeScenarios(dataclasses.replace(mix.random_trees, split='validation', first_index=0,
                                                   count=mix.validation_trees))
