"""Time of one control step of nav_policy_node's core (``NavigationController.step``: Omega, the policy, the
insertion driver) on the CT trees, fed the simulator's shapes and true current centerlines; prints one JSON line.

    .venv/bin/python scripts/controller_latency.py --episodes 3

At the policy's 0.01 s control period the budget is 10 ms a step (the node adds the message conversions).
"""
import argparse
import copy
import json
import sys
import time

import numpy as np

from nav_policy.cli import DEFAULT_POLICY
from nav_policy.core.controller import ControllerConfig, NavigationController
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.shape_sources import wire_shape
from nav_policy.evaluation_cli import load_policy


def main(argv):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--episodes', type=int, default=3, help='episodes per anatomy (default %(default)s)')
    p.add_argument('--policy', default=str(DEFAULT_POLICY), help='SB3 .zip or rule[:THRESHOLD] (default: shipped)')
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error('--episodes must be >= 1')
    policy = load_policy(a.policy)
    out = {}
    for anatomy in ('heart', 'liver'):
        spec = EvalSpec(anatomy, 'dynamic-update', a.episodes, 0)
        env = GuidewireNavEnv(build_scenarios(spec), EnvConfig.with_driver('retry-search-short'))
        times = []
        for seed in episode_seeds(spec):
            obs, info = env.reset(seed=int(seed))
            sim = env.episode.sim
            ctl = NavigationController(env.episode.tree, sim.wire.tip_length_mm, policy, ControllerConfig())
            ctl.start(info['target'], np.random.default_rng(0))
            ctl.driver = copy.deepcopy(env._driver)     # the env's driver: the env's episode, step by step
            done = False
            while not done:
                shape, centerlines = wire_shape(sim.state), sim.centerline_points_now()
                t0 = time.perf_counter()
                cmd = ctl.step(shape, centerlines)
                times.append(time.perf_counter() - t0)
                obs, _, term, trunc, info = env.step(np.array([cmd.action], np.float32))
                done = term or trunc
        ms = np.array(times) * 1e3
        out[anatomy] = {'steps': int(len(ms)), 'median_ms': round(float(np.median(ms)), 3),
                        'p99_ms': round(float(np.percentile(ms, 99)), 3), 'max_ms': round(float(ms.max()), 2)}
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
