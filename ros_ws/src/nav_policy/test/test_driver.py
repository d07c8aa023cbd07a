"""The insertion driver: every preset reproduces the episodes recorded before the composed driver, open loop
(the same commands from the same inputs, step by step, exactly) and closed loop (same outcome, steps, retries and
final tip); the behaviours one by one; config validation; the presets' configs.

The reference episodes (``data/driver_outcomes.json``, ``data/driver_traces.npz``) were recorded 2026-12-24 by
:func:`record` with the driver of commit 84d2e11 (seven named variants of one flat config, before the composed
driver). Re-recording overwrites that reference: only for a deliberate change of a preset's behaviour, said so in
the commit::

    .venv/bin/python ros_ws/src/nav_policy/test/test_driver.py --record
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / 'data'
OUTCOMES = DATA / 'driver_outcomes.json'
TRACES = DATA / 'driver_traces.npz'
#: (anatomy, condition, episodes, seed, policy): 'shipped' (the shipped SAC policy) or 'random' (RandomPolicy(seed))
CASES = (('ybif', 'static', 3, 0, 'shipped'), ('heart', 'static', 2, 0, 'shipped'),
         ('liver', 'static', 2, 0, 'shipped'), ('heart', 'static', 2, 5, 'random'))


def _policy(kind: str, seed: int):
    from nav_policy.core.evaluation import RandomPolicy
    if kind == 'random':
        return RandomPolicy(seed)
    from nav_policy.cli import DEFAULT_POLICY
    from nav_policy.evaluation_cli import load_policy
    return load_policy(str(DEFAULT_POLICY))


class _Tap:
    """Wraps an env's driver: records every command's inputs and outputs."""

    def __init__(self, driver) -> None:
        self.driver, self.rows = driver, []

    def __getattr__(self, name):
        return getattr(self.driver, name)

    def command(self, tip_mm, observation=None):
        v = self.driver.command(tip_mm, observation)
        ob = observation
        rot = self.driver.rotation_rad_s
        self.rows.append([*np.asarray(tip_mm, float), ob.wrong_branch_diameters, ob.past_junction_diameters,
                          ob.s_tip_mm, ob.next_junction, v, math.nan if rot is None else rot, self.driver.retries])
        return v


def run_case(driver: str, case, trace: bool = False) -> list[dict]:
    """The episodes of ``case`` with the preset ``driver``: one dict each (and, with ``trace``, the driver's
    generator states at its reset and at the first command, and its per-step rows)."""
    from nav_policy.core.controller import policy_action
    from nav_policy.core.driver import InsertionDriver, driver_config
    from nav_policy.core.env import EnvConfig, GuidewireNavEnv
    from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
    anatomy, condition, episodes, seed, kind = case
    spec = EvalSpec(anatomy, condition, episodes, seed=seed)
    env = GuidewireNavEnv(build_scenarios(spec), EnvConfig(driver=driver_config(driver)))
    policy = _policy(kind, seed)
    out = []
    states = []
    orig_reset = InsertionDriver.reset

    def reset(self, rng):
        states.append(json.dumps(rng.bit_generator.state))
        orig_reset(self, rng)
    InsertionDriver.reset = reset
    try:
        for s in episode_seeds(spec):
            obs, info = env.reset(seed=int(s))
            first = json.dumps(env.np_random.bit_generator.state)
            tap = env._driver = _Tap(env._driver)
            steps, done = 0, False
            while not done:
                obs, _, term, trunc, info = env.step(policy_action(policy, obs, True))
                steps += 1
                done = term or trunc
            ep = {'seed': int(s), 'outcome': info['outcome'], 'reason': info['reason'], 'target': info['target'],
                  'steps': steps, 'retries': int(info['retries']), 'tip_mm': [float(x) for x in info['tip_mm']]}
            if trace:
                ep['rng_reset'], ep['rng_first'], ep['rows'] = states[-1], first, np.array(tap.rows, float)
            out.append(ep)
    finally:
        InsertionDriver.reset = orig_reset
    return out


def case_key(case) -> str:
    return '{}/{}/{}eps/seed{}/{}'.format(*case)


def record() -> None:
    from nav_policy.core.driver import DRIVERS, driver_config
    DATA.mkdir(exist_ok=True)
    result = {'configs': {}, 'episodes': {}}
    arrays = {}
    for name in DRIVERS:
        result['configs'][name] = json.loads(json.dumps(dataclasses.asdict(driver_config(name)), default=float))
        for case in CASES:
            eps = run_case(name, case, trace=True)
            for k, ep in enumerate(eps):
                key = f'{name}|{case_key(case)}|{k}'
                arrays[key + '|rows'] = ep.pop('rows')
                arrays[key + '|rng'] = np.array([ep.pop('rng_reset'), ep.pop('rng_first')])
            result['episodes'][f'{name}|{case_key(case)}'] = eps
            print(name, case_key(case), [(e['outcome'], e['steps'], e['retries']) for e in eps], flush=True)
    OUTCOMES.write_text(json.dumps(result, indent=1) + '\n')
    np.savez_compressed(TRACES, **arrays)




# ---------------------------------------------------------------------------------------------- the replay
import pytest  # noqa: E402

from nav_policy.core.driver import DRIVERS, InsertionDriver, driver_config  # noqa: E402

DT_S = 0.01


@pytest.fixture(scope='module')
def reference():
    return json.loads(OUTCOMES.read_text())


@pytest.fixture(scope='module')
def traces():
    with np.load(TRACES) as z:
        return {k: z[k] for k in z.files}


def replay(driver: str, rows: np.ndarray, rng_states) -> np.ndarray:
    """The driver ``driver`` fed ``rows``' inputs from the recorded generator states: its (v, rotation, retries)
    per step (rotation NaN: the policy's)."""
    from types import SimpleNamespace
    d = InsertionDriver(driver_config(driver), DT_S)
    rng = np.random.default_rng()
    rng.bit_generator.state = json.loads(str(rng_states[0]))
    d.reset(rng)
    rng.bit_generator.state = json.loads(str(rng_states[1]))     # the env drew its own numbers meanwhile
    out = []
    for row in rows:
        ob = SimpleNamespace(wrong_branch_diameters=row[3], past_junction_diameters=row[4], s_tip_mm=row[5],
                             next_junction=int(row[6]))
        v = d.command(row[:3].copy(), ob)
        out.append([v, math.nan if d.rotation_rad_s is None else d.rotation_rad_s, d.retries])
    return np.array(out, float)


def test_the_reference_covers_every_preset(reference):
    assert sorted(reference['configs']) == sorted(DRIVERS)


@pytest.mark.unit
@pytest.mark.parametrize('driver', DRIVERS)
def test_presets_give_the_recorded_commands_step_by_step(driver, traces):
    keys = sorted(k[:-len('|rows')] for k in traces if k.startswith(driver + '|') and k.endswith('|rows'))
    assert len(keys) == sum(c[2] for c in CASES)
    for key in keys:
        rows = traces[key + '|rows']
        got = replay(driver, rows, traces[key + '|rng'])
        want = rows[:, 7:10]
        bad = np.flatnonzero(~((got == want) | (np.isnan(got) & np.isnan(want))).all(axis=1))
        assert bad.size == 0, f'{key}: first differing step {bad[0]}: got {got[bad[0]]}, recorded {want[bad[0]]}'


@pytest.mark.slow
@pytest.mark.parametrize('driver', DRIVERS)
def test_presets_give_the_recorded_episodes(driver, reference):
    for case in CASES:
        want = reference['episodes'][f'{driver}|{case_key(case)}']
        got = run_case(driver, case)
        for g, w in zip(got, want, strict=True):
            assert {k: g[k] for k in ('seed', 'outcome', 'reason', 'target', 'steps', 'retries')} == {
                k: w[k] for k in ('seed', 'outcome', 'reason', 'target', 'steps', 'retries')}, case_key(case)
            assert g['tip_mm'] == pytest.approx(w['tip_mm'], abs=1e-9), case_key(case)


if __name__ == '__main__':
    import sys
    if sys.argv[1:] != ['--record']:
        sys.exit(__doc__)
    record()
