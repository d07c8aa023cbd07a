"""Time use per episode (shipped policy, a driver): outcome, time/limit, seconds advancing / retry pull-back /
other pull-back / held, retries. python timeuse.py CONDITION heart:1,heart:2 EPISODES [DRIVER] > out.jsonl"""
import json
import sys

from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import policy_action
from nav_policy.evaluation_cli import load_policy

SHIPPED = 'ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip'
condition, cells, n = sys.argv[1], sys.argv[2].split(','), int(sys.argv[3])
driver = sys.argv[4] if len(sys.argv) > 4 else 'retry-search-short'
policy = load_policy(SHIPPED)
for cell in cells:
    anatomy, _, gs = cell.partition(':')
    spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=n, seed=0, anatomy_seed=int(gs))
    env = GuidewireNavEnv(build_scenarios(spec), EnvConfig.with_driver(driver))
    for e, s in enumerate(episode_seeds(spec)):
        obs, info = env.reset(seed=int(s))
        judge = env._judge
        drv = env._driver
        use = {'advance': 0.0, 'retry_back': 0.0, 'pull_back': 0.0, 'held': 0.0}
        done = False
        while not done:
            a = policy_action(policy, obs, True)
            in_retry = drv._retry_left_s > 0.0
            obs, _, term, trunc, info = env.step(a)
            v = info['insertion_mm_s']
            dt = env.episode.sim.config.dt_s
            retrying = in_retry or drv._retry_left_s > 0
            key = 'held' if v == 0.0 else ('advance' if v > 0 else ('retry_back' if retrying else 'pull_back'))
            use[key] += dt
            done = term or trunc
        print(json.dumps({'cell': cell, 'episode': e, 'target': info['target'], 'outcome': info['outcome'],
                          'time_s': round(info['elapsed_s'], 2), 'limit_s': round(judge.time_limit_s, 2),
                          'retries': info['retries'], **{k: round(v, 2) for k, v in use.items()}}), flush=True)
