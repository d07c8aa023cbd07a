"""Sampled actions after a retry (a prototype): the shipped SAC policy acts with its mean action, except while
the driver has retried at the tip's next bifurcation, when it samples from its Gaussian (torch seeded per
episode), so the re-approaches differ. python sample_eval.py CONDITION CELLS [IDX,...|-]"""
import json
import sys
import time

import torch
from common import SHIPPED, parse_idx

from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.evaluation_cli import load_policy

condition, cells = sys.argv[1], sys.argv[2]
idx = parse_idx(sys.argv[3] if len(sys.argv) > 3 else None)
policy = load_policy(SHIPPED)
out, total, sampled_steps, t0 = {'condition': condition}, 0, 0, time.time()
for cell in cells.split(','):
    anatomy, growth_seed = cell.split(':')
    spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=20, seed=0, anatomy_seed=int(growth_seed))
    env = GuidewireNavEnv(build_scenarios(spec), EnvConfig.with_driver('retry-search-short'))
    res = []
    for k, seed in enumerate(episode_seeds(spec)):
        if idx is not None and k not in idx:
            continue
        torch.manual_seed(int(seed))
        obs, info = env.reset(seed=int(seed))
        done = False
        while not done:
            d = env._driver
            retried_here = d._search_junction == env._last.next_junction and d._search_count > 0
            sampled_steps += retried_here
            action = policy.predict(obs, deterministic=not retried_here)[0]
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        res.append((k, info['target'], info['outcome'], round(info['elapsed_s'], 2)))
    out[cell] = sum(x[2] == 'success' for x in res)
    out[cell + '_miss'] = [x for x in res if x[2] != 'success']
    total += out[cell]
out['successes'] = total
out['sampled_steps'] = sampled_steps
out['wall_s'] = round(time.time() - t0, 1)
print(json.dumps(out), flush=True)
