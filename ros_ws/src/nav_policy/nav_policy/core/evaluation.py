"""Evaluation of a navigation policy in an anatomy under a condition, and the paper's Table I.

Each episode: a random target of the anatomy, a random initial rotation, a random motion phase (moving
conditions) and the environment's insertion driver (:data:`~nav_policy.core.driver.DEFAULT_DRIVER` unless the
``EnvConfig`` names another). The policy names (``rule:...``, ``A+B``) are :mod:`.policies`'. Reported:
success rate with a 95 % Wilson interval, the random-action baseline (analytic (1/N) sum 2^-b over the targets,
and measured with uniformly random actions when asked), mean time to target, per-target breakdown and failure
reasons.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from guidewire_sim.core.physics.wire import HEART_WIRE, LIVER_WIRE
from guidewire_sim.core.scenes import SCENE_MOTION, build_tree, make_motion

from .env import EnvConfig, GuidewireNavEnv
from .policies import (  # noqa: F401  (re-exported: their home before core.policies)
    OMEGA_RULE_THRESHOLD,
    RULE_PREFIX,
    OmegaRule,
    is_rule_spec,
    parse_rule,
    rule_from_spec,
)
from .rollout import run_policy_episode
from .scenarios import CONDITIONS, AnatomyScenarios

#: the paper's Table I (success rate %, "our method" column) and its random baselines
PAPER_TABLE = {
    'heart': {'static': 90.0, 'dynamic': 89.0, 'dynamic-update': 97.0, 'random': 15.6},
    'liver': {'static': 89.0, 'dynamic': 24.0, 'dynamic-update': 93.0, 'random': 15.0},
}
WIRES = {'heart': HEART_WIRE, 'liver': LIVER_WIRE}
SHAPES = ('truth', 'fbg')
#: where the dynamic-update controller's current centerlines come from: the simulator's truth, or the motion
#: network's prediction from the simulated fluoroscopy frame (fluoro_motion, paper II-B; Table I f)
CENTERLINE_SOURCES = ('truth', 'predicted')


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class EvalSpec:
    anatomy: str                 # heart | liver | path to a guidewire-anatomy/1 JSON
    condition: str               # static | dynamic | dynamic-update
    episodes: int = 100
    seed: int = 0
    anatomy_seed: int = 0        # seed of the grown CT trees
    wire: str | None = None      # heart | liver (default: by anatomy; heart wire for files)
    motion: str | None = None    # motion kind for files (none | sway | heart | breathing)
    shape: str = 'truth'         # the controller's wire shape: simulator truth | fbg (reconstructed)
    fbg_noise_pm: float = 1.0
    centerlines: str = 'truth'   # dynamic-update: true current centerlines | predicted by the motion network
    motion_model: str | None = None   # motion-network file for 'predicted' (default: the shipped one)
    update_hz: float = 10.0      # fluoroscopy frame rate of the 'predicted' centerline update
    fbg_sensor: str = 'legacy-dense'          # shape 'fbg': the sensor preset (legacy-dense | fbg-array | ofdr)
    fbg_reconstruction: str = 'interpolation'  # shape 'fbg': interpolation | mechanics

    def __post_init__(self) -> None:
        if self.condition not in CONDITIONS:
            raise ValueError(f'unknown condition {self.condition!r}; choose from {CONDITIONS}')
        if self.episodes < 1:
            raise ValueError('episodes must be >= 1')
        if self.shape not in SHAPES:
            raise ValueError(f'unknown shape source {self.shape!r}; choose from {SHAPES}')
        if self.centerlines not in CENTERLINE_SOURCES:
            raise ValueError(f'unknown centerline source {self.centerlines!r}; choose from {CENTERLINE_SOURCES}')
        if self.centerlines == 'predicted' and self.condition != 'dynamic-update':
            raise ValueError("predicted centerlines are the 'dynamic-update' condition's; use --condition "
                             "dynamic-update")
        if not (math.isfinite(self.update_hz) and self.update_hz > 0):
            raise ValueError('update_hz must be > 0')
        if self.wire is not None and self.wire not in WIRES:
            raise ValueError(f'unknown wire {self.wire!r}; choose from {sorted(WIRES)}')


def build_scenarios(spec: EvalSpec, centerlines=None) -> AnatomyScenarios:
    """The anatomy, its wire and motion for ``spec``."""
    tree = build_tree(spec.anatomy, spec.anatomy_seed)
    named = spec.anatomy in WIRES
    wire = WIRES[spec.wire or (spec.anatomy if named else 'heart')]
    motion = None
    if spec.condition != 'static':
        kind = spec.motion or SCENE_MOTION.get(spec.anatomy)
        if kind is None or kind == 'none':
            raise ValueError(f'condition {spec.condition!r} needs a motion: pass --motion for {spec.anatomy!r}')
        motion = make_motion(tree, kind)
    if centerlines is None and spec.centerlines == 'predicted':
        centerlines = predicted_provider(spec, tree, motion)
    return AnatomyScenarios(tree, wire, spec.condition, motion, centerlines)


def shipped_motion_model() -> Path:
    """The motion network fluoro_motion ships (its ``gwnav motion`` commands' default model)."""
    import fluoro_motion
    return Path(fluoro_motion.__file__).resolve().parent / 'models' / 'motion_net.pt'


def predicted_provider(spec: EvalSpec, tree, motion):
    """The motion network's centerline update for ``tree`` moving with ``motion`` (frames rendered from the CT)."""
    from fluoro_motion.core.live_update import predicted_centerlines
    field = getattr(motion, 'field', None)
    if field is None or not hasattr(field, 'modes'):
        raise ValueError('predicted centerlines need a motion field the fluoroscopy renderer can deform the CT with')
    model = spec.motion_model or shipped_motion_model()
    provider = predicted_centerlines(model, tree, field, spec.update_hz, spec.seed)
    inside = provider.predictor.grid.contains(tree.all_points())
    if not inside.all():
        raise ValueError(f'{int((~inside).sum())} of {inside.size} centerline points of {tree.name!r} lie outside '
                         "the motion network's grid: it was trained for another region of the CT")
    return provider


class RandomPolicy:
    """Uniformly random actions in [-1, 1]^action_dim, seeded: the paper's random baseline (rotation, 1) or the
    learned interface's (insertion and rotation, 2)."""

    def __init__(self, seed: int, action_dim: int = 1) -> None:
        if action_dim not in (1, 2):
            raise ValueError(f'action_dim must be 1 or 2, got {action_dim}')
        self.rng = np.random.default_rng(seed)
        self.action_dim = action_dim

    def __call__(self, obs) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=self.action_dim).astype(np.float32)


def episode_seeds(spec: EvalSpec) -> np.ndarray:
    """The ``reset`` seeds of ``spec``'s episodes (``spec.episodes`` of them, drawn from ``spec.seed``)."""
    return np.random.default_rng(spec.seed).integers(0, 2 ** 31, size=spec.episodes)


def evaluate(policy, spec: EvalSpec, env_config: EnvConfig = EnvConfig(), progress=None,
             scenarios: AnatomyScenarios | None = None) -> dict:
    """Run ``spec.episodes`` episodes with ``policy`` (an SB3 model or ``obs -> action``)."""
    scen = scenarios or build_scenarios(spec)
    source = None
    if spec.shape == 'fbg':
        from .shape_sources import FbgShapeSource
        source = FbgShapeSource(scen.wire, noise_pm=spec.fbg_noise_pm, sensed_length_mm=env_config.sensed_length_mm,
                                sensor=spec.fbg_sensor, reconstruction=spec.fbg_reconstruction)
    env = GuidewireNavEnv(scen, env_config, shape_source=source)
    results = []
    for s in episode_seeds(spec):
        results.append(run_policy_episode(env, policy, seed=int(s)))
        if progress is not None:
            progress.update(1)
    return summarize(results, scen.tree, spec)


def summarize(results: list[dict], tree, spec: EvalSpec) -> dict:
    n = len(results)
    succ = [r for r in results if r['outcome'] == 'success']
    lo, hi = wilson_interval(len(succ), n)
    per_target = {}
    for t in tree.targets:
        rs = [r for r in results if r['target'] == t.name]
        k = sum(r['outcome'] == 'success' for r in rs)
        per_target[t.name] = {'episodes': len(rs), 'successes': k, 'success_rate': (k / len(rs)) if rs else None,
                              'bifurcations': tree.bifurcations_to(t.name)}
    reasons = Counter(_reason_kind(r['reason']) for r in results if r['outcome'] != 'success')
    return {
        'anatomy': spec.anatomy, 'condition': spec.condition, 'episodes': n, 'seed': spec.seed,
        'shape': spec.shape, 'centerlines': spec.centerlines if spec.condition == 'dynamic-update' else None,
        'success_rate': len(succ) / n, 'success_ci95': [lo, hi],
        'outcomes': {k: sum(r['outcome'] == k for r in results) for k in ('success', 'failure', 'timeout')},
        'random_baseline': tree.random_baseline(),
        'mean_time_to_target_s': float(np.mean([r['time_s'] for r in succ])) if succ else None,
        'per_target': per_target,
        'failure_kinds': dict(reasons),
    }


def _reason_kind(reason: str) -> str:
    if 'left the vessel' in reason:
        return 'left the vessel'
    if 'past the junction' in reason or 'off the path' in reason:
        return 'wrong branch'
    if 'no outcome' in reason:
        return 'timeout'
    return reason or 'unknown'
