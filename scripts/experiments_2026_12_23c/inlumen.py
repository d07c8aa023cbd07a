"""Experiment: the wrong-branch retry trigger only while the tip is outside the path's lumen (distance to the
path centerline >= the path radius there), so a tip at the carina that the chord geometry places 0.3 diameters
'into' the wrong branch, but that is still inside the path's vessel, is not drawn back.
python inlumen.py CONDITION CELLS [EPISODES] [IDX] [--base] [--table]"""
import json
import sys
import time

import numpy as np

import nav_policy.core.env as envmod
from nav_policy.core.driver import InsertionDriver
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.observation import ObservationBuilder
from nav_policy.core.training import run_policy_episode
from nav_policy.evaluation_cli import load_policy

STATS = {'suppressed_steps': 0, 'trigger_steps': 0}


class RadiusBuilder(ObservationBuilder):
    def update(self, shape_mm, centerline_points_mm, action):
        ob = super().update(shape_mm, centerline_points_mm, action)
        ob.path_radius_mm = float(self.path.radius_at(np.array([ob.s_tip_mm]))[0])
        return ob


class InLumenDriver(InsertionDriver):
    def _retry_command(self, ob):
        if ob.wrong_branch_diameters >= self.config.retry_trigger_diameters:
            STATS['trigger_steps'] += 1
            if ob.distance_to_centerline_mm < ob.path_radius_mm:
                STATS['suppressed_steps'] += 1
                saved = ob.wrong_branch_diameters
                ob.wrong_branch_diameters = 0.0
                try:
                    return super()._retry_command(ob)
                finally:
                    ob.wrong_branch_diameters = saved
        return super()._retry_command(ob)


def main():
    args = [a for a in sys.argv[1:] if not a.startswith('--')]
    base, table = '--base' in sys.argv, '--table' in sys.argv
    condition, cells = args[0], args[1]
    episodes = int(args[2]) if len(args) > 2 else 20
    idx = None if len(args) <= 3 or args[3] == '-' else [int(i) for i in args[3].split(',')]
    envmod.ObservationBuilder = RadiusBuilder
    if not base:
        envmod.InsertionDriver = InLumenDriver
    policy = load_policy('ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip')
    cfg = EnvConfig.with_driver('retry-search-short')
    out = {'driver': 'base' if base else 'inlumen', 'condition': condition}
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
