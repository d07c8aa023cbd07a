"""Which of several controllers reaches the target in each of the first N Table I episodes (static condition).

    .venv/bin/python scripts/bestof_controllers.py --anatomy liver --episodes 30 \
        ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip rule oracle:4,8 const:0 random:1

A diagnostic of how far the controllers tried so far are from the >= 97 % bar, not an evaluation command: the
episodes are those of ``gwnav policy eval --anatomy A --condition static --seed 0`` (same targets, initial
rotations and insertion-speed draws), and for each controller it prints the successes and, at the end, a
success matrix (one character per episode, ``x`` success) with the number of episodes that *any* of them solved.
Controllers: an SB3 policy file, ``rule[:THRESHOLD]`` (the fixed Omega rule), ``const:A`` (constant action A),
``random:SEED`` (uniform random actions) and ``oracle:GAIN,LOOK_AHEAD_MM`` -- the simple oracle of
``guidewire_sim.core.harness.oracle``, which sees the true tree and turns the tip towards the next branch on the path
(rotation rate GAIN per radian of heading error, aiming LOOK_AHEAD_MM into the branch), here with the
environment's random insertion driver instead of its own constant speed.
"""
import argparse
import json
import sys
import time

import numpy as np

from guidewire_sim.core.harness.oracle import OracleConfig, oracle_command
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, RandomPolicy, build_scenarios, episode_seeds
from nav_policy.core.training import run_policy_episode
from nav_policy.evaluation_cli import load_policy


class ConstantAction:
    def __init__(self, action: float) -> None:
        self.action = np.array([action], np.float32)

    def __call__(self, obs) -> np.ndarray:
        return self.action


class OracleAction:
    """The oracle's rotation rate as a normalised action (it reads the environment's true simulator state)."""

    def __init__(self, env: GuidewireNavEnv, gain_per_s: float, look_ahead_mm: float) -> None:
        self.env, self.cfg = env, OracleConfig(gain_per_s=gain_per_s, look_ahead_mm=look_ahead_mm)

    def __call__(self, obs) -> np.ndarray:
        ep = self.env.episode
        tree_now = ep.sim.vessels_now() if ep.moving else ep.sim.tree
        _, rate = oracle_command(ep.sim, tree_now, ep.target, self.cfg)
        return np.array([np.clip(rate / self.env.config.max_rotation_rad_s, -1.0, 1.0)], np.float32)


def make_controller(name: str, env: GuidewireNavEnv):
    try:
        if name.startswith('const:'):
            return ConstantAction(float(name[len('const:'):]))
        if name.startswith('random:'):
            return RandomPolicy(int(name[len('random:'):]))
        if name.startswith('oracle:'):
            gain, look = (float(v) for v in name[len('oracle:'):].split(','))
            return OracleAction(env, gain, look)
    except ValueError:
        raise ValueError(f'bad controller {name!r}: const:A, random:SEED, oracle:GAIN,LOOK_MM') from None
    return load_policy(name)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('controllers', nargs='+', help='policy .zip, rule[:T], const:A, random:SEED, oracle:G,L')
    parser.add_argument('--anatomy', default='liver', help='heart | liver | FILE.json (default %(default)s)')
    parser.add_argument('--episodes', type=int, default=30, help='first N episodes of seed 0 (default %(default)s)')
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error('--episodes must be >= 1')
    spec = EvalSpec(args.anatomy, 'static', args.episodes, seed=0)
    env = GuidewireNavEnv(build_scenarios(spec), EnvConfig())
    seeds = episode_seeds(spec)                  # the episodes of gwnav policy eval
    wins, targets = {}, []
    for name in args.controllers:
        try:
            controller = make_controller(name, env)
        except (ValueError, FileNotFoundError) as exc:
            parser.error(str(exc))
        t0 = time.perf_counter()
        results = [run_policy_episode(env, controller, seed=int(s)) for s in seeds]
        wins[name] = [r['outcome'] == 'success' for r in results]
        targets = [r['target'] for r in results]
        print(json.dumps({'controller': name, 'successes': int(sum(wins[name])),
                          'time_s': round(time.perf_counter() - t0, 1)}), flush=True)
    matrix = np.array(list(wins.values()))
    print(json.dumps({'anatomy': args.anatomy, 'episodes': args.episodes, 'any_success': int(matrix.any(0).sum()),
                      'targets': targets,
                      'matrix': {k: ''.join('x' if v else '.' for v in row) for k, row in wins.items()}}))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
