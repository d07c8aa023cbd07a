"""Shared episode loop of the 2026-12-23 (second session) driver and wire probes: the episodes of
``scripts/validation_eval.py`` (growth seed per tree, episode seed 0, 20 per tree), run one by one."""
import json
import time

from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import run_policy_episode
from nav_policy.evaluation_cli import load_policy

SHIPPED = 'ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip'


def parse_idx(text):
    """'3,6,7' -> [3, 6, 7]; '-' or None -> None (every episode)."""
    return None if text in (None, '-') else [int(i) for i in text.split(',')]


def run_cells(cfg: EnvConfig, condition: str, cells: str, idx=None, episodes: int = 20, per_episode=None,
              **line) -> dict:
    """Successes and misses per ANATOMY:GROWTH_SEED cell with the shipped policy; prints and returns a JSON line.
    ``per_episode(env)`` is called after each episode (for counters)."""
    policy = load_policy(SHIPPED)
    out = {**line, 'condition': condition}
    total, t0 = 0, time.time()
    for cell in cells.split(','):
        anatomy, growth_seed = cell.split(':')
        spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=episodes, seed=0,
                        anatomy_seed=int(growth_seed))
        env = GuidewireNavEnv(build_scenarios(spec), cfg)
        res = []
        for k, seed in enumerate(episode_seeds(spec)):
            if idx is not None and k not in idx:
                continue
            r = run_policy_episode(env, policy, seed=int(seed))
            res.append((k, r['target'], r['outcome'], round(r['time_s'], 2)))
            if per_episode is not None:
                per_episode(env)
        out[cell] = sum(x[2] == 'success' for x in res)
        out[cell + '_miss'] = [x for x in res if x[2] != 'success']
        total += out[cell]
    out['successes'] = total
    out['wall_s'] = round(time.time() - t0, 1)
    print(json.dumps(out), flush=True)
    return out
