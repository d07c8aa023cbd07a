"""Success of policies on the training run's held-out bifurcations (prints one JSON line per policy).

    .venv/bin/python scripts/heldout_eval.py --episodes 20 rule out/policy_train/checkpoints/policy_25000.zip

The held-out set is the one ``gwnav policy train`` evaluates every 12,500 steps (``evaluations.csv``): the
procedural Ys of shape seed ``SacConfig.heldout_shape_seed`` (1), episode seeds 10,000 + i, deterministic
actions; more episodes than the training's 10 give a less noisy figure. ``rule`` is the fixed Omega rule
(as ``gwnav policy eval --policy``).
"""
import argparse
import json
import sys

import numpy as np

from nav_policy.core.driver import DRIVER_HELP, DRIVERS
from nav_policy.core.env import EnvConfig
from nav_policy.core.training import HELDOUT_SEED_OFFSET, TrainConfig, heldout_env, run_policy_episode
from nav_policy.evaluation_cli import load_policy


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('policies', nargs='+', help="SB3 policy .zip files, or 'rule[:THRESHOLD]'")
    parser.add_argument('--episodes', type=int, default=20, help='episodes per policy (default %(default)s)')
    parser.add_argument('--driver', choices=DRIVERS, default='paper', help=DRIVER_HELP)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error('--episodes must be >= 1')
    env = heldout_env(TrainConfig(env=EnvConfig.with_driver(args.driver)))
    for name in args.policies:
        try:
            policy = load_policy(name)      # one torch thread, as in the training's evaluations
        except (ValueError, FileNotFoundError) as exc:
            parser.error(str(exc))
        res = [run_policy_episode(env, policy, seed=HELDOUT_SEED_OFFSET + i) for i in range(args.episodes)]
        outcomes = [r['outcome'] for r in res]
        print(json.dumps({'policy': name, 'driver': args.driver, 'episodes': args.episodes,
                          'successes': outcomes.count('success'),
                          'timeouts': outcomes.count('timeout'),
                          'mean_return': float(np.mean([r['return'] for r in res]))}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
