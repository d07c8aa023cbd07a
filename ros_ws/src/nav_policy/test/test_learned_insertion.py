"""The learned-insertion interface (issue 38): actions, observation features, reward terms, the safety layer in
the environment, and the controller reproducing the environment step by step."""
import dataclasses
import math

import numpy as np
import pytest

from guidewire_common.core.device_safety import SafetyConfig
from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.physics.wire import HEART_WIRE
from guidewire_sim.core.scenes import make_motion
from nav_policy.core.controller import ControllerConfig, NavigationController
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.learned_insertion import (
    EXTRA_FEATURES,
    REWARD_TERMS,
    LearnedInsertion,
    PathProgress,
    RewardConfig,
    extra_features,
)
from nav_policy.core.observation import Observation, reward_terms
from nav_policy.core.scenarios import AnatomyScenarios
from nav_policy.core.shape_sources import TrueShapeSource

LEARNED = EnvConfig(learned=LearnedInsertion(), reward=RewardConfig.navigation())


def _policy(obs):
    """Deterministic, insertion and rotation from the features (advances, slows and backs off, turns by omega)."""
    o = np.asarray(obs, float)
    omega, wrong, position = o[9], o[12], o[11]
    insert = 0.9 - 1.2 * wrong - 0.4 * max(0.0, 0.3 - abs(position))
    return np.array([np.clip(insert, -1, 1), np.tanh(4.0 * omega + 0.2)], np.float32)


@pytest.mark.unit
def test_command_maps_actions_to_speeds_and_rejects_bad_actions():
    li = LearnedInsertion(max_insertion_mm_s=20.0, max_retraction_mm_s=10.0, max_rotation_rad_s=math.pi)
    assert li.command([1.0, -1.0]) == (20.0, -math.pi, 1.0, -1.0)
    assert li.command([-0.5, 0.25])[:2] == (-5.0, 0.25 * math.pi)      # retraction has its own limit
    assert li.command([3.0, -7.0])[2:] == (1.0, -1.0)                    # clipped
    for bad in ([0.5], [0.1, 0.2, 0.3], [float('nan'), 0.0], [0.0, float('inf')]):
        with pytest.raises(ValueError):
            li.command(bad)
    for kwargs in ({'max_insertion_mm_s': 60.0}, {'max_retraction_mm_s': 0.0}, {'action_repeat': 0},
                   {'max_rotation_rad_s': float('nan')}):
        with pytest.raises(ValueError):
            LearnedInsertion(**kwargs)
    assert LearnedInsertion.from_dict(li.to_dict()) == li
    with pytest.raises(ValueError, match='unknown'):
        LearnedInsertion.from_dict({**li.to_dict(), 'speed': 1})


@pytest.mark.unit
def test_extra_features_ranges():
    ob = Observation(np.zeros(11, np.float32), 0.0, 1.0, 10.0, 0, 1.0, 0.5, -8.0)
    f = extra_features(ob, 0.3, 2.0)
    assert f.shape == (len(EXTRA_FEATURES),)
    assert f[0] == pytest.approx(0.3) and f[1] == -1.0 and f[2] == pytest.approx(0.5) and f[3] == pytest.approx(0.5)
    done = dataclasses.replace(ob, past_junction_diameters=float('nan'), wrong_branch_diameters=9.0,
                               distance_to_centerline_mm=50.0)
    f = extra_features(done, -1.0, 2.0)
    assert f[1] == 1.0 and f[2] == 2.0 and f[3] == 2.0                   # none left: upper end; depths clipped
    at = dataclasses.replace(ob, past_junction_diameters=-2.0)
    assert extra_features(at, 0.0, 2.0)[1] == pytest.approx(0.0)           # the middle of [-6, 2]


@pytest.mark.unit
def test_reward_terms_paper_and_navigation():
    ob = Observation(np.zeros(11, np.float32), 0.3, 0.4, 10.0, 0, 1.0)
    paper = RewardConfig.paper().terms(ob, 0.5, 2.0, 0.01, 'running')
    ref = reward_terms(0.3, 0.4, 0.5)
    assert sum(paper.values()) == pytest.approx(sum(ref.values()), abs=1e-15)
    assert set(paper) == set(REWARD_TERMS)
    nav = RewardConfig.navigation()
    t = nav.terms(ob, 0.5, 0.25, 0.01, 'success')
    assert t['r_path'] == pytest.approx(0.25) and t['r_terminal'] == 10.0 and t['r_time'] == pytest.approx(-0.03)
    assert t['r_direction'] == 0.0
    assert nav.terms(ob, 0.5, 0.0, 0.01, 'failure')['r_terminal'] == -5.0
    assert nav.terms(ob, 0.5, 0.0, 0.01, 'timeout')['r_terminal'] == -10.0
    with pytest.raises(ValueError):
        RewardConfig(success=float('nan'))


@pytest.mark.unit
def test_path_progress_ignores_jumps():
    p = PathProgress()
    assert p.update(10.0, 4.0) == 0.0
    assert p.update(12.0, 4.0) == pytest.approx(0.5)
    assert p.update(30.0, 4.0) == 0.0              # 4.5 diameters in one period: a centerline update
    assert p.update(29.0, 4.0) == pytest.approx(-0.25)


def _y_env(condition='static', config=LEARNED):
    tree = ybif_tree(35.0, 4.0)
    motion = make_motion(tree, 'sway') if condition != 'static' else None
    return tree, GuidewireNavEnv(AnatomyScenarios(tree, HEART_WIRE, condition, motion=motion, targets=['T1']), config)


@pytest.mark.unit
def test_env_spaces_and_reward_terms_on_the_y():
    from stable_baselines3.common.env_checker import check_env
    _, env = _y_env()
    check_env(env)
    assert env.action_space.shape == (2,) and env.observation_space.shape == (15,)
    obs, info = env.reset(seed=3)
    done, total, steps = False, 0.0, 0
    while not done:
        obs, r, term, trunc, info = env.step(_policy(obs))
        assert r == pytest.approx(sum(info[k] for k in REWARD_TERMS), abs=1e-9)
        assert env.observation_space.contains(obs)
        total += r
        steps += 1
        done = term or trunc
    assert info['outcome'] in ('success', 'failure', 'timeout')
    # one decision is action_repeat simulator steps (the last one may end early)
    assert info['elapsed_s'] == pytest.approx(steps * 4 * 0.01, abs=4 * 0.01)
    assert info['r_terminal'] == {'success': 10.0, 'failure': -5.0, 'timeout': -10.0}[info['outcome']]


@pytest.mark.unit
def test_the_safety_layer_stops_and_retracts_a_pushed_wire():
    """With a force limit below the wire's friction, full insertion trips it at once: the env backs the wire off
    (the device's own layer), whatever the policy commands."""
    cfg = dataclasses.replace(LEARNED, safety=SafetyConfig(max_push_force_n=0.01, retract_mm=1.0))
    _, env = _y_env(config=cfg)
    env.reset(seed=0)
    states, speeds = [], []
    for _ in range(30):
        _, _, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        states.append(info['safety'])
        speeds.append(info['insertion_mm_s'])
        if term or trunc:
            break
    assert 'force_limit' in states
    assert min(speeds) < 0                          # the retraction
    _, env_free = _y_env()
    env_free.reset(seed=0)
    for _ in range(30):
        _, _, _, _, info = env_free.step(np.array([1.0, 0.0], np.float32))
        assert info['safety'] == 'ok' and info['insertion_mm_s'] == pytest.approx(20.0)


class _Recorder:
    """A shape source that records what the env gives its controller, simulator step by simulator step."""

    def __init__(self) -> None:
        self.inner = TrueShapeSource()
        self.shapes: list[np.ndarray] = []

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def __call__(self, state) -> np.ndarray:
        s = self.inner(state)
        self.shapes.append(np.array(s))
        return s


@pytest.mark.unit
@pytest.mark.parametrize('condition', ['static', 'dynamic-update'])
def test_controller_reproduces_the_learned_env_step_by_step(condition):
    """Fed the shapes and centerlines the env saw at each simulator step, the controller decides every
    action_repeat steps on the env's observation and commands the env's insertion and rotation."""
    tree, env = _y_env(condition)
    rec = _Recorder()
    env.shape_source = rec
    centerlines: list = []
    obs, info = env.reset(seed=7)
    provider = env.episode.centerlines
    centerlines.append(provider(env.episode.sim))

    def recording(sim):
        c = provider(sim)
        centerlines.append(np.array(c))
        return c
    env.episode.centerlines = recording
    sim = env.episode.sim
    ctl = NavigationController(tree, sim.wire.tip_length_mm, _policy,
                               ControllerConfig(dt_s=sim.config.dt_s, learned=LEARNED.learned))
    ctl.start(info['target'], np.random.default_rng(0))
    fed = 0
    done, decisions = False, 0
    while not done:
        action = _policy(obs)
        obs_next, _, term, trunc, info = env.step(action)
        v, w, _, _ = LEARNED.learned.command(action)
        n_sub = len(rec.shapes) - 1 - fed           # simulator steps of this decision
        for j in range(n_sub):
            cmd = ctl.step(rec.shapes[fed], centerlines[fed])
            if j == 0:                               # a decision, on the env's observation
                assert ctl.steps % 4 == 1
                np.testing.assert_allclose(cmd.observation.vector, obs[:11], rtol=0, atol=1e-6)
            assert cmd.insertion_mm_s == pytest.approx(v, abs=1e-9)
            assert cmd.rotation_rad_s == pytest.approx(w, abs=1e-9)
            fed += 1
        obs = obs_next
        decisions += 1
        done = term or trunc
    assert decisions > 10
    assert info['outcome'] in ('success', 'failure', 'timeout')
