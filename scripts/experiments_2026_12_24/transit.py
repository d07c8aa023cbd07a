"""Prototype: transit speed. Where the tip is more than TRANSIT_BEFORE diameters before the next bifurcation on the
path, or past the last one, the driver advances at the top of its speed range; on entering a bifurcation's region
it draws a fresh random speed (the random protocol there, as before).
python transit.py CONDITION CELLS [EPISODES] [--base] [--table] [--before D]"""
import json
import sys
import time

import nav_policy.core.env as envmod
from nav_policy.core.driver import InsertionDriver
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import run_policy_episode
from nav_policy.evaluation_cli import load_policy

TRANSIT_BEFORE = 2.0


class TransitDriver(InsertionDriver):
    def reset(self, rng):
        super().reset(rng)
        self._in_transit = False

    def _retry_command(self, ob):
        v = super()._retry_command(ob)
        transit = not (ob.past_junction_diameters >= -TRANSIT_BEFORE)      # NaN (none left) too
        if self._in_transit and not transit:        # entering a region: a fresh random speed
            self.speed_mm_s = float(self._rng.uniform(*self.config.insertion_mm_s_range))
            if v > 0.0:
                v = self.speed_mm_s
        self._in_transit = transit
        if transit and v == self.speed_mm_s and v > 0.0:
            return self.config.insertion_mm_s_range[1]
        return v


def main():
    global TRANSIT_BEFORE
    argv = sys.argv[1:]
    if '--before' in argv:
        i = argv.index('--before')
        TRANSIT_BEFORE = float(argv[i + 1])
        del argv[i:i + 2]
    args = [a for a in argv if not a.startswith('--')]
    base, table = '--base' in argv, '--table' in argv
    condition, cells = args[0], args[1]
    episodes = int(args[2]) if len(args) > 2 else 20
    if not base:
        envmod.InsertionDriver = TransitDriver
    policy = load_policy('ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip')
    cfg = EnvConfig.with_driver('retry-search-short')
    out = {'driver': 'base' if base else f'transit{TRANSIT_BEFORE:g}', 'condition': condition}
    total, t0, times = 0, time.time(), []
    for cell in cells.split(','):
        anatomy, gs = cell.split(':')
        spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=episodes, seed=0,
                        **({} if table else {'anatomy_seed': int(gs)}))
        env = GuidewireNavEnv(build_scenarios(spec), cfg)
        res = []
        for k, seed in enumerate(episode_seeds(spec)):
            r = run_policy_episode(env, policy, seed=int(seed))
            res.append((k, r['target'], r['outcome'], round(r['time_s'], 2)))
            if r['outcome'] == 'success':
                times.append(r['time_s'])
        out[cell] = sum(x[2] == 'success' for x in res)
        out[cell + '_miss'] = [x for x in res if x[2] != 'success']
        total += out[cell]
    out['successes'] = total
    out['mean_success_time_s'] = round(sum(times) / max(len(times), 1), 3)
    out['wall_s'] = round(time.time() - t0, 1)
    print(json.dumps(out), flush=True)


if __name__ == '__main__':
    main()
