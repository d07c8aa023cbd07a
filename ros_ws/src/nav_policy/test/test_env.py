"""The gymnasium environment: API checks, determinism, reward terms, the insertion driver, outcomes."""
import math

import numpy as np
import pytest

from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.physics.wire import HEART_WIRE
from nav_policy.core.driver import (
    RETRY_SEARCH_STEP_DEG,
    RETRY_SHORT_BACK_DIAMETERS,
    RETRY_SHORT_FROM_DIAMETERS,
    TRANSIT_BEFORE_DIAMETERS,
    DriverConfig,
    InsertionDriver,
)
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.scenarios import AnatomyScenarios, ProceduralScenarios


@pytest.mark.unit
def test_passes_gymnasium_and_sb3_env_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    check_env(GuidewireNavEnv(), skip_render_check=True)
    sb3_check_env(GuidewireNavEnv(), warn=True)


@pytest.mark.unit
def test_spaces_and_observation_bounds():
    env = GuidewireNavEnv()
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float32
    assert float(env.action_space.low[0]) == -1.0 and float(env.action_space.high[0]) == 1.0
    obs, _ = env.reset(seed=4)
    for _ in range(60):
        assert env.observation_space.contains(obs), obs
        obs, *_ = env.step(np.array([0.7], np.float32))


def rollout(seed: int, steps: int = 120):
    env = GuidewireNavEnv()
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(99)
    traj = [obs]
    rewards = []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        traj.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(traj), np.array(rewards), info['target']


@pytest.mark.unit
def test_deterministic_under_a_seed():
    a, ra, ta = rollout(11)
    b, rb, tb = rollout(11)
    assert ta == tb and np.array_equal(a, b) and np.array_equal(ra, rb)
    c, _, _ = rollout(12)
    assert c.shape != a.shape or not np.array_equal(a, c)


@pytest.mark.unit
def test_reward_is_the_sum_of_its_three_terms():
    env = GuidewireNavEnv()
    env.reset(seed=2)
    for a in np.linspace(-1, 1, 25):
        _, r, term, trunc, info = env.step(np.array([a], np.float32))
        assert r == pytest.approx(info['r_direction'] + info['r_progress'] + info['r_action'], abs=1e-12)
        assert info['r_action'] == pytest.approx(-0.2 * abs(np.float32(a)), abs=1e-6)
        if term or trunc:
            break


@pytest.mark.unit
def test_insertion_driver_speed_range_changes_and_pull_back():
    cfg = DriverConfig(insertion_mm_s_range=(8.0, 20.0), speed_change_rate_hz=5.0)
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
    cfg = DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True, retry_trigger_diameters=0.3,
                       retry_back_diameters=1.0, retry_speed_mm_s=15.0, retry_max_s=0.5)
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
    plain = InsertionDriver(DriverConfig(insertion_mm_s_range=(10.0, 10.0)), 0.01)
    plain.reset(np.random.default_rng(0))
    assert plain.command(tip, _obs(wrong=0.9, past=0.2)) == 10.0
    with pytest.raises(ValueError, match='retry_speed_mm_s'):
        DriverConfig(retry_speed_mm_s=0.0)
    with pytest.raises(ValueError, match='retry_stall_zone'):
        DriverConfig(retry_stall_zone_diameters=(1.0, -0.5))


@pytest.mark.unit
def test_rotate_on_retract_turns_the_wire_by_the_drawn_angle_then_advances():
    """A retry with ``retry_turn_deg_range`` turns the wire (random sign) at ``retry_turn_rad_s`` while it pulls
    back, holds it still once back until the turn is done, then hands the rotation back to the policy."""
    rate = 2.0 * np.pi
    cfg = DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True, retry_speed_mm_s=15.0,
                       retry_turn_deg_range=(90.0, 90.0), retry_turn_rad_s=rate)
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
    d = InsertionDriver(DriverConfig(retry=True), 0.01)
    d.reset(np.random.default_rng(0))
    d.command(np.zeros(3), _obs(wrong=0.5, past=0.2))
    assert d.retries == 1 and d.rotation_rad_s is None
    with pytest.raises(ValueError, match='retry_turn_deg_range'):
        DriverConfig(retry_turn_deg_range=(120.0, 90.0))
    with pytest.raises(ValueError, match='retry_turn_rad_s'):
        DriverConfig(retry_turn_rad_s=0.0)


@pytest.mark.unit
def test_a_retry_is_not_back_while_the_observation_places_the_tip_at_a_later_bifurcation():
    """A tip stuck just past a bifurcation flickers between it and the next one on the path (measured in the
    heart); the retry pulls back until the tip is before the bifurcation it started at, or an earlier one."""
    for earlier_ends in (True, False):
        d = InsertionDriver(DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True, retry_speed_mm_s=15.0),
                            0.01)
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
    assert speeds[-1] == -d.config.retry_speed_mm_s
    return turn, speeds


def _turn_of_caught_retry(d, junction=0):
    """Drives ``d`` through one retry of a tip caught at ``junction`` (out of the wrong branch, stalled 0.5
    diameters past it): the signed turn (rad) the driver made, and the speeds it commanded."""
    turn, speeds = _stall_until_retry(d, junction=junction)
    back_turn, back_speeds = _advance_after_retry(d, junction)
    return turn + back_turn, speeds + back_speeds


@pytest.mark.unit
def test_search_turn_sweeps_the_rolls_around_a_caught_tip_and_restarts_at_each_bifurcation():
    """``retry_stall_turn_step_deg``: the k-th retry of a tip caught at one bifurcation (out of its wrong
    branch) turns k steps, alternating in sign (rolls +a, -a, +2a, -2a from the first); a new bifurcation starts
    again at one step; a retry out of a wrong branch does not turn."""
    step = np.radians(30.0)
    first_signs = set()
    for seed in range(8):
        d = InsertionDriver(DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True,
                                         retry_stall_turn_step_deg=30.0), 0.01)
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
    plain = InsertionDriver(DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True), 0.01)
    plain.reset(np.random.default_rng(0))
    turn, speeds = _turn_of_caught_retry(plain)
    assert turn == 0.0 and plain.retries == 1 and 0.0 not in speeds
    assert EnvConfig.with_driver('retry-search').driver.retry_stall_turn_step_deg == RETRY_SEARCH_STEP_DEG
    with pytest.raises(ValueError, match='retry_stall_turn_step_deg'):
        DriverConfig(retry_stall_turn_step_deg=-1.0)


def _turn_of_wrong_branch_retry(d, junction=0):
    """Drives ``d`` into a wrong-branch retry at ``junction`` and back out; the turn (rad) the driver made."""
    assert d.command(np.zeros(3), _obs(wrong=0.5, past=0.2, s_tip=1.0, junction=junction)) < 0
    return (d.rotation_rad_s or 0.0) * 0.01 + _advance_after_retry(d, junction)[0]


@pytest.mark.unit
def test_search_on_every_retry_turns_out_of_a_wrong_branch_too_and_counts_both_kinds():
    """``retry_search_every_retry`` (``retry-search-all``): a retry out of the wrong branch turns k steps like a
    caught tip's, one count for both kinds at a bifurcation; without it such a retry does not turn."""
    step = np.radians(15.0)
    cfg = DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True, retry_stall_turn_step_deg=15.0,
                       retry_search_every_retry=True)
    d = InsertionDriver(cfg, 0.01)
    d.reset(np.random.default_rng(3))
    first = _turn_of_wrong_branch_retry(d)
    sign = np.sign(first)
    assert first == pytest.approx(sign * step, abs=1e-9)
    assert _turn_of_caught_retry(d)[0] == pytest.approx(-2 * sign * step, abs=1e-9)
    assert _turn_of_wrong_branch_retry(d) == pytest.approx(3 * sign * step, abs=1e-9)
    assert _turn_of_wrong_branch_retry(d, junction=1) == pytest.approx(sign * step, abs=1e-9)
    caught_only = InsertionDriver(DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True,
                                               retry_stall_turn_step_deg=15.0), 0.01)
    caught_only.reset(np.random.default_rng(3))
    assert _turn_of_wrong_branch_retry(caught_only) == 0.0
    all_cfg = EnvConfig.with_driver('retry-search-all').driver
    assert all_cfg.retry_search_every_retry and all_cfg.retry_stall_turn_step_deg == RETRY_SEARCH_STEP_DEG
    assert not EnvConfig.with_driver('retry-search').driver.retry_search_every_retry
    with pytest.raises(ValueError, match='retry_search_every_retry'):
        DriverConfig(retry=True, retry_search_every_retry=True)       # no search step: it would do nothing


@pytest.mark.unit
def test_short_retry_of_a_tip_caught_deep_in_the_right_branch_keeps_it_in_the_branch():
    """``retry_short_from_diameters`` (``retry-search-short``): a tip caught 0.5 diameters or more past the
    bifurcation, out of its wrong branch, is drawn back ``retry_short_back_diameters`` from where it was caught
    (not out of the bifurcation); one caught nearer, and one in the wrong branch, get the full retry."""
    cfg = DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True, retry_speed_mm_s=15.0,
                       retry_short_from_diameters=0.5, retry_short_back_diameters=0.3)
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
    short = EnvConfig.with_driver('retry-search-short').driver
    assert (short.retry_short_from_diameters, short.retry_short_back_diameters) == (
        RETRY_SHORT_FROM_DIAMETERS, RETRY_SHORT_BACK_DIAMETERS)
    assert short.retry_search_every_retry and short.retry_stall_turn_step_deg == RETRY_SEARCH_STEP_DEG
    assert EnvConfig.with_driver('retry-search-all').driver.retry_short_from_diameters == np.inf
    with pytest.raises(ValueError, match='retry_short_from_diameters'):
        DriverConfig(retry_short_from_diameters=0.5)                    # no retrying driver: it would do nothing
    with pytest.raises(ValueError, match='retry_short_from_diameters'):
        DriverConfig(retry=True, retry_short_from_diameters=1.2)        # above the stall zone: never used
    with pytest.raises(ValueError, match='retry_short_back_diameters'):
        DriverConfig(retry=True, retry_short_back_diameters=0.0)


@pytest.mark.unit
def test_transit_speed_is_the_ranges_top_away_from_bifurcations_and_random_in_their_regions():
    """``transit_before_diameters`` (``retry-search-short-transit``): more than that many diameters before the
    next bifurcation, or past the last one (NaN), an advance goes at the top of the range; entering a region
    draws a fresh random speed, kept there; retries are unchanged."""
    cfg = DriverConfig(insertion_mm_s_range=(8.0, 20.0), speed_change_rate_hz=0.0, retry=True,
                       retry_speed_mm_s=15.0, transit_before_diameters=2.0)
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
    plain = InsertionDriver(DriverConfig(insertion_mm_s_range=(8.0, 20.0), speed_change_rate_hz=0.0, retry=True),
                            0.01)
    plain.reset(np.random.default_rng(5))
    assert plain.command(np.zeros(3), _obs(past=-6.0, s_tip=1.0)) == first
    assert EnvConfig.with_driver('retry-search-short').driver.transit_before_diameters == math.inf
    transit = EnvConfig.with_driver('retry-search-short-transit').driver
    assert transit.transit_before_diameters == TRANSIT_BEFORE_DIAMETERS
    assert transit.retry_short_from_diameters == RETRY_SHORT_FROM_DIAMETERS and transit.retry_search_every_retry
    with pytest.raises(ValueError, match='transit_before_diameters'):
        DriverConfig(transit_before_diameters=2.0)                       # the paper's driver: no observation
    with pytest.raises(ValueError, match='transit_before_diameters'):
        DriverConfig(retry=True, transit_before_diameters=math.nan)


@pytest.mark.unit
def test_env_applies_the_drivers_turn_on_retract_instead_of_the_policys_rotation():
    """While the driver turns on a retract the simulator gets the driver's rotation, whatever the action."""
    env = GuidewireNavEnv(AnatomyScenarios(ybif_tree(), HEART_WIRE, 'static'),
                          EnvConfig(driver=DriverConfig(retry=True, retry_turn_deg_range=(120.0, 120.0))))
    env.reset(seed=0)
    seen, done = 0, False
    while not done:
        sim = env.episode.sim
        before = sim.rotation_rad
        # aims the tip at the wrong branch (omega > 0.9), so the driver retries
        _, _, term, trunc, info = env.step(np.array([1.0 if env._last.omega < 0.9 else 0.0], np.float32))
        turn = env._driver.rotation_rad_s
        if turn is not None and info['converged']:
            seen += 1
            assert (sim.rotation_rad - before) / sim.config.dt_s == pytest.approx(turn, rel=1e-9)
        done = term or trunc
    assert info['retries'] >= 1 and seen >= 30          # 120 degrees at 2 pi rad/s: 34 steps a retry


@pytest.mark.unit
def test_retrying_driver_on_a_caught_tip():
    """Caught at a bifurcation (no path progress over the stall window, however the tip slips): a retry back
    before it; caught elsewhere: a pull-back of the whole length pushed in since the tip last progressed."""
    cfg = DriverConfig(insertion_mm_s_range=(10.0, 10.0), retry=True, stall_window_s=0.1, retract_s=0.03,
                       retry_max_s=1.0)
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


@pytest.mark.unit
def test_retrying_driver_turns_a_wrong_branch_entry_into_another_try():
    """A controller that aims the tip at the wrong branch (turn until omega > 0.9) takes it with the paper's
    driver; the retrying driver draws the wire back out once and the next approach reaches the target."""
    def run(retry: bool) -> dict:
        env = GuidewireNavEnv(AnatomyScenarios(ybif_tree(), HEART_WIRE, 'static'),
                              EnvConfig(driver=DriverConfig(retry=retry)))
        env.reset(seed=0)
        done = False
        while not done:
            _, _, term, trunc, info = env.step(np.array([1.0 if env._last.omega < 0.9 else 0.0], np.float32))
            done = term or trunc
        return info

    paper, retry = run(False), run(True)
    assert paper['outcome'] == 'failure' and 'off the path' in paper['reason'] and paper['retries'] == 0
    assert retry['outcome'] == 'success' and retry['retries'] >= 1


@pytest.mark.unit
def test_static_y_episode_reaches_an_outcome_and_reports_it():
    env = GuidewireNavEnv(AnatomyScenarios(ybif_tree(), HEART_WIRE, 'static'))
    obs, info = env.reset(seed=0)
    done, n = False, 0
    while not done:
        obs, r, term, trunc, info = env.step(np.array([0.0], np.float32))
        done = term or trunc
        n += 1
    assert info['outcome'] in ('success', 'failure', 'timeout')
    assert (info['outcome'] == 'timeout') == trunc
    assert n < 3000


@pytest.mark.unit
def test_non_finite_action_is_refused():
    env = GuidewireNavEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match='non-finite'):
        env.step(np.array([np.nan], np.float32))


@pytest.mark.unit
def test_training_distribution_varies_shapes_targets_and_tilt():
    scen = ProceduralScenarios()
    rng = np.random.default_rng(5)
    eps = [scen.sample(rng) for _ in range(8)]
    assert len({e.target for e in eps}) == 2
    dirs = np.array([e.tree.insertion.direction for e in eps])
    assert np.ptp(dirs, axis=0).max() > 1e-3           # introducer tilt differs
    assert all(e.moving and e.sim.motion.max_displacement_mm > 0 for e in eps)
    assert len({round(e.initial_rotation_rad, 6) for e in eps}) == 8


@pytest.mark.unit
def test_chained_training_trees_have_a_second_decision_and_clear_tubes():
    from nav_policy.core.scenarios import CHAIN_MIN_CLEARANCE_DIAMETERS, ProceduralConfig
    scen = ProceduralScenarios(ProceduralConfig(chain_probability=0.5))
    rng = np.random.default_rng(3)
    eps = [scen.sample(rng) for _ in range(12)]
    chains = [e for e in eps if e.tree.name.startswith('procedural-chain')]
    assert 0 < len(chains) < len(eps)                   # both kinds are drawn
    for e in chains:
        assert len(e.tree.branches) == 5 and e.sim.motion.max_displacement_mm > 0
        assert e.sim.motion.clearance_mm >= CHAIN_MIN_CLEARANCE_DIAMETERS * 4.0
        assert max(e.tree.bifurcations_to(t.name) for t in e.tree.targets) == 2
    # the observation follows the path: after the first bifurcation, the second one is the next junction
    env = GuidewireNavEnv(ProceduralScenarios(ProceduralConfig(chain_probability=1.0)))
    junctions = set()
    for seed in range(6):
        env.reset(seed=seed)
        if env.episode.target == 'T1':
            continue
        for _ in range(900):
            _, _, term, trunc, info = env.step(np.array([1.0 if info_omega(env) > -0.15 else 0.0], np.float32))
            junctions.add(info['next_junction'])
            if term or trunc:
                break
        if len(junctions) >= 2:
            break
    assert len(junctions) >= 2
    with pytest.raises(ValueError, match='chain_probability'):
        ProceduralConfig(chain_probability=1.5)


@pytest.mark.unit
def test_training_motion_period_is_drawn_in_the_configured_range():
    from nav_policy.core.scenarios import ProceduralConfig
    scen = ProceduralScenarios(ProceduralConfig(period_range_s=(1.0, 1.5)))
    rng = np.random.default_rng(3)
    periods = [scen.sample(rng).sim.motion.config.period_s for _ in range(8)]
    assert all(1.0 <= p <= 1.5 for p in periods) and len(set(periods)) == 8
    for bad in ((0.0, 2.0), (3.0, 2.0), (1.0, math.inf), (math.nan, 2.0)):
        with pytest.raises(ValueError, match='period_range_s'):
            ProceduralConfig(period_range_s=bad)


@pytest.mark.unit
def test_training_y_geometry_and_curvature_are_configurable():
    from guidewire_sim.core.anatomy.procedural import BifurcationGeometry, ShapeSetConfig
    from nav_policy.core.scenarios import ProceduralConfig

    def chord_lengths(tree):
        return [float(np.linalg.norm(b.points[-1] - b.points[0])) for b in tree.branches]

    short = ProceduralScenarios(ProceduralConfig(
        geometry=BifurcationGeometry(inlet_length_mm=25.0, outlet_lengths_mm=(28.0, 28.0)),
        shapes=ShapeSetConfig(nu_max_deg=60.0)))
    default = ProceduralScenarios()
    for i in (0, 99, 199):
        inlet, out1, out2 = chord_lengths(short.shapes.tree(i))
        assert inlet == pytest.approx(25.0, rel=0.02) and out1 == pytest.approx(28.0, rel=0.02)
        assert out2 == pytest.approx(28.0, rel=0.02)
        assert chord_lengths(default.shapes.tree(i))[0] == pytest.approx(40.0, rel=0.02)
    # a chained second Y keeps its own short inlet whatever the first Y's geometry
    assert chord_lengths(short.chain_shapes.tree(5))[0] == pytest.approx(12.0, rel=0.02)
    assert short.shapes.config.nu_max_deg == 60.0
    env = GuidewireNavEnv(short)
    obs, _ = env.reset(seed=2)
    assert env.observation_space.contains(obs)


def info_omega(env) -> float:
    return float(env._last.omega)


@pytest.mark.unit
def test_env_config_validation():
    with pytest.raises(ValueError):
        EnvConfig(max_rotation_rad_s=0.0)
    with pytest.raises(ValueError):
        DriverConfig(insertion_mm_s_range=(10.0, 5.0))
    with pytest.raises(ValueError, match='max_jammed_steps'):
        EnvConfig(max_jammed_steps=0)
    assert EnvConfig.with_driver('retry').driver.retry and not EnvConfig.with_driver('paper').driver.retry
    assert not EnvConfig.with_driver('retry').driver.turns_on_retract
    turn = EnvConfig.with_driver('retry-turn').driver
    assert turn.retry and turn.turns_on_retract and turn.retry_turn_deg_range == (90.0, 180.0)
    with pytest.raises(ValueError, match='unknown driver'):
        EnvConfig.with_driver('fast')


@pytest.mark.unit
def test_a_jammed_wire_ends_the_episode_early_as_a_timeout():
    """A simulator that stops converging (no equilibrium from the wire's state) ends the episode after
    EnvConfig.max_jammed_steps steps in a row, as a timeout that says why; a converged step resets the count."""
    import dataclasses
    env = GuidewireNavEnv(AnatomyScenarios(ybif_tree(), HEART_WIRE, 'static'), EnvConfig(max_jammed_steps=5))
    env.reset(seed=0)
    sim = env.episode.sim
    real_step = sim.step
    pattern = iter([False] * 4 + [True] + [False] * 10)   # 4 failures, one converged step, then failures

    def step(v, w):
        return dataclasses.replace(real_step(v, w), converged=next(pattern))

    sim.step = step
    outcomes = []
    for _ in range(10):
        _, _, term, trunc, info = env.step(np.array([0.0], np.float32))
        outcomes.append((info['jammed_steps'], info['outcome'], term, trunc))
        if term or trunc:
            break
    assert [o[0] for o in outcomes] == [1, 2, 3, 4, 0, 1, 2, 3, 4, 5]
    assert all(o[1:] == ('running', False, False) for o in outcomes[:-1])
    assert outcomes[-1][1:] == ('timeout', False, True)
    assert info['reason'].startswith('wire jammed: no converged simulator step for 5 steps (0.05 s)')


@pytest.mark.unit
def test_info_says_how_far_past_the_next_bifurcation_the_tip_is():
    """``past_junction_diameters`` (a diagnostic, not in Omega): the tip's arc position minus the next
    bifurcation's, in its diameters; negative on the way in, at most 1 (one diameter past it the next one is
    next), NaN once none is left."""
    from nav_policy.core.evaluation import OmegaRule
    env = GuidewireNavEnv()
    rule = OmegaRule()
    obs, info = env.reset(seed=3)
    past = [info['past_junction_diameters']]
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(rule(obs))
        past.append(info['past_junction_diameters'])
        done = term or trunc
    past = np.array(past)
    finite = past[np.isfinite(past)]
    assert past[0] < -3.0 and finite.max() <= 1.0 + 1e-9
    assert finite[49] > finite[0] + 0.3                  # the tip advances towards it
    if info['outcome'] == 'success':                     # a single Y: passed, none left
        assert np.isnan(past[-1])


class _TurnPastOmega:
    """Turns at full speed while omega > -0.15, then on while omega still falls: a rule that keeps turning
    while the tip is caught (observation index 9 is omega)."""

    def __init__(self) -> None:
        self.prev, self.turning = None, False

    def __call__(self, obs):
        w = float(obs[9])
        if w > -0.15:
            self.turning = True
        elif self.turning and self.prev is not None and (w > self.prev - 0.002 or w < -0.6):
            self.turning = False
        self.prev = w
        return np.array([1.0 if self.turning else 0.0], np.float32)


@pytest.mark.slow
def test_a_wire_prolapsing_at_a_liver_junction_keeps_converging():
    """Regression: static liver, target T5, episode seed 1003, the rule above. The tip is caught at the
    branch 6 junction from t = 5.6 s while the driver pushes on; with 3 mm elements in the soft segment behind
    the fine distal 16 mm (GuidewireConfig.soft_element_mm=None), it folded at one of their nodes (28 mm from
    the tip) to 180 degrees by t = 7.9 s, and from there no step converged (each cost ~1.5 s of Newton
    iterations) until the timeout."""
    from nav_policy.core.evaluation import EvalSpec, build_scenarios
    scen = build_scenarios(EvalSpec('liver', 'static', 1, seed=0))
    scen.targets = ['T5']
    env = GuidewireNavEnv(scen)
    rule = _TurnPastOmega()
    obs, info = env.reset(seed=1003)
    done, longest, bends = False, 0, []
    while not done:
        obs, _, term, trunc, info = env.step(rule(obs))
        done = term or trunc
        longest = max(longest, info['jammed_steps'])
        st = env.episode.sim.state
        e = np.diff(st.positions_mm[st.first_free_node:], axis=0)
        t = e / np.linalg.norm(e, axis=1, keepdims=True)
        bends.append(float(np.degrees(np.arccos(np.clip((t[1:] * t[:-1]).sum(1), -1.0, 1.0))).max()))
    assert longest < 5, f'{longest} non-converged steps in a row ({info["reason"]})'
    assert not info['reason'].startswith('wire jammed')
    assert max(bends) < 120.0
