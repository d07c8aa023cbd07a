"""The graph's pieces without DDS: message layouts of the C-arm and the FBG interrogator (round trips and the
errors a malformed message gets), the C-arm's vessels against the simulator's at the same sim time, the motion
node's binning against the C-arm's own binned geometry, the shape from the introducer pose against the simulator's
reference, the run plan of each option, and the monitor's stamp reading."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from rclpy.serialization import serialize_message

from guidewire_common.ros import conversions as conv
from guidewire_common.ros import fbg_msgs, fluoro_msgs
from guidewire_sim.core.imaging.carm import CArm, CArmConfig

# ------------------------------------------------------------------------------------------------ C-arm messages


def test_image_32fc1_round_trip_is_exact_and_mono16_within_half_a_count():
    rng = np.random.default_rng(0)
    img = rng.uniform(0.0, 9.0, (32, 48)).astype(np.float32)
    back = fluoro_msgs.image_array(fluoro_msgs.image_msg(1.5, img, '32FC1'))
    assert back.dtype == np.float32 and np.array_equal(back, img)
    msg = fluoro_msgs.image_msg(1.5, img, 'mono16')
    assert (msg.height, msg.width, msg.step, len(msg.data)) == (32, 48, 96, 32 * 48 * 2)
    err = np.abs(fluoro_msgs.image_array(msg) - img).max()
    assert err <= 0.5 * fluoro_msgs.MONO16_LINE_INTEGRAL_PER_COUNT + 1e-7


@pytest.mark.parametrize('mutate, match', [
    (lambda m: setattr(m, 'encoding', 'rgb8'), 'encoding'),
    (lambda m: setattr(m, 'data', bytes(m.data)[:-4]), 'bytes'),
    (lambda m: setattr(m, 'step', m.step + 4), 'step'),
    (lambda m: setattr(m, 'height', 0), 'size'),
])
def test_malformed_image_is_refused(mutate, match):
    msg = fluoro_msgs.image_msg(0.0, np.ones((8, 8), np.float32))
    mutate(msg)
    with pytest.raises(fluoro_msgs.FluoroMessageError, match=match):
        fluoro_msgs.image_array(msg)


def test_nan_image_is_refused():
    img = np.ones((4, 4), np.float32)
    img[1, 2] = np.nan
    with pytest.raises(fluoro_msgs.FluoroMessageError, match='NaN'):
        fluoro_msgs.image_array(fluoro_msgs.image_msg(0.0, img))


@pytest.mark.parametrize('lao, cranial', [(90.0, 0.0), (30.0, 20.0), (-45.0, -10.0)])
def test_camera_info_and_extrinsics_give_the_carms_projection(lao, cranial):
    carm = CArm(CArmConfig(lao_deg=lao, cranial_deg=cranial))
    K, w, h = fluoro_msgs.intrinsics(fluoro_msgs.camera_info_msg(0.0, carm.K, *carm.shape[::-1]))
    R, t = fluoro_msgs.extrinsic_rt(fluoro_msgs.extrinsics_msg(0.0, carm.source_mm, carm.camera_axes))
    assert (w, h) == (carm.config.width_px, carm.config.height_px)
    P = fluoro_msgs.projection(K, R, t)
    assert np.allclose(P, carm.P, rtol=0, atol=1e-9 * np.abs(carm.P).max())


def test_extrinsics_in_another_frame_or_not_unit_are_refused():
    carm = CArm()
    msg = fluoro_msgs.extrinsics_msg(0.0, carm.source_mm, carm.camera_axes)
    msg.header.frame_id = 'world'
    with pytest.raises(fluoro_msgs.FluoroMessageError, match='expected'):
        fluoro_msgs.extrinsic_rt(msg)
    msg = fluoro_msgs.extrinsics_msg(0.0, carm.source_mm, carm.camera_axes)
    msg.transform.rotation.w *= 2.0
    with pytest.raises(fluoro_msgs.FluoroMessageError, match='unit'):
        fluoro_msgs.extrinsic_rt(msg)


# ------------------------------------------------------------------------------------------------ motion node core
def test_binned_intrinsics_match_the_carms_own_binned_geometry():
    from fluoro_motion.core.frame_update import binned_intrinsics
    for b in (2, 4):
        assert np.allclose(binned_intrinsics(CArm().K, b), CArm(CArmConfig().binned(b)).K, atol=1e-12)


def test_bin_image_takes_block_means():
    from fluoro_motion.core.frame_update import bin_image
    img = np.arange(16, dtype=np.float32).reshape(4, 4)
    assert np.array_equal(bin_image(img, 2), np.array([[2.5, 4.5], [10.5, 12.5]], np.float32))
    with pytest.raises(ValueError, match='multiple'):
        bin_image(np.ones((5, 4), np.float32), 2)


def test_updater_takes_the_networks_view_and_refuses_another():
    from fluoro_motion.core.frame_update import CenterlineUpdater
    from fluoro_motion.core.model_io import SHIPPED_MODEL, MotionPredictor
    from guidewire_sim.core.anatomy.procedural import ybif_tree
    up = CenterlineUpdater(MotionPredictor.load(SHIPPED_MODEL), ybif_tree(35.0, 4.0))
    lateral = CArm(CArmConfig(lao_deg=90.0))            # the simulated C-arm's default: 256 x 256
    assert up.check_camera(lateral.K, 256, 256, lateral.R, lateral.t) == 2
    ap = CArm(CArmConfig(lao_deg=0.0))
    with pytest.raises(ValueError, match='differ'):
        up.check_camera(ap.K, 256, 256, ap.R, ap.t)
    with pytest.raises(ValueError, match='bin'):
        up.check_camera(lateral.K, 200, 200, lateral.R, lateral.t)


# ------------------------------------------------------------------------------------------------ C-arm vs simulator
def test_carm_sees_the_vessels_where_the_simulator_has_them():
    """The C-arm computes the motion from sim time itself: at the simulator's sim time its vessels are the
    simulator's, and the displacement it warps the CT with is that motion (within the 8 mm lattice's
    trilinear interpolation)."""
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene
    from guidewire_sim.ros.carm_sim_node import device_from_parameters
    scene = build_scene('liver')
    sim = Simulator(scene.motion, wire=scene.wire)
    sim.reset(0.2)
    device, _ = device_from_parameters(dict(anatomy='liver', seed=0, motion='breathing', rate_hz=15.0,
                                            lao_deg=90.0, cranial_deg=0.0, binning=4, contrast=False, noise=False,
                                            dose_per_mm2=4e5, noise_seed=0, encoding='32FC1'))
    rest = scene.tree.all_points()
    moved = 0.0
    for _ in range(4):
        for _ in range(37):
            sim.step(10.0, 0.0)
        t = sim.time_s
        truth = sim.centerline_points_now()
        assert np.allclose(device.vessel_points(t), truth, atol=1e-9)
        dvf = device.renderer.displacement(t)
        warped = rest + dvf.sample(torch.from_numpy(rest).float()).double().numpy()
        err = np.linalg.norm(warped - truth, axis=1)
        assert err.max() < 1.0 and err.mean() < 0.25, (err.max(), err.mean())
        moved = max(moved, float(np.abs(truth - rest).max()))
    assert moved > 3.0          # the breathing moved the veins: the comparisons above are not trivial


# ------------------------------------------------------------------------------------------------ FBG messages
def test_strain_cloud_round_trip_keeps_nan_and_refuses_inf():
    d = np.array([250.0, 10.0, 1.0])
    s = np.array([[1.0, -2.0, 3.5, np.nan], [0.1, 0.2, 0.3, 0.4], [-9.0, 8.0, 7.0, 6.0]])
    d2, s2 = fbg_msgs.parse_strain(fbg_msgs.strain_cloud(2.0, d, s))
    assert np.allclose(d2, d, rtol=1e-12) and np.allclose(s2, s, rtol=1e-12, equal_nan=True)
    s[1, 1] = np.inf
    with pytest.raises(fbg_msgs.FbgMessageError, match='inf'):
        fbg_msgs.parse_strain(fbg_msgs.strain_cloud(2.0, d, s))


@pytest.mark.parametrize('mutate, match', [
    (lambda m: setattr(m.fields[0], 'name', 'x'), 'tip_distance'),
    (lambda m: setattr(m, 'data', bytes(m.data)[:-8]), 'bytes'),
    (lambda m: setattr(m.fields[2], 'datatype', 7), 'float64'),
    (lambda m: setattr(m, 'fields', m.fields[:3]), 'shift_0'),
])
def test_malformed_strain_is_refused(mutate, match):
    msg = fbg_msgs.strain_cloud(0.0, np.array([2.0, 1.0]), np.zeros((2, 4)))
    mutate(msg)
    with pytest.raises(fbg_msgs.FbgMessageError, match=match):
        fbg_msgs.parse_strain(msg)


def test_introducer_pose_round_trip():
    from scipy.spatial.transform import Rotation
    frame = Rotation.from_rotvec([0.3, -1.1, 2.0]).as_matrix()
    p, f = fbg_msgs.parse_introducer(fbg_msgs.introducer_pose(1.0, np.array([1.0, -2.0, 3.0]), frame))
    assert np.allclose(p, [1.0, -2.0, 3.0]) and np.allclose(f, frame, atol=1e-12)


def test_shape_from_the_introducer_pose_matches_the_simulators_reference():
    """fbg_shape_node's path: shifts + insertion + the pose published at the introducer's exit give the tip the
    reconstruction from the simulator's own reference edge gives (the reference depth covers the last element
    behind the insertion point, where the simulated wire may start to bend)."""
    from fbg_shape.core.fibre import FibreCalibration
    from fbg_shape.core.reconstruct import ReferencePose, reconstruct_shape
    from fbg_shape.core.stream import StrainToShape
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene
    from guidewire_sim.core.sensors.fbg import FbgSensor, SensorConfig
    from guidewire_sim.core.sensors.models import sensor_config
    scene = build_scene('ybif', moving=False)
    sim = Simulator(scene.motion, wire=scene.wire)
    sim.reset(0.7)
    for _ in range(250):
        sim.step(15.0, 1.0)
    layout = sensor_config('legacy-dense').layout()   # dense: the check is the stream's geometry, not the fibre
    m = FbgSensor(layout, scene.wire, SensorConfig(noise_pm=0.0, drift_std_k=0.0, seed=0)).measure(sim.state)
    cal = FibreCalibration.from_layout(layout)
    own = reconstruct_shape(m.wavelength_shift_pm, m.arc_length_mm, cal,
                            ReferencePose(m.reference_arc_length_mm, m.reference_position_mm, m.reference_frame),
                            m.tip_arc_length_mm)
    exit_mm = m.reference_position_mm + (m.tip_arc_length_mm - sim.state.insertion_mm
                                         - m.reference_arc_length_mm) * m.reference_frame[:, 2]
    pos, frames = StrainToShape(cal).shape(m.tip_distance_mm, m.wavelength_shift_pm, sim.state.insertion_mm,
                                           exit_mm, m.reference_frame)
    assert np.linalg.norm(pos[-1] - own.tip_position_mm) < 0.02
    assert np.linalg.norm(pos[-1] - sim.state.positions_mm[-1]) < 0.5
    assert np.linalg.norm(pos[0] - exit_mm) < 0.005         # the published shape starts at the insertion point
    assert frames.shape == (len(pos), 3, 3)


def test_published_shape_is_fine_over_the_sensed_length_and_coarse_behind():
    from fbg_shape.core.stream import StreamConfig, sample_arcs
    a = sample_arcs(-150.0, StreamConfig(step_mm=0.5, fine_length_mm=40.0, coarse_step_mm=2.0))
    assert a[0] == -150.0 and a[-1] == 0.0 and np.all(np.diff(a) > 0)
    gaps = np.diff(a)
    assert np.allclose(gaps[a[1:] > -40.0 + 1e-9], 0.5) and np.allclose(gaps[a[1:] <= -40.0 + 1e-9], 2.0)
    assert len(a) == 55 + 80 + 1
    short = sample_arcs(-10.0, StreamConfig())
    assert np.allclose(np.diff(short), 0.5) and short[0] == -10.0


def test_scenario_files_give_the_shape_node_the_simulated_fibre():
    """In every scenario file fbg_shape_node's calibration preset is the sensor guidewire_sim_node simulates, and
    that preset's calibration describes the simulated fibre (cores, offset, grating length, optics)."""
    import yaml

    from fbg_shape.core.fibre import FibreCalibration
    from fbg_shape.core.sensors import calibration_for
    from guidewire_bringup.core.graph_scenario import CONFIG_DIR
    from guidewire_sim.core.sensors.models import sensor_config
    for name in ('liver', 'heart', 'ybif'):
        params = yaml.safe_load((CONFIG_DIR / f'{name}.yaml').read_text())
        sensor = params['guidewire_sim_node']['ros__parameters']['fbg_sensor']
        assert params['fbg_shape_node']['ros__parameters']['sensor'] == sensor
        got, want = calibration_for(sensor), FibreCalibration.from_layout(sensor_config(sensor).layout())
        assert got.core_angles_rad == pytest.approx(want.core_angles_rad)
        for key in ('core_offset_mm', 'strain_to_pm', 'grating_length_mm', 'spin_rad_per_mm'):
            assert getattr(got, key) == pytest.approx(getattr(want, key), rel=1e-12), key
        assert got.centre_core == want.centre_core


# ------------------------------------------------------------------------------------------------ run plan
def test_default_plan_is_the_papers_full_pipeline_on_the_liver():
    from guidewire_bringup.core.graph_scenario import GraphOptions, plan_graph
    plan = plan_graph(GraphOptions())
    assert plan.nodes[-1] == 'guidewire_sim_node' and len(plan.nodes) == 5
    assert plan.motion == 'breathing' and plan.centerlines == 'predicted'
    assert plan.remaps['nav_policy_node'] == []
    # on sim time: the node that times itself; the others stamp with their inputs' stamps (no /clock wake-ups)
    assert {n for n in plan.nodes if plan.params[n].get('use_sim_time')} == {'carm_sim_node'}
    sim = plan_graph(GraphOptions(catch_up_steps=4, catch_up_backlog_s=2.0)).params['guidewire_sim_node']
    assert (sim['max_catch_up_steps'], sim['max_catch_up_backlog']) == (4, 2.0)


@pytest.mark.parametrize('kw, nodes, remaps, motion', [
    (dict(anatomy='heart'), 4, [('vessels/centerlines', 'vessels/centerlines_truth')], 'heart'),
    (dict(shape='truth'), 4, [('guidewire/tip_shape', 'guidewire/shape_truth')], 'breathing'),
    (dict(condition='dynamic'), 4, [('vessels/centerlines', 'vessels/centerlines_preoperative_only')], 'breathing'),
    (dict(condition='static', anatomy='ybif'), 4, [('vessels/centerlines', 'vessels/centerlines_preoperative_only')],
     'none'),
])
def test_plan_of_each_condition(kw, nodes, remaps, motion):
    from guidewire_bringup.core.graph_scenario import GraphOptions, plan_graph
    plan = plan_graph(GraphOptions(**kw))
    assert len(plan.nodes) == nodes and plan.remaps['nav_policy_node'] == remaps and plan.motion == motion
    assert plan.params['guidewire_sim_node']['motion'] == motion == plan.params['carm_sim_node']['motion']


@pytest.mark.parametrize('kw, match', [
    (dict(anatomy='kidney'), 'anatomy'), (dict(condition='fast'), 'condition'), (dict(rate_factor=0.0), 'rate'),
    (dict(anatomy='/nonexistent/tree.json'), 'does not exist'), (dict(catch_up_backlog_s=float('nan')), 'backlog'),
    (dict(catch_up_backlog_s=11.0), 'backlog'), (dict(fbg_sensor='fbg'), 'fbg sensor'),
    (dict(fbg_reconstruction='spline'), 'fbg reconstruction'),
])
def test_bad_options_are_refused(kw, match):
    from guidewire_bringup.core.graph_scenario import GraphOptions, ScenarioError
    with pytest.raises(ScenarioError, match=match):
        GraphOptions(**kw)


def test_predicted_centerlines_of_a_motion_without_network_are_refused():
    from guidewire_bringup.core.graph_scenario import GraphOptions, ScenarioError, plan_graph
    with pytest.raises(ScenarioError, match='no motion network'):
        plan_graph(GraphOptions(anatomy='heart', centerlines='predicted'))


def test_biplane_plan_adds_a_second_carm_on_fluoro_b_and_the_biplane_network(tmp_path):
    from guidewire_bringup.core.graph_scenario import GraphOptions, ScenarioError, plan_graph, shipped_biplane_model
    plan = plan_graph(GraphOptions(biplane=True))
    assert plan.nodes.index('carm_b_sim_node') == plan.nodes.index('carm_sim_node') + 1 and len(plan.nodes) == 6
    a, b = plan.params['carm_sim_node'], plan.params['carm_b_sim_node']
    assert (a['lao_deg'], b['lao_deg']) == (90.0, 0.0) and b['noise_seed'] != a['noise_seed']
    assert {k: v for k, v in a.items() if k not in ('lao_deg', 'noise_seed')} == \
        {k: v for k, v in b.items() if k not in ('lao_deg', 'noise_seed')}
    cmd = plan.command('carm_b_sim_node', tmp_path, tmp_path / 'params.yaml')
    assert cmd[0].endswith('/carm_sim_node') and '__node:=carm_b_sim_node' in cmd
    assert {'fluoro/image:=fluoro_b/image', 'fluoro/camera_info:=fluoro_b/camera_info',
            'fluoro/extrinsics:=fluoro_b/extrinsics'} <= set(cmd)
    assert plan.params['fluoro_motion_node']['model_biplane'] == str(shipped_biplane_model())
    assert 'carm_b_sim_node' in plan.params_file()
    assert 'carm_b_sim_node' not in plan_graph(GraphOptions()).nodes
    with pytest.raises(ScenarioError, match='predicted centerlines'):
        plan_graph(GraphOptions(biplane=True, centerlines='truth'))


@pytest.mark.parametrize('sensor', ['fbg-array', 'ofdr', 'legacy-dense'])
def test_fbg_sensor_option_sets_the_simulated_fibre_and_the_shape_nodes_calibration_together(sensor):
    from guidewire_bringup.core.graph_scenario import GraphOptions, plan_graph
    for anatomy in ('liver', 'heart', 'ybif'):
        plan = plan_graph(GraphOptions(anatomy=anatomy, fbg_sensor=sensor, fbg_reconstruction='mechanics'))
        shape = plan.params['fbg_shape_node']
        assert plan.params['guidewire_sim_node']['fbg_sensor'] == shape['sensor'] == sensor
        assert shape['reconstruction'] == 'mechanics'
    default = plan_graph(GraphOptions())
    assert default.params['fbg_shape_node']['sensor'] == default.params['guidewire_sim_node']['fbg_sensor']


def test_a_scenario_file_whose_fibres_differ_is_refused(monkeypatch):
    from guidewire_bringup.core import graph_scenario as gs
    files = gs.scenario_defaults('liver')
    files['fbg_shape_node']['sensor'] = 'ofdr' if files['guidewire_sim_node']['fbg_sensor'] != 'ofdr' else 'fbg-array'
    monkeypatch.setattr(gs, 'scenario_defaults', lambda anatomy: files)
    with pytest.raises(gs.ScenarioError, match='differ'):
        gs.plan_graph(gs.GraphOptions())
    assert gs.plan_graph(gs.GraphOptions(fbg_sensor='ofdr')).params['fbg_shape_node']['sensor'] == 'ofdr'


def test_the_shape_nodes_wire_is_the_simulators(tmp_path):
    """The mechanics model needs the simulated wire: a named scene's (its scenario file), a file's by its root
    diameter (this validation tree's 6.8 mm root takes the liver wire; the Y's file the heart wire)."""
    from guidewire_bringup.core.graph_scenario import GraphOptions, ScenarioError, plan_graph
    from guidewire_sim.core.scenes import SCENE_WIRE
    for name, wire in SCENE_WIRE.items():
        assert plan_graph(GraphOptions(anatomy=name, condition='static')).params['fbg_shape_node']['wire'] == wire
    wide = (Path(__file__).resolve().parents[1] / 'docs' / 'results' / 'learned_insertion' / 'old_generator'
            / 'random-validation-9.json')
    assert plan_graph(GraphOptions(anatomy=str(wide), condition='static')).params['fbg_shape_node']['wire'] == 'liver'
    broken = tmp_path / 'tree.json'
    broken.write_text('{"format": "guidewire-anatomy/1", "branches": ')
    with pytest.raises(ScenarioError, match='cannot choose the wire'):
        plan_graph(GraphOptions(anatomy=str(broken), condition='static'))


def test_the_plans_fibre_names_are_the_packages():
    from fbg_shape.core.reconstruct import METHODS
    from guidewire_bringup.core.graph_scenario import FBG_RECONSTRUCTIONS, FBG_SENSORS
    from guidewire_sim.core.sensors.models import SENSORS
    assert set(FBG_SENSORS) == set(SENSORS) and set(FBG_RECONSTRUCTIONS) == set(METHODS)


# ------------------------------------------------------------------------------------------------ monitor
def test_raw_stamps_of_serialized_messages():
    from guidewire_bringup.ros.graph_monitor import marker_array_stamp_s, raw_stamp_s
    t = 12.345678901
    for msg in (conv.joint_state(t, 1.0, 0.5, (0.0, 0.0), 0.0, 0.0), conv.clock(t),
                fluoro_msgs.image_msg(t, np.zeros((2, 2))), fbg_msgs.strain_cloud(t, [1.0], np.zeros((1, 4)))):
        assert math.isclose(raw_stamp_s(serialize_message(msg)), t, abs_tol=1e-9)
    branch = type('B', (), {'id': 0, 'points': np.zeros((3, 3)), 'radius': np.ones(3)})
    assert math.isclose(marker_array_stamp_s(serialize_message(conv.centerline_markers(t, [branch]))), t,
                        abs_tol=1e-9)
    assert marker_array_stamp_s(serialize_message(conv.MarkerArray())) is None


def test_topic_stat_counts_gaps_as_lost():
    from guidewire_bringup.ros.graph_monitor import TopicStat
    st = TopicStat(period_s=0.01)
    for k in [0, 1, 2, 5, 6, 6, 9]:           # 3, 4, 7, 8 missing; 6 twice; back in time once below
        st.add(k * 0.01)
    st.add(0.02)
    assert (st.count, st.lost, st.out_of_order) == (8, 4, 1)


def test_soak_plot_of_memory_samples_and_nothing_without_them(tmp_path):
    from guidewire_bringup.core.graph_report import plot_soak
    soak = {'wall_s': 120.0, 'episodes': 3, 'latency_p99_first_ms': 60.0, 'latency_p99_last_ms': 66.0,
            'rss_growth_percent': {'a_node': 2.0, 'b_node': 0.0},
            'rss_samples': [[5.0, {'a_node': 100.0, 'b_node': 50.0}], [60.0, {'a_node': 101.0, 'b_node': 50.0}],
                            [115.0, {'a_node': 102.0, 'b_node': 50.0}]]}
    path = plot_soak(soak, tmp_path / 'soak.png', 'test')
    assert path is not None and path.stat().st_size > 10_000 and path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert plot_soak(dict(soak, rss_samples=soak['rss_samples'][:1]), tmp_path / 'none.png', 'test') is None
    assert not (tmp_path / 'none.png').exists()
