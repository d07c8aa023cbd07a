"""NavigationController (the env's policy + driver without the simulator) and the node-input helpers."""
import copy

import numpy as np
import pytest

from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.physics.wire import HEART_WIRE
from guidewire_sim.core.scenes import make_motion
from nav_policy.core.controller import ControllerConfig, NavigationController, identify_target, sensed_shape
from nav_policy.core.driver import driver_config
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import OmegaRule
from nav_policy.core.scenarios import AnatomyScenarios
from nav_policy.core.shape_sources import wire_shape


def _policy(obs):
    """A deterministic policy that turns and changes its mind (exercises the action history)."""
    o = np.asarray(obs, float)
    return np.array([np.tanh(3.0 * o[-2] + 2.0 * o[0] - 1.5 * o[-3] + 0.3)], np.float32)


@pytest.mark.unit
@pytest.mark.parametrize('driver', ['paper', 'retry-search-short-transit'])
def test_controller_reproduces_the_env_step_by_step(driver):
    """Fed the env's wire shapes and centerlines, with the env's driver state, the controller gives the env's
    observation, insertion speed and rotation at every step of a whole episode (a moving Y)."""
    tree = ybif_tree(35.0, 4.0)
    cfg = EnvConfig.with_driver(driver)
    env = GuidewireNavEnv(AnatomyScenarios(tree, HEART_WIRE, 'dynamic-update', motion=make_motion(tree, 'sway'),
                                           targets=['T1']), cfg)
    obs, info = env.reset(seed=5)
    sim = env.episode.sim
    ctl = NavigationController(tree, sim.wire.tip_length_mm, _policy,
                               ControllerConfig(driver=cfg.driver, max_rotation_rad_s=cfg.max_rotation_rad_s,
                                                dt_s=sim.config.dt_s))
    ctl.start(info['target'], np.random.default_rng(0))
    ctl.driver = copy.deepcopy(env._driver)        # the env's driver as reset (speed and generator state)
    done, steps, turned = False, 0, 0
    centerlines = sim.centerline_points_now()
    while not done:
        cmd = ctl.step(wire_shape(sim.state), centerlines)
        np.testing.assert_allclose(cmd.observation.vector, obs, rtol=0, atol=1e-6)
        rotation_before = sim.state.rotation_rad
        obs, _, term, trunc, info = env.step(np.array([cmd.action], np.float32))
        assert cmd.insertion_mm_s == pytest.approx(info['insertion_mm_s'], abs=1e-12)
        applied = (sim.state.rotation_rad - rotation_before) / sim.config.dt_s
        if info['converged']:
            assert applied == pytest.approx(cmd.rotation_rad_s, abs=1e-9)
        turned += cmd.driver_turning
        centerlines = sim.centerline_points_now()
        done, steps = term or trunc, steps + 1
    # the policy steers away from the wrong branch (omega) and reaches T1 (every seed 0-7 tried, both drivers); the
    # env's verdict is the judge's on the final state of the moving vessels
    assert steps > 50 and info['outcome'] == 'success' and term and not trunc, info['reason']
    from guidewire_sim.core.episode import EpisodeJudge
    st = sim.state
    assert EpisodeJudge(tree, 'T1').evaluate(st.tip_mm, st.out_of_vessel, info['elapsed_s'],
                                             sim.centerline_points_now()).outcome == 'success'


@pytest.mark.unit
def test_controller_rejects_bad_input_without_changing_state():
    tree = ybif_tree(35.0, 4.0)
    ctl = NavigationController(tree, 4.5, OmegaRule())
    with pytest.raises(RuntimeError):
        ctl.step(np.zeros((5, 3)), None)
    with pytest.raises(ValueError, match='not in the anatomy'):
        ctl.start('nowhere', np.random.default_rng(0))
    ctl.start(tree.targets[0].name, np.random.default_rng(0))
    p0, d = tree.insertion.point, tree.insertion.direction
    good = sensed_shape(p0 + np.outer(np.linspace(0, 3, 4), d), d, 20.0)
    bad = good.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        ctl.step(bad, None)
    with pytest.raises(ValueError, match='NaN'):
        ctl.step(good, np.full_like(tree.all_points(), np.nan))
    assert ctl.steps == 0
    cmd = ctl.step(good, None)
    assert ctl.steps == 1 and np.isfinite(cmd.insertion_mm_s) and np.isfinite(cmd.rotation_rad_s)
    with pytest.raises(ValueError):
        ControllerConfig(dt_s=0.0)


@pytest.mark.unit
def test_sensed_shape_pads_along_the_introducer_and_trims_to_the_sensed_length():
    d = np.array([0.0, 0.6, 0.8])
    tip = np.array([1.0, 2.0, 3.0])
    short = tip + np.outer(np.linspace(0.0, 3.0, 4), d)       # 3 mm inserted, straight
    out = sensed_shape(short, d, 20.0, spacing_mm=2.5)
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(out, axis=0), axis=1))])
    assert arc[-1] >= 20.0 and arc[-1] < 20.0 + 2.5 + 1e-9
    np.testing.assert_allclose(out[-4:], short)
    # the padding is on the introducer's line through the first sensed point
    off = out[:-4] - short[0]
    np.testing.assert_allclose(np.cross(off, d), 0.0, atol=1e-12)
    assert np.all(off @ d < 0)
    # a long shape is trimmed to the distal sensed length (plus the one point before it)
    long = tip + np.outer(np.linspace(0.0, 100.0, 101), d)
    out = sensed_shape(long, d, 20.0)
    np.testing.assert_allclose(out[-1], long[-1])
    assert len(out) == 22
    with pytest.raises(ValueError, match='NaN'):
        sensed_shape(np.array([[0, 0, np.nan]]), d, 20.0)
    with pytest.raises(ValueError):
        sensed_shape(np.zeros((0, 3)), d, 20.0)


@pytest.mark.unit
def test_identify_target_at_rest_and_moved():
    tree = ybif_tree(35.0, 4.0)
    for t in tree.targets:
        name, dist = identify_target(tree, np.asarray(t.point) + 0.5)
        assert name == t.name and dist == pytest.approx(np.sqrt(3) * 0.5)
    # the vessels shifted 30 mm sideways: the moved targets are found by the moved points
    shift = np.array([30.0, 0.0, 0.0])
    pts = tree.all_points() + shift
    cache = {}
    for t in tree.targets:
        name, dist = identify_target(tree, np.asarray(t.point) + shift, pts, cache)
        assert name == t.name and dist == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match='NaN'):
        identify_target(tree, [np.nan, 0, 0])


@pytest.mark.unit
def test_default_driver_is_the_main_jobs():
    assert ControllerConfig().driver == driver_config('retry-search-short-transit')
