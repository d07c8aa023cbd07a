"""A simple oracle controller (it sees the true tree) and the branch-entry experiment.

The oracle pushes at constant speed and turns the wire so that the direction the pre-curved tip bends to
(m1 at the middle of the tip), projected on the plane normal to the local centerline, points towards the
next branch on the path (its centerline a few mm past the bifurcation). It is a behaviour check of the
physics (a wire that is turned the right way must enter the branch), not the learned controller.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .anatomy import VesselTree
from .episode import EpisodeJudge, Outcome, time_limit_s
from .simulator import Simulator


@dataclass(frozen=True)
class OracleConfig:
    insertion_mm_s: float = 20.0
    gain_per_s: float = 8.0        # rotation rate per radian of heading error
    look_ahead_mm: float = 4.0     # aim this far into the next branch


def _next_branch_direction(tree: VesselTree, path: list[int], tip: np.ndarray, look_ahead_mm: float):
    """Local centerline tangent near the tip and the direction to the next branch on the path."""
    cp = tree.closest(tip, branches=path)
    b = tree.branch(cp.branch)
    k = cp.index
    tangent = b.points[k + 1] - b.points[k]
    tangent /= np.linalg.norm(tangent)
    pos = path.index(cp.branch)
    if pos + 1 < len(path):
        nxt = tree.branch(path[pos + 1])
        s = nxt.arc_length
        j = int(np.searchsorted(s, look_ahead_mm))
        aim = nxt.points[min(j, len(s) - 1)]
        base = nxt.points[0]
    else:
        return tangent, None
    d = aim - base
    return tangent, d


def oracle_command(sim: Simulator, tree_now: VesselTree, target: str, cfg: OracleConfig) -> tuple[float, float]:
    """(insertion mm/s, rotation rad/s) of the oracle."""
    st = sim.state
    path = tree_now.target_path(target)
    tangent, d = _next_branch_direction(tree_now, path, st.tip_mm, cfg.look_ahead_mm)
    if d is None:
        return cfg.insertion_mm_s, 0.0
    k = sim.rod.tip_bend_direction()
    t = st.frames[-1, :, 2]
    kp = k - np.dot(k, tangent) * tangent
    dp = d - np.dot(d, tangent) * tangent
    if np.linalg.norm(kp) < 1e-9 or np.linalg.norm(dp) < 1e-9:
        return cfg.insertion_mm_s, 0.0
    err = math.atan2(np.dot(np.cross(kp, dp), tangent), np.dot(kp, dp))
    # turning the proximal end by +phi turns the material frame about the wire tangent (~ +t)
    sign = 1.0 if np.dot(t, tangent) >= 0 else -1.0
    return cfg.insertion_mm_s, float(np.clip(cfg.gain_per_s * err * sign, -2 * math.pi, 2 * math.pi))


def run_episode(sim: Simulator, target: str, initial_rotation_rad: float, cfg: OracleConfig = OracleConfig(),
                max_steps: int | None = None, record: bool = False) -> dict:
    """Run the oracle to an outcome; returns outcome, time, max penetration (and the tip path if recorded)."""
    sim.reset(initial_rotation_rad=initial_rotation_rad)
    judge = EpisodeJudge(target, time_limit_s(sim.tree, target, cfg.insertion_mm_s))
    pen = 0.0
    pen_bad = 0.0
    tips = []
    outcome = Outcome.RUNNING
    steps = 0
    failed = 0
    while outcome == Outcome.RUNNING:
        tree_now = sim.vessels_now() if sim.motion.max_displacement_mm else sim.tree
        v, w = oracle_command(sim, tree_now, target, cfg)
        res = sim.step(v, w)
        failed += not res.converged
        steps += 1
        # a non-converged step keeps the last solution while the vessel moves on: not a physical state
        if res.converged:
            pen = max(pen, res.state.penetration_mm)
        else:
            pen_bad = max(pen_bad, res.state.penetration_mm)
        if record:
            tips.append(res.state.tip_mm.copy())
        tree_now = sim.vessels_now() if sim.motion.max_displacement_mm else sim.tree
        outcome = judge.outcome(tree_now, res.state.tip_mm, sim.time_s, res.state.out_of_vessel)
        if max_steps is not None and steps >= max_steps:
            break
    out = {'outcome': outcome.value, 'time_s': sim.time_s, 'steps': steps, 'max_penetration_mm': pen,
           'failed_steps': failed, 'max_penetration_unconverged_mm': pen_bad}
    if record:
        out['tip_path_mm'] = np.array(tips)
    return out


def branch_entry_rate(sim: Simulator, targets: list[str], episodes_per_target: int, seed: int = 0,
                      cfg: OracleConfig = OracleConfig(), progress=None) -> dict:
    """Fraction of oracle episodes that reach each target, from random initial rotations."""
    rng = np.random.default_rng(seed)
    res: dict = {}
    for tgt in targets:
        outcomes = []
        for _ in range(episodes_per_target):
            r = run_episode(sim, tgt, float(rng.uniform(-math.pi, math.pi)), cfg)
            outcomes.append(r)
            if progress is not None:
                progress.update(1)
        res[tgt] = {'success_rate': float(np.mean([o['outcome'] == 'success' for o in outcomes])),
                    'episodes': episodes_per_target,
                    'outcomes': {k: int(sum(o['outcome'] == k for o in outcomes))
                                 for k in ('success', 'failure', 'timeout')},
                    'max_penetration_mm': float(max(o['max_penetration_mm'] for o in outcomes)),
                    'failed_steps': int(sum(o['failed_steps'] for o in outcomes))}
    return res
