"""Prototype: omega-seeking turn on the retries out of a wrong branch (instead of the blind search turn).

After the pull-back of a retry started by the wrong-branch trigger, the driver holds the insertion and turns the
wire at SEEK_RAD_S in the direction that makes omega fall (probe PROBE_S, flip once if it did not fall), until
omega <= TARGET, or omega rises OVERSHOOT above its minimum (the minimum passed), or MAX_S.
python seek.py CONDITION CELLS [EPISODES] [IDX] [--base] [--table]
CELLS: heart:1,liver:2 (validation growth seeds) or heart:0 with --table (Table I's 100-episode spec)
"""
import json
import math
import sys
import time

import nav_policy.core.env as envmod
from nav_policy.core.driver import InsertionDriver
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import run_policy_episode
from nav_policy.evaluation_cli import load_policy

SEEK_RAD_S = math.pi
PROBE_S = 0.15
TARGET = -0.85
OVERSHOOT = 0.1
MAX_S = 1.2
BACK_TO_MIN = True
STATS = {'seeks': 0, 'seek_s': 0.0}


class SeekDriver(InsertionDriver):
    def reset(self, rng):
        super().reset(rng)
        self._seek = None          # None | 'pending' | dict

    def _start_retry(self, ob):
        v = super()._start_retry(ob)
        if ob.wrong_branch_diameters > 0.0:      # out of a wrong branch: seek instead of the blind turn
            self._turn_left_rad = 0.0
            self._seek = 'pending'
        return v

    def command(self, tip_mm, observation=None):
        if self._seek == 'pending' and self._retry_left_s <= 0.0:
            self._seek = {'t': 0.0, 'd': self._search_sign or 1.0, 'om0': observation.omega,
                          'min': observation.omega, 'flipped': False, 'j': observation.next_junction,
                          'roll': 0.0, 'roll_min': 0.0}
            STATS['seeks'] += 1
        if isinstance(self._seek, dict):
            s, om = self._seek, observation.omega
            if s['t'] > 0.0 and om < s['min']:
                s['min'], s['roll_min'] = om, s['roll']
            done = (om <= TARGET or s['t'] >= MAX_S or observation.next_junction != s['j']
                    or not math.isfinite(om))
            if not done and not s['flipped']:
                if (s['t'] >= PROBE_S and om > s['om0'] - 0.03) or om > s['om0'] + 0.05:
                    s['d'], s['flipped'], s['om0'], s['min'], s['roll_min'] = -s['d'], True, om, om, s['roll']
            elif not done and om > s['min'] + OVERSHOOT:
                done = True
                if BACK_TO_MIN:
                    self._turn_left_rad = s['roll_min'] - s['roll']
            if done:
                self._seek = None
                self._tips.clear()
            else:
                s['t'] += self.dt_s
                STATS['seek_s'] += self.dt_s
                self.rotation_rad_s = s['d'] * SEEK_RAD_S
                s['roll'] += self.rotation_rad_s * self.dt_s
                return 0.0
        return super().command(tip_mm, observation)


def main():
    args = [a for a in sys.argv[1:] if not a.startswith('--')]
    base, table = '--base' in sys.argv, '--table' in sys.argv
    condition, cells = args[0], args[1]
    episodes = int(args[2]) if len(args) > 2 else 20
    idx = None if len(args) <= 3 or args[3] == '-' else [int(i) for i in args[3].split(',')]
    if not base:
        envmod.InsertionDriver = SeekDriver
    policy = load_policy('ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip')
    cfg = EnvConfig.with_driver('retry-search-short')
    out = {'driver': 'base' if base else 'seek', 'condition': condition}
    total, t0 = 0, time.time()
    for cell in cells.split(','):
        anatomy, gs = cell.split(':')
        spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=episodes, seed=0,
                        **({} if table else {'anatomy_seed': int(gs)}))
        env = GuidewireNavEnv(build_scenarios(spec), cfg)
        res = []
        for k, seed in enumerate(episode_seeds(spec)):
            if idx is not None and k not in idx:
                continue
            r = run_policy_episode(env, policy, seed=int(seed))
            res.append((k, r['target'], r['outcome'], round(r['time_s'], 2)))
        out[cell] = sum(x[2] == 'success' for x in res)
        out[cell + '_miss'] = [x for x in res if x[2] != 'success']
        total += out[cell]
    out['successes'] = total
    out.update(STATS)
    out['wall_s'] = round(time.time() - t0, 1)
    print(json.dumps(out), flush=True)


if __name__ == '__main__':
    main()
