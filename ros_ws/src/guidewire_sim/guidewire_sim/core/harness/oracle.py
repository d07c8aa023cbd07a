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

from guidewire_sim.core.anatomy.tree import VesselTree
from guidewire_sim.core.episode import EpisodeJudge
from guidewire_sim.core.physics.simulator import Simulator


@dataclass(frozen=True)
class OracleConfig:
    insertion_mm_s: float = 20.0
    gain_per_s: float = 8.0        # rotation rate per radian of heading error
    look_ahead_mm: float = 4.0     # aim this far into the next branch
    stall_window_s: float = 0.4    # the tip moved less than stall_distance_mm in this time: it is caught
    stall_distance_mm: float = 1.0
    retract_s: float = 0.3         # then pull back this long at the insertion speed (what a clinician does)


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


class OracleController:
    """The oracle with its one piece of state: pull back when the tip is caught (on the carina, a wall)."""

    def __init__(self, target: str, cfg: OracleConfig = OracleConfig(), dt_s: float = 0.01) -> None:
        self.target, self.cfg, self.dt_s = target, cfg, dt_s
        self.reset()

    def reset(self) -> None:
        self._tips: list[np.ndarray] = []
        self._retract_left_s = 0.0

    def command(self, sim: Simulator, tree_now: VesselTree) -> tuple[float, float]:
        cfg = self.cfg
        v, w = oracle_command(sim, tree_now, self.target, cfg)
        if self._retract_left_s > 0.0:
            self._retract_left_s -= self.dt_s
            return -cfg.insertion_mm_s, w
        self._tips.append(sim.state.tip_mm.copy())
        window = max(1, int(round(cfg.stall_window_s / self.dt_s)))
        if len(self._tips) > window:
            self._tips.pop(0)
            if np.linalg.norm(self._tips[-1] - self._tips[0]) < cfg.stall_distance_mm:
                self._retract_left_s = cfg.retract_s
                self._tips.clear()
        return v, w


def run_episode(sim: Simulator, target: str, initial_rotation_rad: float, cfg: OracleConfig = OracleConfig(),
                max_steps: int | None = None, record: bool = False) -> dict:
    """Run the oracle to an outcome; returns outcome, time, max penetration (and the tip path if recorded)."""
    sim.reset(initial_rotation_rad=initial_rotation_rad)
    judge = EpisodeJudge(sim.tree, target)
    moving = bool(sim.motion.max_displacement_mm)
    pen = 0.0
    pen_bad = 0.0
    tips = []
    outcome = 'running'
    steps = 0
    failed = 0
    oracle = OracleController(target, cfg, sim.config.dt_s)
    while outcome == 'running':
        tree_now = sim.vessels_now() if sim.motion.max_displacement_mm else sim.tree
        v, w = oracle.command(sim, tree_now)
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
        outcome = judge.evaluate(res.state.tip_mm, res.state.out_of_vessel, sim.time_s,
                                 sim.centerline_points_now() if moving else None).outcome
        if max_steps is not None and steps >= max_steps:
            break
    out = {'outcome': outcome, 'time_s': sim.time_s, 'steps': steps, 'max_penetration_mm': pen,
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
