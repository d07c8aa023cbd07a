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
from types import SimpleNamespace

import numpy as np
import pytest

from nav_policy.core.driver import (
    DEFAULT_DRIVER,
    DRIVER_HELP,
    DRIVERS,
    PRESETS,
    Advance,
    DriverConfig,
    InsertionDriver,
    Retry,
    SearchTurn,
    ShortRetry,
    TransitSpeed,
    TurnOnRetry,
    driver_config,
)
from nav_policy.core.env import EnvConfig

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
    from nav_policy.core.env import GuidewireNavEnv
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


def flat_config(cfg: DriverConfig) -> dict:
    """``cfg`` in the fields of the flat config before the composed driver (the reference's ``configs``): what
    each preset was, field by field. Off was written there as ``retry=False``, a (0, 0) turn range, a 0 search
    step or an infinite threshold; the fields of behaviours that are off kept their defaults."""
    a, r, turn, search, short, transit = cfg.advance, cfg.retry or Retry(), cfg.turn, cfg.search, cfg.short, cfg.transit
    turning = turn or search
    return {'insertion_mm_s_range': list(a.speed_mm_s), 'speed_change_rate_hz': a.speed_change_rate_hz,
            'stall_window_s': a.stall_window_s, 'stall_distance_mm': a.stall_distance_mm, 'retract_s': a.retract_s,
            'retry': cfg.retry is not None, 'retry_trigger_diameters': r.trigger_diameters,
            'retry_back_diameters': r.back_diameters, 'retry_speed_mm_s': r.speed_mm_s, 'retry_max_s': r.max_s,
            'retry_stall_zone_diameters': list(r.stall_zone_diameters),
            'retry_turn_deg_range': list(turn.deg_range) if turn else [0.0, 0.0],
            'retry_turn_rad_s': turning.rad_s if turning else 2.0 * math.pi,
            'retry_stall_turn_step_deg': search.step_deg if search else 0.0,
            'retry_search_every_retry': search.every_retry if search else False,
            'retry_short_from_diameters': short.from_diameters if short else math.inf,
            'retry_short_back_diameters': short.back_diameters if short else 0.3,
            'transit_before_diameters': transit.before_diameters if transit else math.inf}


def case_key(case) -> str:
    return '{}/{}/{}eps/seed{}/{}'.format(*case)


def record() -> None:
    DATA.mkdir(exist_ok=True)
    result = {'configs': {}, 'episodes': {}}
    arrays = {}
    for name in DRIVERS:
        result['configs'][name] = flat_config(driver_config(name))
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


@pytest.mark.unit
def test_the_presets_are_the_recorded_configs(reference):
    assert sorted(reference['configs']) == sorted(DRIVERS)
    for name in DRIVERS:
        assert flat_config(driver_config(name)) == reference['configs'][name], name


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


def _check_episodes(driver: str, case, reference, episodes: int | None = None) -> None:
    """The episodes of ``case`` (the first ``episodes`` of them) as recorded."""
    want = reference['episodes'][f'{driver}|{case_key(case)}'][:episodes]
    got = run_case(driver, case if episodes is None else (*case[:2], episodes, *case[3:]))
    keys = ('seed', 'outcome', 'reason', 'target', 'steps', 'retries')
    for g, w in zip(got, want, strict=True):
        assert {k: g[k] for k in keys} == {k: w[k] for k in keys}, case_key(case)
        assert g['tip_mm'] == pytest.approx(w['tip_mm'], abs=1e-9), case_key(case)


@pytest.mark.unit
def test_the_default_preset_gives_a_recorded_episode(reference):
    """The quick closed-loop check (the slow test below runs every preset on every case)."""
    _check_episodes(DEFAULT_DRIVER, CASES[0], reference, episodes=1)


@pytest.mark.slow
@pytest.mark.parametrize('driver', DRIVERS)
def test_presets_give_the_recorded_episodes(driver, reference):
    for case in CASES:
        _check_episodes(driver, case, reference)



# ---------------------------------------------------------------------------------------------- the behaviours
#: a constant speed (no random speed changes, so each command's speed is known)
CONSTANT = Advance(speed_mm_s=(10.0, 10.0))
#: the paper's speed range without random speed changes
STEADY = Advance(speed_mm_s=(8.0, 20.0), speed_change_rate_hz=0.0)


@pytest.mark.unit
def test_insertion_driver_speed_range_changes_and_pull_back():
    cfg = DriverConfig(Advance(speed_mm_s=(8.0, 20.0), speed_change_rate_hz=5.0))
    d = InsertionDriver(cfg, 0.01)
    d.reset(np.random.default_rng(0))
    speeds = set()
    tip = np.zeros(3)
    for k in range(200):                       # moving: only forward speeds in range, several of them
        v = d.command(tip + [0, 0, 0.15 * k])
        assert 8.0 <= v <= 20.0
        speeds.add(v)
    assert len(speeds) > 3
    pulls = [d.command(np.zeros(3)) for _ in range(100)]     # caught: the tip no longer moves
    assert min(pulls) < 0.0


def _obs(wrong=0.0, past=-3.0, s_tip=0.0, junction=0):
    from types import SimpleNamespace
    return SimpleNamespace(wrong_branch_diameters=wrong, past_junction_diameters=past, s_tip_mm=s_tip,
                           next_junction=junction)


@pytest.mark.unit
def test_retrying_driver_draws_the_wire_out_of_a_wrong_branch():
    cfg = DriverConfig(CONSTANT, retry=Retry(trigger_diameters=0.3, back_diameters=1.0, speed_mm_s=15.0,
                                             max_s=0.5))
    d = InsertionDriver(cfg, 0.01)
    d.reset(np.random.default_rng(0))
    tip = np.zeros(3)
    assert d.command(tip, _obs(wrong=0.2, past=0.1, s_tip=1.0)) == 10.0     # below the trigger
    assert d.command(tip, _obs(wrong=0.3, past=0.2, s_tip=1.1)) == -15.0    # triggered
    assert d.retries == 1
    # out of the wrong branch but not yet a diameter before the junction: still pulling back
    assert d.command(tip, _obs(wrong=0.0, past=-0.5, s_tip=0.5)) == -15.0
    assert d.command(tip, _obs(wrong=0.0, past=-1.1, s_tip=0.2)) == 10.0    # back: advance
    # a pull-back that never gets there stops after retry_max_s (50 steps), and counts once
    d.command(tip, _obs(wrong=0.5, past=0.2))
    stuck = [d.command(tip, _obs(wrong=0.25, past=0.2)) for _ in range(60)]
    assert stuck[:48] == [-15.0] * 48 and stuck[-1] == 10.0 and d.retries == 2
    with pytest.raises(ValueError, match='observation'):
        d.command(tip)
    # the paper's driver (the default) ignores the observation
    plain = InsertionDriver(DriverConfig(CONSTANT), 0.01)
    plain.reset(np.random.default_rng(0))
    assert plain.command(tip, _obs(wrong=0.9, past=0.2)) == 10.0


@pytest.mark.unit
def test_rotate_on_retract_turns_the_wire_by_the_drawn_angle_then_advances():
    """A retry with ``TurnOnRetry`` turns the wire (random sign) at ``TurnOnRetry.rad_s`` while it pulls
    back, holds it still once back until the turn is done, then hands the rotation back to the policy."""
    rate = 2.0 * np.pi
    cfg = DriverConfig(CONSTANT, retry=Retry(speed_mm_s=15.0), turn=TurnOnRetry((90.0, 90.0), rad_s=rate))
    signs = set()
    for seed in range(6):
        d = InsertionDriver(cfg, 0.01)
        d.reset(np.random.default_rng(seed))
        tip = np.zeros(3)
        assert d.command(tip, _obs(wrong=0.1, past=0.1, s_tip=1.0)) == 10.0 and d.rotation_rad_s is None
        v, w = [d.command(tip, _obs(wrong=0.4, past=0.2, s_tip=1.1))], [d.rotation_rad_s]   # triggered
        for _ in range(2):                       # still in the wrong branch: pulling back
            v.append(d.command(tip, _obs(wrong=0.2, past=0.0, s_tip=0.8)))
            w.append(d.rotation_rad_s)
        for _ in range(30):                      # back: held still while the turn lasts, then advancing
            v.append(d.command(tip, _obs(wrong=0.0, past=-1.5, s_tip=0.0)))
            w.append(d.rotation_rad_s)
        turning = [x for x in w if x is not None]
        assert len(turning) == 25 and w[:25] == turning          # 90 degrees at 2 pi rad/s: 0.25 s, at once
        assert all(abs(abs(x) - rate) < 1e-9 for x in turning) and len({np.sign(x) for x in turning}) == 1
        assert abs(sum(turning) * 0.01) == pytest.approx(np.pi / 2, abs=1e-9)
        assert v[:3] == [-15.0] * 3 and v[3:25] == [0.0] * 22 and v[25:] == [10.0] * 8
        signs.add(np.sign(turning[0]))
    assert signs == {-1.0, 1.0}
    # without a turn range the driver never rotates (the retrying driver as before)
    d = InsertionDriver(DriverConfig(retry=Retry()), 0.01)
    d.reset(np.random.default_rng(0))
    d.command(np.zeros(3), _obs(wrong=0.5, past=0.2))
    assert d.retries == 1 and d.rotation_rad_s is None


@pytest.mark.unit
def test_a_retry_is_not_back_while_the_observation_places_the_tip_at_a_later_bifurcation():
    """A tip stuck just past a bifurcation flickers between it and the next one on the path (measured in the
    heart); the retry pulls back until the tip is before the bifurcation it started at, or an earlier one."""
    for earlier_ends in (True, False):
        d = InsertionDriver(DriverConfig(CONSTANT, retry=Retry(speed_mm_s=15.0)), 0.01)
        d.reset(np.random.default_rng(0))
        tip = np.zeros(3)
        assert d.command(tip, _obs(wrong=0.4, past=0.5, s_tip=1.0, junction=1)) == -15.0     # retry at 1
        # placed at the next bifurcation, 3 diameters before it: still past bifurcation 1, still pulling back
        assert d.command(tip, _obs(wrong=0.0, past=-3.0, s_tip=1.2, junction=2)) == -15.0
        assert d.command(tip, _obs(wrong=0.0, past=-0.5, s_tip=0.5, junction=1)) == -15.0
        if earlier_ends:     # before an earlier bifurcation: back
            assert d.command(tip, _obs(wrong=0.0, past=0.5, s_tip=0.0, junction=0)) == 10.0
        else:                # a diameter before bifurcation 1: back
            assert d.command(tip, _obs(wrong=0.0, past=-1.1, s_tip=0.0, junction=1)) == 10.0
        assert d.retries == 1


def _advance_after_retry(d, junction):
    """Feeds ``d``, retrying at ``junction``, a tip back before it until the driver advances again (held until
    its turn is done): the signed turn (rad) it made meanwhile, and the speeds it commanded."""
    speeds, turn = [], 0.0
    for _ in range(100):
        speeds.append(d.command(np.zeros(3), _obs(wrong=0.0, past=-1.5, s_tip=0.0, junction=junction)))
        turn += (d.rotation_rad_s or 0.0) * 0.01
        if speeds[-1] > 0:
            break
    assert speeds[-1] > 0 and d.rotation_rad_s is None
    return turn, speeds


def _stall_until_retry(d, past=0.5, junction=0):
    """Feeds ``d`` a tip stalled ``past`` diameters past ``junction`` (out of its wrong branch) until it retries
    (within the stall window): the signed turn (rad) the driver made meanwhile, and the speeds it commanded."""
    speeds, turn = [], 0.0
    for _ in range(200):
        speeds.append(d.command(np.zeros(3), _obs(wrong=0.0, past=past, s_tip=5.0, junction=junction)))
        turn += (d.rotation_rad_s or 0.0) * 0.01
        if speeds[-1] < 0:
            break
    assert speeds[-1] == -d.config.retry.speed_mm_s
    return turn, speeds


def _turn_of_caught_retry(d, junction=0):
    """Drives ``d`` through one retry of a tip caught at ``junction`` (out of the wrong branch, stalled 0.5
    diameters past it): the signed turn (rad) the driver made, and the speeds it commanded."""
    turn, speeds = _stall_until_retry(d, junction=junction)
    back_turn, back_speeds = _advance_after_retry(d, junction)
    return turn + back_turn, speeds + back_speeds


@pytest.mark.unit
def test_search_turn_sweeps_the_rolls_around_a_caught_tip_and_restarts_at_each_bifurcation():
    """``SearchTurn``: the k-th retry of a tip caught at one bifurcation (out of its wrong
    branch) turns k steps, alternating in sign (rolls +a, -a, +2a, -2a from the first); a new bifurcation starts
    again at one step; a retry out of a wrong branch does not turn."""
    step = np.radians(30.0)
    first_signs = set()
    for seed in range(8):
        d = InsertionDriver(DriverConfig(CONSTANT, retry=Retry(), search=SearchTurn(step_deg=30.0)), 0.01)
        d.reset(np.random.default_rng(seed))
        turns = [_turn_of_caught_retry(d)[0] for _ in range(4)]
        sign = np.sign(turns[0])
        first_signs.add(sign)
        assert turns == pytest.approx([sign * step, -2 * sign * step, 3 * sign * step, -4 * sign * step], abs=1e-9)
        assert np.cumsum(turns) == pytest.approx([sign * step, -sign * step, 2 * sign * step, -2 * sign * step],
                                                 abs=1e-9)
        assert _turn_of_caught_retry(d, junction=1)[0] == pytest.approx(sign * step, abs=1e-9)
        d.command(np.zeros(3), _obs(wrong=0.5, past=0.6, s_tip=6.0, junction=1))     # into the wrong branch
        assert d.retries == 6 and d.rotation_rad_s is None
    assert first_signs == {-1.0, 1.0}
    # off (the default): a caught tip's retry does not turn, and the speeds are those of the plain retry
    plain = InsertionDriver(DriverConfig(CONSTANT, retry=Retry()), 0.01)
    plain.reset(np.random.default_rng(0))
    turn, speeds = _turn_of_caught_retry(plain)
    assert turn == 0.0 and plain.retries == 1 and 0.0 not in speeds


def _turn_of_wrong_branch_retry(d, junction=0):
    """Drives ``d`` into a wrong-branch retry at ``junction`` and back out; the turn (rad) the driver made."""
    assert d.command(np.zeros(3), _obs(wrong=0.5, past=0.2, s_tip=1.0, junction=junction)) < 0
    return (d.rotation_rad_s or 0.0) * 0.01 + _advance_after_retry(d, junction)[0]


@pytest.mark.unit
def test_search_on_every_retry_turns_out_of_a_wrong_branch_too_and_counts_both_kinds():
    """``SearchTurn.every_retry`` (``retry-search-all``): a retry out of the wrong branch turns k steps like a
    caught tip's, one count for both kinds at a bifurcation; without it such a retry does not turn."""
    step = np.radians(15.0)
    cfg = DriverConfig(CONSTANT, retry=Retry(), search=SearchTurn(step_deg=15.0, every_retry=True))
    d = InsertionDriver(cfg, 0.01)
    d.reset(np.random.default_rng(3))
    first = _turn_of_wrong_branch_retry(d)
    sign = np.sign(first)
    assert first == pytest.approx(sign * step, abs=1e-9)
    assert _turn_of_caught_retry(d)[0] == pytest.approx(-2 * sign * step, abs=1e-9)
    assert _turn_of_wrong_branch_retry(d) == pytest.approx(3 * sign * step, abs=1e-9)
    assert _turn_of_wrong_branch_retry(d, junction=1) == pytest.approx(sign * step, abs=1e-9)
    caught_only = InsertionDriver(DriverConfig(CONSTANT, retry=Retry(), search=SearchTurn(step_deg=15.0)), 0.01)
    caught_only.reset(np.random.default_rng(3))
    assert _turn_of_wrong_branch_retry(caught_only) == 0.0


@pytest.mark.unit
def test_short_retry_of_a_tip_caught_deep_in_the_right_branch_keeps_it_in_the_branch():
    """``ShortRetry`` (``retry-search-short``): a tip caught 0.5 diameters or more past the
    bifurcation, out of its wrong branch, is drawn back ``ShortRetry.back_diameters`` from where it was caught
    (not out of the bifurcation); one caught nearer, and one in the wrong branch, get the full retry."""
    cfg = DriverConfig(CONSTANT, retry=Retry(speed_mm_s=15.0), short=ShortRetry(from_diameters=0.5,
                                                                               back_diameters=0.3))
    d = InsertionDriver(cfg, 0.01)
    d.reset(np.random.default_rng(0))
    _stall_until_retry(d, past=0.8)
    assert d.retries == 1
    assert d.command(np.zeros(3), _obs(wrong=0.0, past=0.6, s_tip=4.5)) == -15.0    # 0.2 back: not yet
    assert d.command(np.zeros(3), _obs(wrong=0.1, past=0.45, s_tip=4.4)) == -15.0   # near the wrong branch
    assert d.command(np.zeros(3), _obs(wrong=0.0, past=0.5, s_tip=4.3)) == 10.0     # 0.3 back, in the branch
    # caught nearer the bifurcation: drawn a diameter before it, as without the option
    _stall_until_retry(d, past=0.4)
    for past in (0.1, -0.5, -0.9):
        assert d.command(np.zeros(3), _obs(wrong=0.0, past=past, s_tip=3.0)) == -15.0
    assert d.command(np.zeros(3), _obs(wrong=0.0, past=-1.1, s_tip=1.0)) == 10.0
    # into the wrong branch deep past the bifurcation: the full retry
    assert d.command(np.zeros(3), _obs(wrong=0.5, past=0.7, s_tip=6.0)) == -15.0
    assert d.command(np.zeros(3), _obs(wrong=0.0, past=0.2, s_tip=4.0)) == -15.0
    assert d.command(np.zeros(3), _obs(wrong=0.0, past=-1.1, s_tip=1.0)) == 10.0 and d.retries == 3


@pytest.mark.unit
def test_transit_speed_is_the_ranges_top_away_from_bifurcations_and_random_in_their_regions():
    """``TransitSpeed`` (``retry-search-short-transit``): more than that many diameters before the
    next bifurcation, or past the last one (NaN), an advance goes at the top of the range; entering a region
    draws a fresh random speed, kept there; retries are unchanged."""
    cfg = DriverConfig(STEADY, retry=Retry(speed_mm_s=15.0), transit=TransitSpeed(before_diameters=2.0))
    d = InsertionDriver(cfg, 0.01)
    d.reset(np.random.default_rng(5))
    first = d.speed_mm_s
    s = 0.0
    for past in (-6.0, -4.0, -2.01):                    # in transit
        s += 1.0
        assert d.command(np.zeros(3), _obs(past=past, s_tip=s)) == 20.0
    s += 1.0
    v = d.command(np.zeros(3), _obs(past=-1.99, s_tip=s))   # into the region: a fresh draw
    assert 8.0 <= v < 20.0 and v != first and v == d.speed_mm_s
    for past in (-1.5, -0.5, 0.2):
        s += 1.0
        assert d.command(np.zeros(3), _obs(past=past, s_tip=s)) == v    # kept while in the region
    assert d.command(np.zeros(3), _obs(wrong=0.4, past=0.3, s_tip=s)) == -15.0   # a retry: as before
    assert d.command(np.zeros(3), _obs(past=-1.1, s_tip=s - 5.0)) == v              # back: the region's speed
    s += 1.0
    assert d.command(np.zeros(3), _obs(past=math.nan, s_tip=s, junction=1)) == 20.0  # past the last one
    # without it (the default, and every other named driver): the random speed everywhere
    plain = InsertionDriver(DriverConfig(STEADY, retry=Retry()), 0.01)
    plain.reset(np.random.default_rng(5))
    assert plain.command(np.zeros(3), _obs(past=-6.0, s_tip=1.0)) == first


@pytest.mark.unit
def test_retrying_driver_on_a_caught_tip():
    """Caught at a bifurcation (no path progress over the stall window, however the tip slips): a retry back
    before it; caught elsewhere: a pull-back of the whole length pushed in since the tip last progressed."""
    cfg = DriverConfig(Advance(speed_mm_s=(10.0, 10.0), stall_window_s=0.1, retract_s=0.03),
                       retry=Retry(max_s=1.0))
    d = InsertionDriver(cfg, 0.01)
    d.reset(np.random.default_rng(0))
    tip = np.zeros(3)
    for k in range(30):                          # progressing 0.5 mm a step: always forward
        assert d.command(tip, _obs(past=-2.0, s_tip=0.5 * k)) == 10.0
    v = [d.command(tip + [0.0, 0.0, k % 2], _obs(past=-2.0, s_tip=15.0)) for k in range(40)]   # caught, slipping
    pushed = v.index(-10.0)                      # steps pushed (1 mm each 10) before the pull-back
    pulled = v[pushed:].index(10.0)              # steps drawn back
    assert pushed >= 9 and abs(pulled - pushed) <= 1 and d.retries == 0    # the paper's driver: 3 steps
    d.reset(np.random.default_rng(0))
    v = [d.command(tip, _obs(past=0.4, s_tip=20.0)) for _ in range(12)]      # caught just past a bifurcation
    assert v[-1] == -20.0 and d.retries == 1


# ---------------------------------------------------------------------------------------------- configs
@pytest.mark.unit
@pytest.mark.parametrize('make, match', [
    (lambda: Advance(speed_mm_s=(10.0, 5.0)), 'Advance.speed_mm_s'),
    (lambda: Advance(speed_mm_s=(0.0, 5.0)), 'Advance.speed_mm_s'),
    (lambda: Advance(stall_window_s=0.0), 'Advance.stall_window_s'),
    (lambda: Advance(retract_s=-1.0), 'Advance.retract_s'),
    (lambda: Advance(speed_change_rate_hz=math.nan), 'Advance.speed_change_rate_hz'),
    (lambda: Retry(speed_mm_s=0.0), 'Retry.speed_mm_s'),
    (lambda: Retry(max_s=math.inf), 'Retry.max_s'),
    (lambda: Retry(stall_zone_diameters=(1.0, -0.5)), 'Retry.stall_zone_diameters'),
    (lambda: TurnOnRetry(deg_range=(120.0, 90.0)), 'TurnOnRetry.deg_range'),
    (lambda: TurnOnRetry(deg_range=(0.0, 0.0)), 'TurnOnRetry.deg_range'),       # off is None, not a 0 range
    (lambda: TurnOnRetry(rad_s=0.0), 'TurnOnRetry.rad_s'),
    (lambda: SearchTurn(step_deg=0.0), 'SearchTurn.step_deg'),                 # off is None, not a 0 step
    (lambda: SearchTurn(step_deg=-1.0), 'SearchTurn.step_deg'),
    (lambda: SearchTurn(every_retry=1), 'SearchTurn.every_retry'),
    (lambda: ShortRetry(from_diameters=math.inf), 'ShortRetry.from_diameters'),    # off is None, not inf
    (lambda: ShortRetry(back_diameters=0.0), 'ShortRetry.back_diameters'),
    (lambda: TransitSpeed(before_diameters=math.nan), 'TransitSpeed.before_diameters'),
    (lambda: TransitSpeed(before_diameters=math.inf), 'TransitSpeed.before_diameters'),
    (lambda: DriverConfig(turn=TurnOnRetry()), 'DriverConfig.turn needs retry'),
    (lambda: DriverConfig(search=SearchTurn()), 'DriverConfig.search needs retry'),
    (lambda: DriverConfig(short=ShortRetry()), 'DriverConfig.short needs retry'),
    (lambda: DriverConfig(transit=TransitSpeed()), 'DriverConfig.transit needs retry'),
    (lambda: DriverConfig(retry=Retry(), short=ShortRetry(from_diameters=1.2)), 'stall zone'),  # never used
    (lambda: DriverConfig(advance=None), 'DriverConfig.advance must be'),
    (lambda: DriverConfig(retry=True), 'DriverConfig.retry must be a Retry or None'),
])
def test_config_validation(make, match):
    with pytest.raises(ValueError, match=match) as err:
        make()
    assert '\n' not in str(err.value)


@pytest.mark.unit
def test_presets_compose_the_behaviours_and_the_default_is_the_main_jobs():
    behaviours = {n: driver_config(n).behaviours for n in DRIVERS}
    assert behaviours == {
        'paper': ('advance',), 'retry': ('advance', 'retry'), 'retry-turn': ('advance', 'retry', 'turn'),
        'retry-search': ('advance', 'retry', 'search'), 'retry-search-all': ('advance', 'retry', 'search'),
        'retry-search-short': ('advance', 'retry', 'search', 'short'),
        'retry-search-short-transit': ('advance', 'retry', 'search', 'short', 'transit')}
    assert not driver_config('retry-search').search.every_retry and driver_config('retry-search-all').search.every_retry
    assert driver_config('retry-turn').turns_on_retract and not driver_config('retry').turns_on_retract
    assert DEFAULT_DRIVER == 'retry-search-short-transit' and DEFAULT_DRIVER in DRIVERS
    assert EnvConfig().driver == driver_config(DEFAULT_DRIVER)
    assert all(f"'{n}': {PRESETS[n].describe()}" in DRIVER_HELP for n in DRIVERS)
    with pytest.raises(ValueError, match="unknown driver 'fast'; choose from paper, retry"):
        driver_config('fast')


@pytest.mark.unit
def test_configs_are_frozen_and_serialise():
    cfg = driver_config(DEFAULT_DRIVER)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.retry = None
    d = dataclasses.asdict(cfg)
    assert d['turn'] is None and d['transit'] == {'before_diameters': 2.0}
    assert dataclasses.asdict(driver_config('paper'))['retry'] is None


if __name__ == '__main__':
    import sys
    if sys.argv[1:] != ['--record']:
        sys.exit(__doc__)
    record()
