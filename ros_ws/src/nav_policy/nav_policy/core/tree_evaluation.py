"""A policy on the procedural trees of a split (issue 38): the validation trees (choosing) and the held-out test
trees (judging; seeds never used in training or choosing).

Episode ``i`` is seeded from ``seed`` (:func:`~.evaluation.episode_seeds`); it draws a tree of the split's first
``trees``, a target, an initial rotation, and with ``motion_probability`` a random smooth motion (the controller
then sees the true current centerlines). The random baseline runs uniformly random actions of the policy's own
interface (rotation only through the insertion driver, or insertion and rotation through the safety layer).
"""
from __future__ import annotations

import numpy as np

from .evaluation import RandomPolicy, wilson_interval
from .policies import env_config_for
from .rollout import run_policy_episode
from .tree_scenarios import RandomTreeScenarios, RandomTreeSource

SPLITS_JUDGED = ('validation', 'test')


def tree_scenarios(split: str, trees: int, motion_probability: float = 0.5) -> RandomTreeScenarios:
    if split not in SPLITS_JUDGED:
        raise ValueError(f'trees are judged on {SPLITS_JUDGED}, not {split!r} (the training split)')
    return RandomTreeScenarios(RandomTreeSource(split=split, first_index=0, count=trees,
                                                motion_probability=motion_probability))


def _run(policy, env_config, scen, seeds, bar) -> list[dict]:
    from .env import GuidewireNavEnv
    env = GuidewireNavEnv(scen, env_config)
    out = []
    for s in seeds:
        r = run_policy_episode(env, policy, seed=int(s))
        r['tree'] = env.episode.tree.name
        r['moving'] = env.episode.moving
        out.append(r)
        if bar is not None:
            bar.update(1)
    return out


def summarize_trees(results: list[dict]) -> dict:
    n = len(results)
    k = sum(r['outcome'] == 'success' for r in results)
    lo, hi = wilson_interval(k, n)
    per_tree: dict[str, dict] = {}
    for r in results:
        t = per_tree.setdefault(r['tree'], {'episodes': 0, 'successes': 0})
        t['episodes'] += 1
        t['successes'] += r['outcome'] == 'success'
    moving = [r for r in results if r['moving']]
    static = [r for r in results if not r['moving']]
    return {'episodes': n, 'success_rate': k / n if n else None, 'success_ci95': [lo, hi],
            'outcomes': {o: sum(r['outcome'] == o for r in results) for o in ('success', 'failure', 'timeout')},
            'static': {'episodes': len(static), 'successes': sum(r['outcome'] == 'success' for r in static)},
            'moving': {'episodes': len(moving), 'successes': sum(r['outcome'] == 'success' for r in moving)},
            'mean_time_to_target_s': float(np.mean([r['time_s'] for r in results if r['outcome'] == 'success']))
            if k else None,
            'per_tree': per_tree}


def evaluate_trees(policy, split: str, trees: int, episodes: int, seed: int = 0, motion_probability: float = 0.5,
                   driver: str | None = None, random_episodes: int = 0, progress: bool = False) -> dict:
    """Success of ``policy`` on the first ``trees`` trees of ``split`` (and of random actions, when asked)."""
    if trees < 1 or episodes < 1 or random_episodes < 0:
        raise ValueError('need trees >= 1, episodes >= 1 and random_episodes >= 0')
    env_config = env_config_for(policy, driver)
    seeds = np.random.default_rng(seed).integers(0, 2 ** 31, size=episodes)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=episodes + random_episodes, desc=f'{split} trees', unit='ep', leave=False)
    try:
        res = summarize_trees(_run(policy, env_config, tree_scenarios(split, trees, motion_probability), seeds, bar))
        res.update({'split': split, 'trees': trees, 'seed': seed, 'motion_probability': motion_probability,
                    'interface': 'learned' if env_config.learned is not None else f'driver {driver or "default"}'})
        if random_episodes:
            rnd = RandomPolicy(seed + 1, env_config.action_dim)
            rseeds = np.random.default_rng(seed + 1).integers(0, 2 ** 31, size=random_episodes)
            res['random'] = summarize_trees(_run(rnd, env_config, tree_scenarios(split, trees, motion_probability),
                                                 rseeds, bar))
    finally:
        if bar is not None:
            bar.close()
    return res
