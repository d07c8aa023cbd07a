"""One episode of a policy in the environment (evaluation, training's held-out evaluations, tests)."""
from __future__ import annotations

import numpy as np

from .controller import policy_action
from .env import GuidewireNavEnv


def run_policy_episode(env: GuidewireNavEnv, policy, seed: int | None = None, deterministic: bool = True,
                       record: bool = False) -> dict:
    """One episode with ``policy(obs) -> action`` (or an SB3 model); outcome, time, return, reward terms."""
    obs, info = env.reset(seed=seed)
    ret, steps = 0.0, 0
    terms = {'r_direction': 0.0, 'r_progress': 0.0, 'r_action': 0.0}
    tips = [info['tip_mm']] if record else None
    done = False
    while not done:
        action = policy_action(policy, obs, deterministic)
        obs, r, term, trunc, info = env.step(action)
        ret += r
        steps += 1
        for k in terms:
            terms[k] += info[k]
        if record:
            tips.append(info['tip_mm'])
        done = term or trunc
    out = {'outcome': info['outcome'], 'reason': info['reason'], 'target': info['target'],
           'time_s': info['elapsed_s'], 'steps': steps, 'return': ret, **terms}
    if record:
        out['tip_path_mm'] = np.asarray(tips)
    return out
