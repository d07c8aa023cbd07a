"""Penetration of the wire into the wall and tip-to-centerline distance over Table I episodes."""
import json
import sys

import numpy as np

from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import policy_action
from nav_policy.evaluation_cli import load_policy

SHIPPED = 'ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip'
anatomy, condition, eps = sys.argv[1], sys.argv[2], [int(x) for x in sys.argv[3].split(',')]
policy = load_policy(SHIPPED)
spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=100, seed=0)
env = GuidewireNavEnv(build_scenarios(spec), EnvConfig.with_driver('retry-search-short'))
seeds = episode_seeds(spec)
for e in eps:
    obs, info = env.reset(seed=int(seeds[e]))
    done = False
    pens, dcl = [], []
    while not done:
        a = policy_action(policy, obs, True)
        obs, _, term, trunc, info = env.step(a)
        done = term or trunc
        st = env.episode.sim.state
        pens.append(st.penetration_mm)
        dcl.append(env._last.distance_to_centerline_mm)
    pens, dcl = np.array(pens), np.array(dcl)
    print(json.dumps(dict(ep=e, target=info['target'], outcome=info['outcome'], t=round(info['elapsed_s'],2),
        pen_max=round(float(pens.max()),3), pen_p99=round(float(np.percentile(pens,99)),3),
        frac_pen_gt_0_1=round(float((pens>0.1).mean()),3), dcl_max=round(float(dcl.max()),2))), flush=True)
