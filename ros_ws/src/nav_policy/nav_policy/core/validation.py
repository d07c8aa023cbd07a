"""The figures that choose what ships, on episodes that are not Table I's (``gwnav policy validate|heldout``).

* **Validation trees** (:func:`validate`): CT trees grown with other seeds than Table I's. Table I's heart and
  liver are the trees of growth seed 0 (``gwnav anatomy build heart|liver``); the same builders with seeds 1 and
  2 (``--anatomy-seed``) give other trees in the same CT vessels, with the same sizes and wire, so that policies
  and drivers can be chosen without looking at Table I's episodes. Each cell is ``gwnav policy eval --anatomy A
  --anatomy-seed S --condition C --episodes N --seed 0``.
* **Held-out Ys** (:func:`heldout`): the procedural Ys of the training run's held-out evaluations (shape seed
  ``SacConfig.heldout_shape_seed``, episode seeds 10,000 + i, deterministic actions), with more episodes than
  the training's 10; the rule that picks the policy to ship among training runs.
"""
from __future__ import annotations

import time

import numpy as np

from .env import EnvConfig
from .evaluation import EvalSpec, evaluate
from .rollout import run_policy_episode
from .training import HELDOUT_SEED_OFFSET, TrainConfig, heldout_env

#: the validation trees: ANATOMY:GROWTH_SEED; Table I's are seed 0
VALIDATION_CELLS = 'heart:1,heart:2,liver:1,liver:2'
VALIDATION_CONDITIONS = ('static', 'dynamic-update')


def parse_cells(text: str) -> list[tuple[str, int]]:
    """'heart:1,liver:2' -> [('heart', 1), ('liver', 2)]; ValueError on anything else, or on seed 0 (Table I's)."""
    cells = []
    for item in text.split(','):
        anatomy, _, seed = item.strip().partition(':')
        if anatomy not in ('heart', 'liver') or not seed.isdigit():
            raise ValueError(f'bad cell {item!r}: want heart:SEED or liver:SEED')
        if int(seed) == 0:
            raise ValueError(f"cell {item!r} is Table I's tree (seed 0), not a validation tree")
        cells.append((anatomy, int(seed)))
    return cells


def validate(policy, cells: list[tuple[str, int]], episodes: int, condition: str = 'static',
             env_config: EnvConfig = EnvConfig()) -> dict:
    """``policy`` on the validation trees ``cells``: successes, failures and timeouts per cell
    (``'heart:1': {...}``), ``successes`` in all, ``of`` episodes in all, ``wall_s``."""
    if condition not in VALIDATION_CONDITIONS:
        raise ValueError(f'validation condition must be one of {VALIDATION_CONDITIONS}, got {condition!r}')
    t0 = time.perf_counter()
    line, total = {}, 0
    for anatomy, seed in cells:
        res = evaluate(policy, EvalSpec(anatomy, condition, episodes, 0, anatomy_seed=seed), env_config)
        o = res['outcomes']
        line[f'{anatomy}:{seed}'] = {'success': o['success'], 'failure': o['failure'], 'timeout': o['timeout']}
        total += o['success']
    line['successes'] = total
    line['of'] = episodes * len(cells)
    line['wall_s'] = round(time.perf_counter() - t0, 1)
    return line


def heldout(policy, episodes: int, env_config: EnvConfig = EnvConfig()) -> dict:
    """``policy`` on ``episodes`` held-out Ys: successes, timeouts, mean return."""
    env = heldout_env(TrainConfig(env=env_config))
    res = [run_policy_episode(env, policy, seed=HELDOUT_SEED_OFFSET + i) for i in range(episodes)]
    outcomes = [r['outcome'] for r in res]
    return {'successes': outcomes.count('success'), 'timeouts': outcomes.count('timeout'),
            'mean_return': float(np.mean([r['return'] for r in res]))}
