"""The gymnasium environment: API checks, determinism, reward terms, the insertion driver, outcomes."""
import math

import numpy as np
import pytest

from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.physics.wire import HEART_WIRE
from nav_policy.core.driver import Advance, DriverConfig, Retry, TurnOnRetry, driver_config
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
def test_env_applies_the_drivers_turn_on_retract_instead_of_the_policys_rotation():
    """While the driver turns on a retract the simulator gets the driver's rotation, whatever the action."""
    env = GuidewireNavEnv(AnatomyScenarios(ybif_tree(), HEART_WIRE, 'static'),
                          EnvConfig(driver=DriverConfig(retry=Retry(), turn=TurnOnRetry((120.0, 120.0)))))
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
def test_retrying_driver_turns_a_wrong_branch_entry_into_another_try():
    """A controller that aims the tip at the wrong branch (turn until omega > 0.9) takes it with the paper's
    driver; the retrying driver draws the wire back out once and the next approach reaches the target."""
    def run(retry: bool) -> dict:
        env = GuidewireNavEnv(AnatomyScenarios(ybif_tree(), HEART_WIRE, 'static'),
                              EnvConfig(driver=DriverConfig(retry=Retry() if retry else None)))
        env.reset(seed=0)
        done = False
        while not done:
            _, _, term, trunc, info = env.step(np.array([1.0 if env._last.omega < 0.9 else 0.0], np.float32))
            done = term or trunc
        return info

    paper, retry = run(False), run(True)
    assert paper['outcome'] == 'failure' and 'off the path' in paper['reason'] and paper['retries'] == 0
    assert retry['outcome'] == 'success' and retry['retries'] >= 1


class _TipTowardsOutlet1:
    """The static Y's episodes with the J tip turned towards outlet 1 (+x: initial rotation 0) and one target."""

    def __init__(self, target: str) -> None:
        self.inner = AnatomyScenarios(ybif_tree(), HEART_WIRE, 'static', targets=[target])

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def sample(self, rng):
        from dataclasses import replace
        return replace(self.inner.sample(rng), initial_rotation_rad=0.0)


@pytest.mark.unit
@pytest.mark.parametrize('target,driver,outcome,reason', [
    ('T1', None, 'success', 'tip within 2.00 mm of target T1'),
    ('T2', 'paper', 'failure', 'into branch 1 (off the path to T2; limit 4.0 mm)'),
    ('T2', None, 'timeout', 'no outcome within'),
], ids=['towards-target', 'away-paper-driver', 'away-retrying-driver'])
def test_static_y_episode_reaches_an_outcome_and_reports_it(target, driver, outcome, reason):
    """A policy that never turns, the J tip towards outlet 1: the wire enters outlet 1 whatever the seed (it only
    draws the insertion speeds). So T1 is reached; for T2 the paper's driver pushes the tip one diameter into the
    wrong branch (failure), the retrying driver draws it back and tries again, the same way, until the time limit."""
    env = GuidewireNavEnv(_TipTowardsOutlet1(target), EnvConfig.with_driver(driver) if driver else EnvConfig())
    obs, info = env.reset(seed=0)
    done, n = False, 0
    while not done:
        obs, r, term, trunc, info = env.step(np.array([0.0], np.float32))
        done = term or trunc
        n += 1
    assert info['outcome'] == outcome and reason in info['reason'], info['reason']
    assert (info['outcome'] == 'timeout') == trunc and term == (outcome != 'timeout')
    assert (info['retries'] > 0) == (outcome == 'timeout')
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
        Advance(speed_mm_s=(10.0, 5.0))
    with pytest.raises(ValueError, match='max_jammed_steps'):
        EnvConfig(max_jammed_steps=0)
    assert EnvConfig.with_driver('retry').driver.retry and EnvConfig.with_driver('paper').driver.retry is None
    assert not EnvConfig.with_driver('retry').driver.turns_on_retract
    turn = EnvConfig.with_driver('retry-turn').driver
    assert turn.retry and turn.turns_on_retract and turn.turn.deg_range == (90.0, 180.0)
    assert EnvConfig.with_driver('retry-turn') == EnvConfig(driver=driver_config('retry-turn'))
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
    env = GuidewireNavEnv(scen, EnvConfig.with_driver('paper'))      # the driver the regression was found with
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
