"""Experiment: d_v from the tip's velocity relative to the vessel (the controller's centerlines' motion at the
tip's projection) instead of its world velocity; the shipped policy, evaluation only.
python reldv.py CONDITION CELLS [EPISODES] [IDX] [--base] [--table] [--stats]"""
import json
import sys
import time

import numpy as np

import nav_policy.core.env as envmod
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.observation import ObservationBuilder
from nav_policy.core.training import run_policy_episode
from nav_policy.evaluation_cli import load_policy

STATS = {'world': [], 'rel': []}


class RelDvBuilder(ObservationBuilder):
    def reset(self):
        super().reset()
        self._tip_prev_rel = None

    def update(self, shape_mm, centerline_points_mm, action):
        s_prev = None if self._s_prev is None else float(self._s_prev[0])
        q_old = None
        if s_prev is not None and centerline_points_mm is not None:
            q_old = self.path.point_at(np.array([s_prev]))[0].copy()
        ob = super().update(shape_mm, centerline_points_mm, action)
        tip = np.asarray(shape_mm, float)[-1]
        if self._tip_prev_rel is not None:
            v = (tip - self._tip_prev_rel) / self.dt_s
            if q_old is not None:
                v = v - (self.path.point_at(np.array([s_prev]))[0] - q_old) / self.dt_s
            n_gamma = self.path.tangent_at(np.array([ob.s_tip_mm]))[0]
            dv = float(np.clip(np.dot(v, n_gamma) / self.config.speed_scale_mm_s, -2.0, 2.0))
            STATS['world'].append(float(ob.vector[-1]))
            STATS['rel'].append(dv)
            if not BASE:
                ob.vector[-1] = dv
        self._tip_prev_rel = tip.copy()
        return ob


BASE = '--base' in sys.argv


def main():
    args = [a for a in sys.argv[1:] if not a.startswith('--')]
    table = '--table' in sys.argv
    condition, cells = args[0], args[1]
    episodes = int(args[2]) if len(args) > 2 else 20
    idx = None if len(args) <= 3 or args[3] == '-' else [int(i) for i in args[3].split(',')]
    envmod.ObservationBuilder = RelDvBuilder
    policy = load_policy('ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip')
    cfg = EnvConfig.with_driver('retry-search-short')
    out = {'dv': 'world' if BASE else 'relative', 'condition': condition}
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
    w, r = np.array(STATS['world']), np.array(STATS['rel'])
    out['dv_world_mean_abs'] = round(float(np.abs(w).mean()), 3) if len(w) else None
    out['dv_rel_mean_abs'] = round(float(np.abs(r).mean()), 3) if len(r) else None
    out['dv_world_p95_abs'] = round(float(np.percentile(np.abs(w), 95)), 3) if len(w) else None
    out['dv_rel_p95_abs'] = round(float(np.percentile(np.abs(r), 95)), 3) if len(r) else None
    out['wall_s'] = round(time.time() - t0, 1)
    print(json.dumps(out), flush=True)


if __name__ == '__main__':
    main()
