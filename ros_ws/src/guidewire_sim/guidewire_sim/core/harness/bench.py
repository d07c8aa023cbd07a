"""Speed of the physics (``gwnav sim bench``): control steps of dt = 0.01 s per second on one core.

The wire is driven by the oracle through whole episodes (random targets and initial rotations), with
friction and the scene's motion, so contact, friction and moving walls are all exercised. Only
``Simulator.step`` is timed (the oracle and the outcome checks are the caller's cost, not the physics').
"""
from __future__ import annotations

import math
import time

import numpy as np

from guidewire_sim.core.episode import EpisodeJudge
from guidewire_sim.core.harness.oracle import OracleConfig, OracleController
from guidewire_sim.core.physics.simulator import Simulator
from guidewire_sim.core.scenes import build_scene


def bench_scene(name: str, steps: int = 2000, moving: bool = True, seed: int = 0, warmup: int = 50) -> dict:
    sc = build_scene(name, moving=moving, seed=seed)
    sim = Simulator(sc.motion, sc.wire)
    rng = np.random.default_rng(seed)
    targets = [t.name for t in sc.tree.targets]
    cfg = OracleConfig()
    step_time = 0.0
    counted = 0
    iters = []
    free_nodes = []
    failed = 0
    episodes = 0
    done = 0
    while done < steps + warmup:
        tgt = targets[int(rng.integers(len(targets)))]
        sim.reset(initial_rotation_rad=float(rng.uniform(-math.pi, math.pi)))
        judge = EpisodeJudge(sc.tree, tgt)
        oracle = OracleController(tgt, cfg, sim.config.dt_s)
        episodes += 1
        outcome = 'running'
        while outcome == 'running' and done < steps + warmup:
            tree_now = sim.vessels_now() if moving else sc.tree
            v, w = oracle.command(sim, tree_now)
            t0 = time.perf_counter()
            res = sim.step(v, w)
            dt = time.perf_counter() - t0
            done += 1
            if done > warmup:
                step_time += dt
                counted += 1
                iters.append(res.iterations)
                free_nodes.append(sim.rod.n - res.state.first_free_node)
                failed += not res.converged
            outcome = judge.evaluate(res.state.tip_mm, res.state.out_of_vessel, sim.time_s,
                                     sim.centerline_points_now() if moving else None).outcome
    return {'scene': name, 'moving': moving, 'friction': sim.config.friction, 'dt': sim.config.dt_s,
            'steps': counted, 'steps_per_s': counted / step_time, 'nodes': int(np.mean(free_nodes)),
            'nodes_total': sim.rod.n + 1, 'newton_iterations_mean': float(np.mean(iters)),
            'non_converged_steps': failed, 'episodes': episodes, 'segments': int(len(sim.grid.seg_a))}


def run_bench(scenes=('ybif', 'heart', 'liver'), steps: int = 2000, moving: bool = True, seed: int = 0) -> dict:
    """Bench every scene; the top-level keys are those of the first (the 4 mm Y bifurcation)."""
    results = [bench_scene(s, steps, moving, seed) for s in scenes]
    out = dict(results[0])
    out['scenes'] = {r['scene']: r for r in results}
    return out
