"""Simulator soak (ROS-free): many random command steps through the named scenes, with motion.

Random commands are piecewise constant (held 1-60 steps) and include reversals of insertion and rotation,
holds, and commands beyond the simulator's clamp. Episodes restart (a new random initial rotation and target)
when the episode judge ends them, or when the wire jams (:class:`~guidewire_sim.core.episode.JamWatch`), or
after ``max_episode_steps``.

Per step the soak checks:
- **NaN/Inf** in the wire state (positions, frames, forces, penetration): ``nan_steps`` (must be 0);
- **wire outside the vessel**: the deepest node or edge middle beyond the allowed lumen (``max_penetration_mm``),
  the steps where that exceeds the contact tolerance ``tolerance_mm`` (``steps_outside``, each listed in
  ``outside``; must be 0), the node-steps beyond it (``nodes_outside``, must be 0) and the steps the simulator
  itself calls out of the vessel (> ``SimConfig.out_of_vessel_mm``, ``out_of_vessel_steps``, must be 0);
  converged and non-converged steps are counted apart (a non-converged step keeps the last solution while the
  vessel moves on, so it is not a physical state);
- **non-converged steps**: every one listed with scene, episode, step, time and command;
- **exceptions** raised by ``Simulator.step`` (listed; must be 0).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

#: contact tolerance of the penalty wall: `gwnav sim verify`'s max_penetration_mm tolerance (a 2 N wall
#: force at the 500 N/mm contact stiffness is 0.004 mm)
CONTACT_TOLERANCE_MM = 0.01
#: how an episode ends (see :func:`soak_scene`)
EPISODE_ENDS = ('judge', 'physics')
#: listed non-converged steps / exceptions kept per scene (all are counted)
MAX_LISTED = 10_000


@dataclass(frozen=True)
class CommandConfig:
    """The random command process (mm/s, rad/s)."""

    max_insertion_mm_s: float = 40.0
    max_rotation_rad_s: float = 3.0 * math.pi
    forward_bias: float = 0.6       # fraction of insertion draws that are >= 0 (so the wire gets somewhere)
    hold_steps: tuple[int, int] = (1, 60)
    p_reversal: float = 0.2         # flip the sign of both components of the last command
    p_zero: float = 0.1             # a hold (zero command)
    p_beyond_clamp: float = 0.05    # a command 1.5x beyond the simulator's limits (clamped by it)


class RandomCommands:
    """Piecewise-constant random (insertion mm/s, rotation rad/s) commands."""

    def __init__(self, rng: np.random.Generator, cfg: CommandConfig = CommandConfig()) -> None:
        self.rng, self.cfg = rng, cfg
        self.cmd = (0.0, 0.0)
        self.left = 0

    def _draw(self) -> tuple[float, float]:
        r, c = self.rng, self.cfg
        u = r.random()
        if u < c.p_reversal:
            return -self.cmd[0], -self.cmd[1]
        if u < c.p_reversal + c.p_zero:
            return 0.0, 0.0
        if u < c.p_reversal + c.p_zero + c.p_beyond_clamp:
            return (float(r.choice([-1.5, 1.5])) * 50.0, float(r.choice([-1.5, 1.5])) * 3.0 * math.pi)
        v = float(r.uniform(0.0, c.max_insertion_mm_s))
        if r.random() > c.forward_bias:
            v = -v
        return v, float(r.uniform(-c.max_rotation_rad_s, c.max_rotation_rad_s))

    def __call__(self) -> tuple[float, float]:
        if self.left <= 0:
            self.cmd = self._draw()
            lo, hi = self.cfg.hold_steps
            self.left = int(self.rng.integers(lo, hi + 1))
        self.left -= 1
        return self.cmd


class _Verdict:
    def __init__(self, outcome: str) -> None:
        self.outcome = outcome


_RUNNING, _PHYSICS_FAILURE = _Verdict('running'), _Verdict('failure')


def _state_finite(state) -> bool:
    return bool(np.isfinite(state.positions_mm).all() and np.isfinite(state.frames).all()
                and np.isfinite(state.contact_force_n).all() and np.isfinite(state.wall_distance_mm).all()
                and math.isfinite(state.proximal_force_n) and math.isfinite(state.proximal_torque_nmm)
                and math.isfinite(state.penetration_mm))


def soak_scene(name: str, steps: int, seed: int = 0, moving: bool = True, tolerance_mm: float = CONTACT_TOLERANCE_MM,
               max_episode_steps: int = 3000, commands: CommandConfig = CommandConfig(), progress=None,
               scene=None, episode_end: str = 'judge') -> dict:
    """``steps`` random command steps through scene ``name`` (see the module doc); returns the figures.
    ``progress``: an object with ``update(n)`` (tqdm) or None. ``scene``: a prebuilt Scene (else built).
    ``episode_end``: ``judge`` ends an episode at the judge's outcome (as the simulator node does); ``physics``
    only when the wire leaves the vessel, jams or reaches ``max_episode_steps`` (so the random walk goes on
    past a wrong branch, deeper into the tree)."""
    if episode_end not in EPISODE_ENDS:
        raise ValueError(f'episode_end must be one of {EPISODE_ENDS}, got {episode_end!r}')
    if steps < 1:
        raise ValueError(f'steps must be >= 1, got {steps}')
    if not tolerance_mm >= 0:
        raise ValueError(f'tolerance_mm must be >= 0, got {tolerance_mm}')
    from guidewire_sim.core.episode import EpisodeJudge, JamWatch
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene

    t_build = time.perf_counter()
    sc = scene if scene is not None else build_scene(name, moving=moving, seed=seed)
    sim = Simulator(sc.motion, sc.wire)
    build_s = time.perf_counter() - t_build
    rng = np.random.default_rng(seed)
    targets = [t.name for t in sc.tree.targets] or [None]
    out = {'scene': name, 'moving': moving, 'seed': seed, 'episode_end': episode_end, 'steps': 0, 'episodes': 0,
           'nan_steps': 0, 'nan_first': None, 'max_penetration_mm': 0.0, 'max_penetration_unconverged_mm': 0.0,
           'nodes_outside': 0, 'nodes_outside_unconverged': 0, 'steps_outside': 0, 'outside': [],
           'steps_outside_unconverged': 0, 'out_of_vessel_steps': 0,
           'non_converged_steps': 0, 'non_converged': [], 'exceptions': [], 'clamped_steps': 0,
           'reversals': 0, 'outcomes': {}, 'tolerance_mm': tolerance_mm, 'build_s': build_s}
    step_time = 0.0
    t_wall = time.perf_counter()
    last_v = 0.0
    while out['steps'] < steps:
        target = targets[int(rng.integers(len(targets)))]
        rot0 = float(rng.uniform(-math.pi, math.pi))
        sim.reset(initial_rotation_rad=rot0)
        judge = EpisodeJudge(sc.tree, target)
        jam = JamWatch()
        gen = RandomCommands(rng, commands)
        episode = out['episodes']
        out['episodes'] += 1
        verdict = 'running'
        k = 0
        while verdict == 'running' and out['steps'] < steps:
            v, w = gen()
            if v * last_v < 0:
                out['reversals'] += 1
            last_v = v if v else last_v
            t0 = time.perf_counter()
            try:
                res = sim.step(v, w)
            except Exception as exc:  # noqa: BLE001 - a soak reports every failure, it does not stop at one
                step_time += time.perf_counter() - t0
                if len(out['exceptions']) < MAX_LISTED:
                    out['exceptions'].append({'scene': name, 'episode': episode, 'step': k, 'command': [v, w],
                                              'error': f'{type(exc).__name__}: {exc}'})
                out['steps'] += 1
                verdict = 'exception'
                break
            step_time += time.perf_counter() - t0
            out['steps'] += 1
            k += 1
            st = res.state
            out['clamped_steps'] += res.clamped
            if not _state_finite(st):
                out['nan_steps'] += 1
                if out['nan_first'] is None:
                    out['nan_first'] = {'episode': episode, 'step': k, 'command': [v, w]}
            pen = st.penetration_mm if math.isfinite(st.penetration_mm) else math.inf
            outside = int(np.count_nonzero(st.wall_distance_mm[st.first_free_node:] > tolerance_mm))
            if res.converged:
                out['max_penetration_mm'] = max(out['max_penetration_mm'], pen)
                out['nodes_outside'] += outside
                if pen > tolerance_mm:
                    out['steps_outside'] += 1
                    if len(out['outside']) < MAX_LISTED:
                        out['outside'].append({'scene': name, 'episode': episode, 'step': k,
                                               'penetration_mm': pen, 'nodes': outside, 'command': [v, w]})
            else:
                out['max_penetration_unconverged_mm'] = max(out['max_penetration_unconverged_mm'], pen)
                out['nodes_outside_unconverged'] += outside
                out['steps_outside_unconverged'] += pen > tolerance_mm
                out['non_converged_steps'] += 1
                if len(out['non_converged']) < MAX_LISTED:
                    out['non_converged'].append({'scene': name, 'episode': episode, 'step': k,
                                                 'time_s': round(sim.time_s, 4), 'command': [v, w],
                                                 'iterations': res.iterations})
            out['out_of_vessel_steps'] += st.out_of_vessel
            if episode_end == 'judge':
                verdict = judge.evaluate(st.tip_mm, st.out_of_vessel, sim.time_s,
                                         sim.centerline_points_now() if moving else None)
            else:
                verdict = _PHYSICS_FAILURE if st.out_of_vessel else _RUNNING
            verdict = jam.update(verdict, res.converged, sim.config.dt_s).outcome
            if verdict == 'running' and k >= max_episode_steps:
                verdict = 'step_limit'
            if progress is not None:
                progress.update(1)
        out['outcomes'][verdict] = out['outcomes'].get(verdict, 0) + 1
    wall = time.perf_counter() - t_wall
    out['step_s'] = step_time
    out['wall_s'] = wall
    out['steps_per_s'] = out['steps'] / step_time if step_time > 0 else 0.0
    out['steps_per_s_wall'] = out['steps'] / wall if wall > 0 else 0.0
    out['ok'] = ok(out)
    return out


def ok(result: dict) -> bool:
    """The pass criterion: no NaN, no exception, no converged step with a node or edge middle beyond the lumen
    by more than the tolerance, no step with the wire out of the vessel."""
    return (result['nan_steps'] == 0 and not result['exceptions'] and result['steps_outside'] == 0
            and result['nodes_outside'] == 0 and result['out_of_vessel_steps'] == 0)


#: the long form's default split of 10^6 steps, weighted towards the fast Y (steps/s on one core:
#: Y ~3,700, liver ~880, heart ~390), so it finishes in ~20-40 min on a shared 2-core machine
LONG_SPLIT = {'ybif': 600_000, 'liver': 250_000, 'heart': 150_000}
#: the short form (CI)
SHORT_SPLIT = {'ybif': 3000, 'liver': 3000, 'heart': 3000}


def run_soak(split: dict[str, int], seed: int = 0, moving: bool = True, tolerance_mm: float = CONTACT_TOLERANCE_MM,
             progress: bool = False, episode_end: str = 'judge') -> dict:
    """Soak every scene of ``split`` (name -> steps); totals over the scenes plus ``scenes`` (per scene)."""
    for name, n in split.items():
        if not isinstance(n, int) or n < 1:
            raise ValueError(f'steps of scene {name!r} must be a positive integer, got {n!r}')
    from guidewire_sim.core.scenes import SCENES
    unknown = sorted(set(split) - set(SCENES))
    if unknown:
        raise ValueError(f'unknown scene(s) {unknown}; choose from {list(SCENES)}')
    results = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sum(split.values()), unit='step', desc='sim soak', mininterval=2.0)
    try:
        for i, (name, n) in enumerate(split.items()):
            if bar is not None:
                bar.set_postfix_str(name)
            results[name] = soak_scene(name, n, seed=seed + i, moving=moving, tolerance_mm=tolerance_mm,
                                       progress=bar, episode_end=episode_end)
    finally:
        if bar is not None:
            bar.close()
    return summarize(results)


def summarize(results: dict[str, dict]) -> dict:
    rs = list(results.values())
    total_steps = sum(r['steps'] for r in rs)
    out = {
        'steps': total_steps,
        'split': {k: r['steps'] for k, r in results.items()},
        'episodes': sum(r['episodes'] for r in rs),
        'nan_steps': sum(r['nan_steps'] for r in rs),
        'exceptions': sum(len(r['exceptions']) for r in rs),
        'max_penetration_mm': max(r['max_penetration_mm'] for r in rs),
        'max_penetration_unconverged_mm': max(r['max_penetration_unconverged_mm'] for r in rs),
        'nodes_outside': sum(r['nodes_outside'] for r in rs),
        'nodes_outside_unconverged': sum(r['nodes_outside_unconverged'] for r in rs),
        'steps_outside': sum(r['steps_outside'] for r in rs),
        'steps_outside_unconverged': sum(r['steps_outside_unconverged'] for r in rs),
        'out_of_vessel_steps': sum(r['out_of_vessel_steps'] for r in rs),
        'non_converged_steps': sum(r['non_converged_steps'] for r in rs),
        'tolerance_mm': rs[0]['tolerance_mm'],
        'episode_end': rs[0]['episode_end'],
        'step_s': sum(r['step_s'] for r in rs),
        'wall_s': sum(r['wall_s'] + r['build_s'] for r in rs),
        'steps_per_s': {k: r['steps_per_s'] for k, r in results.items()},
        'ok': all(r['ok'] for r in rs),
        'scenes': results,
    }
    return out
