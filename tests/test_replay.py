"""CI replay of the committed reference bag (issue 37): ``tests/data/bags/liver_reference`` (the devices' output of
the start of a liver episode with breathing, ``scripts/record_reference_bag.sh``; tests/data/bags/README.md) is
played with ``gwnav bag play --clock`` (the bag's own ``/clock``) into the perception and policy nodes, and what
they publish is checked against the bag's truth topics at the same stamps:

- ``fluoro_motion_node``: ``vessels/centerlines`` against ``vessels/centerlines_truth`` (interpolated in sim time),
  the shipped network under a threshold, the same network with zeroed weights over it (both in one replay);
- ``fbg_shape_node``: the tip of ``guidewire/tip_shape`` against ``guidewire/shape_truth``'s (same stamps) under
  0.5 mm, and a node with a wrong fibre calibration over it (same replay);
- ``nav_policy_node`` with both perception nodes: commands at the control rate, finite and in range, and two
  replays (fresh nodes each) give the same command stream within a bound. Not bit-identical: the nodes take
  the newest message of each input when one arrives, so what a step sees depends on arrival order, not on sim
  time alone. nav_policy_node uses the newest centerlines at each shape step, and the step a frame's
  centerlines reach depends on fluoro_motion_node's latency (ms of inference) against the 10 ms step;
  fbg_shape_node, under load, sometimes reconstructs a sample with the next step's pose (2-4 of 205 shapes
  differed, by ~0.03 mm); the zero commands before the first shape are 1-4. The policy and driver carry state
  (observation history, last action, random speed draws), so after the first differing step the rest of the
  stream differs a little. Measured: the centerlines per stamp identical, 205 control steps in every replay.

Each replay test runs in a ROS domain of its own (localhost only); every process it started is stopped at its end.
The bag itself is checked without ROS: rosbag2 metadata v9 + MCAP, read by ``rosbags`` and by ``mcap`` +
``mcap_ros2``, and ``gwnav bag info`` prints its topics.
"""
from __future__ import annotations

import functools
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import ros_helpers
import yaml

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / 'tests' / 'data' / 'bags' / 'liver_reference'
PARAMS = ROOT / 'ros_ws' / 'src' / 'guidewire_bringup' / 'guidewire_bringup' / 'config' / 'liver.yaml'
#: the fibre the bag was recorded with (tests/data/bags/README.md): the dense 4-core one of the first evaluation
BAG_FIBRE = ('-p', 'sensor:=legacy-dense', '-p', 'reconstruction:=interpolation')
GWNAV = [sys.executable, '-m', 'guidewire_bringup.cli']
NODE_READY_S = 240.0        # node start on a loaded 2-core machine (torch, the CT-based liver tree)
MAX_BAG_BYTES = 5_000_000
PLAY_DELAY_S = 3.0          # after the first subscriber of every played topic, before playing

TOPICS = {
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/fluoro/image': 'sensor_msgs/msg/Image',
    '/fluoro/camera_info': 'sensor_msgs/msg/CameraInfo',
    '/fluoro/extrinsics': 'geometry_msgs/msg/TransformStamped',
    '/fbg/strain': 'sensor_msgs/msg/PointCloud2',
    '/guidewire/introducer_pose': 'geometry_msgs/msg/PoseStamped',
    '/guidewire/shape_truth': 'nav_msgs/msg/Path',
    '/vessels/centerlines_truth': 'visualization_msgs/msg/MarkerArray',
    '/navigation/target': 'geometry_msgs/msg/PointStamped',
    '/navigation/episode': 'diagnostic_msgs/msg/DiagnosticArray',
}
STEP_TOPICS = ('/clock', '/joint_states', '/fbg/strain', '/guidewire/introducer_pose', '/guidewire/shape_truth')
FLUORO_IN = ['/clock', '/fluoro/image', '/fluoro/camera_info', '/fluoro/extrinsics']
#: fbg_shape_node judges ages on its inputs' stamps (no /clock)
FBG_IN = ['/fbg/strain', '/guidewire/introducer_pose', '/joint_states']
#: the liver scenario's perception and controller run on their inputs' stamps (use_sim_time false): no /clock
NAV_IN = sorted(set(FLUORO_IN + FBG_IN + ['/navigation/target']) - {'/clock'})

#: mean centerline error (mm) over the replayed frames: the shipped network measured 1.77 mm on this bag
#: (model card: 1.72 mm on the breathing test sequence), zeroed weights leave the displacement, ~11 mm
MOTION_TRE_MM = 3.0
TIP_ERROR_MM = 0.5
#: the commands' range: insertion |v| <= 50 mm/s (the driver's speed bound), rotation |w| <= 2 pi rad/s
MAX_INSERTION_M_S = 0.05
MAX_ROTATION_RAD_S = 2.0 * math.pi
#: the replay into the three nodes runs at half speed: at 1x on this 2-core machine (loaded by other work) two
#: replays of four held the wire mid-stream, their perception older than nav_policy_node's max_shape_age (0.1 s)
#: (one: 164 control steps of 205); at x0.5 and x0.25 every replay had all 205
NAV_RATE = 0.5
#: two replays' control streams (measured over six pairs at x0.25 and x0.5: |dw| median <= 0.001 rad/s, p90
#: 0.008-0.029 rad/s, max 0.04-1.29 rad/s; |dv| 0 or one different random speed draw, <= 9.9 mm/s)
DET_ROTATION_MEDIAN_RAD_S = 0.01
DET_ROTATION_P90_RAD_S = 0.1
DET_INSERTION_MAX_M_S = 0.012      # the width of the driver's random speed range (8-20 mm/s)


# --------------------------------------------------------------------------------------------- the bag, ROS-free
@functools.lru_cache(maxsize=None)
def bag_messages(topic: str) -> list:
    """(sim stamp s, decoded message) of ``topic`` in the bag, in order (rclpy's CDR decoder)."""
    from rclpy.serialization import deserialize_message

    from guidewire_bringup.core.bag_read import open_bag
    from guidewire_bringup.ros.bag_qos import message_class
    out = []
    with open_bag(BAG) as bag:
        cls = message_class(bag.topics[topic].msgtype)
        for _, _, data in bag.messages([topic]):
            msg = deserialize_message(data, cls)
            out.append((_stamp_s(msg), msg))
    return out


def _stamp_s(msg) -> float:
    if hasattr(msg, 'clock'):
        s = msg.clock
    elif hasattr(msg, 'header'):
        s = msg.header.stamp
    else:
        s = msg.markers[0].header.stamp
    return s.sec + s.nanosec * 1e-9


@functools.lru_cache(maxsize=1)
def liver_tree():
    from guidewire_sim.core.scenes import build_tree
    return build_tree('liver', 0)


@pytest.mark.unit
def test_reference_bag_is_rosbag2_v9_mcap_and_small():
    info = yaml.safe_load((BAG / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    files = list(BAG.glob('*.mcap'))
    assert len(files) == 1 and [f['path'] for f in info['files']] == [files[0].name]
    assert sum(f.stat().st_size for f in BAG.iterdir()) <= MAX_BAG_BYTES
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {n: t['topic_metadata']['type'] for n, t in topics.items()} == TOPICS
    counts = {n: t['message_count'] for n, t in topics.items()}
    # every step of the simulator is in the bag once per step topic; 15 Hz frames over ~2 s of sim time
    assert len({counts[t] for t in STEP_TOPICS}) == 1 and counts['/clock'] >= 200
    assert counts['/fluoro/image'] == counts['/fluoro/camera_info'] == counts['/fluoro/extrinsics'] >= 30
    assert all(t['topic_metadata']['offered_qos_profiles'] for t in topics.values())
    latched = topics['/vessels/centerlines_truth']['topic_metadata']['offered_qos_profiles'][0]
    assert latched['durability'] == 'transient_local'
    clock = [t for t, _ in bag_messages('/clock')]
    assert np.allclose(np.diff(clock), 0.01, atol=1e-6)                # no step missing
    assert clock[-1] - clock[0] >= 2.0                                # half a breathing cycle (4 s)


@pytest.mark.unit
def test_rosbags_reads_and_decodes_every_message():
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    counts, frames, last_clock = {}, 0, -1.0
    with Reader(BAG) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        log_times = []
        for conn, log_ns, data in reader.messages():
            msg = store.deserialize_cdr(data, conn.msgtype)          # rosbags' own CDR decoder, every message
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            log_times.append(log_ns)
            if conn.topic == '/fluoro/image':
                assert (msg.width, msg.height, msg.encoding) == (128, 128, '32FC1') and msg.data.nbytes == 65536
                frames += 1
            elif conn.topic == '/clock':
                t = msg.clock.sec + msg.clock.nanosec * 1e-9
                assert t > last_clock
                last_clock = t
        assert log_times == sorted(log_times)
        assert counts == {c.topic: c.msgcount for c in reader.connections} and frames >= 30


@pytest.mark.unit
def test_mcap_ros2_reads_and_decodes_every_message():
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts, schemas = {}, {}
    stamps = {'/fbg/strain': [], '/guidewire/shape_truth': []}
    with open(next(BAG.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name
            if channel.topic in stamps:
                stamps[channel.topic].append(decoded.header.stamp.sec * 10 ** 9 + decoded.header.stamp.nanosec)
            if channel.topic == '/fluoro/image':
                img = np.frombuffer(bytes(decoded.data), np.float32).reshape(decoded.height, decoded.width)
                assert img.shape == (128, 128) and np.all(np.isfinite(img)) and img.max() > 0
    assert {t: s for t, s in schemas.items()} == TOPICS
    meta = yaml.safe_load((BAG / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert counts == {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    # the same steps, seen by the independent decoder, as by rclpy's
    assert stamps['/fbg/strain'] == stamps['/guidewire/shape_truth']
    assert [round(t * 1e9) for t, _ in bag_messages('/fbg/strain')] == stamps['/fbg/strain']


@pytest.mark.unit
def test_gwnav_bag_info_prints_the_topics():
    text = subprocess.run([*GWNAV, 'bag', 'info', str(BAG)], capture_output=True, text=True, timeout=120)
    assert text.returncode == 0, text.stderr
    for name, msgtype in TOPICS.items():
        assert any(line.split()[:2] == [name, msgtype] for line in text.stdout.splitlines()), (name, text.stdout)
    js = subprocess.run([*GWNAV, 'bag', 'info', str(BAG), '--json'], capture_output=True, text=True, timeout=120)
    summary = json.loads(js.stdout)
    assert summary['storage'] == 'mcap' and not summary['truncated']
    assert summary['topics']['/clock']['rate_hz'] == pytest.approx(100.0, rel=0.02)
    assert summary['topics']['/fluoro/image']['rate_hz'] == pytest.approx(15.0, rel=0.05)
    assert summary['size_bytes'] <= MAX_BAG_BYTES


# ------------------------------------------------------------------------------------------------ replay helpers
@pytest.fixture
def domain() -> int:
    """A ROS domain of this test's own (reserved for the rest of the session, like the session's)."""
    return ros_helpers.allocate_domain_id()


def start_node(start_process, domain: int, executable: str, *args: str, name: str | None = None):
    return start_process([executable, '--ros-args', *args], name=name or executable, domain_id=domain)


def wait_ready(procs, pattern_by_proc) -> None:
    for proc in procs:
        proc.wait_for_output(pattern_by_proc[proc.name], timeout_s=NODE_READY_S)


def play(start_process, domain: int, topics, node, done=lambda: False, settle_s: float = 2.0,
         rate: float = 1.0, min_subscribers=('1',)) -> dict:
    """Play ``topics`` of the bag (with its /clock if ``topics`` has it) at ``rate`` once every one has
    matched subscribers as ``min_subscribers`` says (``gwnav bag play --min-subscribers``: ``N``, ``TOPIC=N``),
    spinning ``node`` meanwhile; after the player exits, spin until ``done()`` or for ``settle_s``. The
    player's JSON result."""
    # the player waits for its publishers' matches (writer side: a reliable reader matched there gets the queued
    # messages even when its own side of the discovery lags); the delay is for best-effort readers, which drop
    # what precedes their side of the match (publisher after subscriber: up to ~2.3 s here, ../shared/FACTS.md).
    # Waiting for one subscriber where two nodes listen lost 68 of 205 strain samples on a CI run
    with_clock = '/clock' in topics      # the bag's own clock, for nodes on sim time
    player = start_process([*GWNAV, 'bag', 'play', str(BAG), *(['--clock'] if with_clock else []),
                            '--topics', *topics,
                            '--wait-for-subscribers', '--min-subscribers', *min_subscribers,
                            '--wait-timeout', '60', '--delay', str(PLAY_DELAY_S),
                            '--rate', str(rate), '--json'], name='player', domain_id=domain)
    executor = node.executor
    deadline = time.monotonic() + 120
    while player.alive and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    assert player.wait(timeout_s=10) == 0, player.output()[-2000:]
    end = time.monotonic() + settle_s
    while time.monotonic() < end and not done():
        executor.spin_once(timeout_sec=0.02)
    result = json.loads(player.output().strip().splitlines()[-1])
    assert result['clock_source'] == ('bag' if with_clock else 'none') and result['messages'] > 0
    return result


def subscribe(node, msg_type, topic, qos, sink, depth: int = 500):
    """A subscription with ``qos``'s policies and a deep queue (the test process must not drop what arrived)."""
    from rclpy.qos import QoSProfile
    deep = QoSProfile(history=qos.history, depth=depth, reliability=qos.reliability, durability=qos.durability)
    return node.create_subscription(msg_type, topic, lambda m: sink.append((time.monotonic(), m)), deep)


def wait_publishers(node, subs, timeout_s: float = 60.0) -> None:
    for sub in subs:
        ros_helpers.wait_for_publisher_count(sub, 1, timeout_s)


# ------------------------------------------------------------------------------------------------ fluoro_motion
def interpolate_truth(truth: list, t: float) -> np.ndarray:
    """The bag's centerlines at sim time ``t``: linear between the two published around it; after the last one
    held (the simulator publishes again only once they moved by more than 0.05 mm)."""
    times = np.array([s for s, _ in truth])
    k = int(np.searchsorted(times, t, side='right'))
    if k == 0:
        raise AssertionError(f'a frame at {t:.3f} s precedes the first centerlines_truth ({times[0]:.3f} s)')
    if k == len(times):
        return truth[-1][1]
    (t0, p0), (t1, p1) = truth[k - 1], truth[k]
    w = (t - t0) / (t1 - t0)
    return (1.0 - w) * p0 + w * p1


def zeroed_model(path: Path) -> Path:
    """The shipped motion network file with every weight (and buffer) set to zero."""
    import torch

    from fluoro_motion.core.model_io import SHIPPED_MODEL
    obj = torch.load(SHIPPED_MODEL, map_location='cpu', weights_only=True)
    obj['state_dict'] = {k: torch.zeros_like(v) if v.is_floating_point() else v for k, v in obj['state_dict'].items()}
    torch.save(obj, path)
    return path


@pytest.mark.slow
def test_fluoro_motion_replay_shipped_network_meets_the_threshold_zeroed_fails(start_process, ros_node_factory,
                                                                             domain, tmp_path):
    from visualization_msgs.msg import MarkerArray

    from guidewire_common.ros import qos
    from nav_policy.ros.conversions import centerline_points_mm

    zeroed = zeroed_model(tmp_path / 'zeroed.pt')
    common = ['-p', 'use_sim_time:=true', '-p', 'anatomy:=liver', '-p', 'seed:=0', '-p', 'threads:=1']
    shipped = start_node(start_process, domain, 'fluoro_motion_node', *common, name='fluoro_motion_shipped')
    broken = start_node(start_process, domain, 'fluoro_motion_node', *common, '-p', f'model:={zeroed}',
                        '-r', '__node:=fluoro_motion_zeroed', '-r', 'vessels/centerlines:=vessels/centerlines_zeroed',
                        '-r', 'fluoro_motion/diagnostics:=fluoro_motion/diagnostics_zeroed',
                        name='fluoro_motion_zeroed')
    node = ros_node_factory(domain_id=domain)
    got = {'shipped': [], 'zeroed': []}
    subs = [subscribe(node, MarkerArray, 'vessels/centerlines', qos.CENTERLINES, got['shipped']),
            subscribe(node, MarkerArray, 'vessels/centerlines_zeroed', qos.CENTERLINES, got['zeroed'])]
    wait_ready([shipped, broken], {p.name: r'fluoro_motion_node ready' for p in (shipped, broken)})
    wait_publishers(node, subs)
    frames = bag_messages('/fluoro/image')
    play(start_process, domain, FLUORO_IN, node,
         done=lambda: all(len(v) >= len(frames) for v in got.values()), min_subscribers=('2',))
    ros_helpers.stop_processes([shipped, broken])

    tree = liver_tree()
    truth = [(t, centerline_points_mm(m, tree)) for t, m in bag_messages('/vessels/centerlines_truth')]
    frame_stamps = {round(t, 6) for t, _ in frames}
    tre = {}
    for which, msgs in got.items():
        errors = {}
        for _, msg in msgs:
            t = _stamp_s(msg)
            assert round(t, 6) in frame_stamps, f'{which}: centerlines stamped {t} match no frame of the bag'
            errors[round(t, 6)] = float(np.linalg.norm(centerline_points_mm(msg, tree) - interpolate_truth(truth, t),
                                                       axis=1).mean())
        # every frame predicted (the latched topic keeps depth 1: allow one frame overtaken by the next)
        assert len(errors) >= len(frames) - 1, (which, len(errors), len(frames))
        tre[which] = float(np.mean(list(errors.values())))
    displacement = np.mean([np.linalg.norm(interpolate_truth(truth, t) - tree.all_points(), axis=1).mean()
                            for t, _ in frames])
    print(f'motion TRE on the replay: shipped {tre["shipped"]:.3f} mm, zeroed {tre["zeroed"]:.3f} mm, '
          f'displacement {displacement:.3f} mm over {len(frames)} frames')
    assert tre['shipped'] < MOTION_TRE_MM, tre
    assert tre['zeroed'] > MOTION_TRE_MM, tre


# ------------------------------------------------------------------------------------------------ fbg_shape
@pytest.mark.slow
def test_fbg_shape_replay_tip_error_below_half_a_millimetre(start_process, ros_node_factory, domain):
    from nav_msgs.msg import Path as PathMsg

    from guidewire_common.ros import qos
    from nav_policy.ros.conversions import shape_mm

    good = start_node(start_process, domain, 'fbg_shape_node', '--params-file', str(PARAMS), *BAG_FIBRE,
                      name='fbg_shape')
    # a wrong calibration (outer cores assumed at 45 um instead of 35 um): the curvature is scaled by 35/45
    wrong = start_node(start_process, domain, 'fbg_shape_node', '--params-file', str(PARAMS), *BAG_FIBRE,
                       '-r', '__node:=fbg_shape_wrong', '-p', 'core_offset_um:=45.0',
                       '-r', 'guidewire/tip_shape:=guidewire/tip_shape_wrong',
                       '-r', 'fbg_shape/diagnostics:=fbg_shape/diagnostics_wrong', name='fbg_shape_wrong')
    node = ros_node_factory(domain_id=domain)
    got = {'good': [], 'wrong': []}
    subs = [subscribe(node, PathMsg, 'guidewire/tip_shape', qos.TIP_SHAPE, got['good']),
            subscribe(node, PathMsg, 'guidewire/tip_shape_wrong', qos.TIP_SHAPE, got['wrong'])]
    wait_ready([good, wrong], {'fbg_shape': r'fbg_shape_node ready', 'fbg_shape_wrong': r'fbg_shape_node ready'})
    wait_publishers(node, subs)
    samples = bag_messages('/fbg/strain')
    play(start_process, domain, FBG_IN, node, done=lambda: all(len(v) >= len(samples) - 1 for v in got.values()),
         min_subscribers=('2',))
    ros_helpers.stop_processes([good, wrong])

    truth = {round(t, 6): shape_mm(m)[-1] for t, m in bag_messages('/guidewire/shape_truth')}
    errors = {}
    for which, msgs in got.items():
        e = []
        for _, msg in msgs:
            t = round(_stamp_s(msg), 6)
            assert t in truth, f'{which}: a shape stamped {t} matches no step of the bag'
            e.append(float(np.linalg.norm(shape_mm(msg)[-1] - truth[t])))
        errors[which] = np.array(e)
    e = errors['good']
    print(f'FBG tip error on the replay: {len(e)} of {len(samples)} samples, mean {e.mean():.3f} mm, '
          f'p95 {np.percentile(e, 95):.3f} mm, max {e.max():.3f} mm; wrong calibration: max '
          f'{errors["wrong"].max():.3f} mm')
    # the first sample precedes the first pose (it waits for nothing); tip_shape is best effort: nearly every
    # sample is reconstructed and arrives
    assert len(e) >= 0.95 * len(samples), (len(e), len(samples))
    assert e.max() < TIP_ERROR_MM
    assert len(errors['wrong']) >= 0.95 * len(samples) and errors['wrong'].max() > TIP_ERROR_MM


# ------------------------------------------------------------------------------------------------ nav_policy
def replay_commands(start_process, ros_node_factory, domain: int) -> tuple[np.ndarray, np.ndarray, str]:
    """Fresh fluoro_motion_node + fbg_shape_node + nav_policy_node (the liver scenario's parameter file) fed by one
    replay at ``NAV_RATE``: the commands received ([v m/s, w rad/s] each), their receive times (monotonic s) and
    nav_policy_node's log."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    procs = [start_node(start_process, domain, n, '--params-file', str(PARAMS),
                        *(BAG_FIBRE if n == 'fbg_shape_node' else ())) for n in
             ('fluoro_motion_node', 'fbg_shape_node', 'nav_policy_node')]
    node = ros_node_factory(domain_id=domain)
    commands = []
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    sub = node.create_subscription(Float64MultiArray, 'guidewire_controller/commands',
                                   lambda m: commands.append((time.monotonic(), list(m.data))), qos)
    wait_ready(procs, {p.name: rf'{p.name} ready' for p in procs})
    wait_publishers(node, [sub])
    # /joint_states goes to fbg_shape_node and nav_policy_node, every other topic to one node
    play(start_process, domain, NAV_IN, node, settle_s=3.0, rate=NAV_RATE, min_subscribers=('1', '/joint_states=2'))
    nav_log = procs[2].output()
    ros_helpers.stop_processes(procs)
    assert commands, nav_log[-2000:]
    return np.array([c for _, c in commands], float), np.array([t for t, _ in commands]), nav_log


def is_hold(data: np.ndarray) -> np.ndarray:
    """The zero commands nav_policy_node sends while its perception is stale (a control step never commands
    v = 0: the driver advances at 8-20 mm/s or pulls back)."""
    return np.all(data == 0.0, axis=1)


@pytest.mark.slow
def test_nav_policy_replay_commands_at_the_control_rate_in_range_and_repeatable(start_process, ros_node_factory,
                                                                                domain):
    samples = bag_messages('/fbg/strain')
    runs = [replay_commands(start_process, ros_node_factory, d) for d in (domain, ros_helpers.allocate_domain_id())]
    controls = []
    for data, recv, nav_log in runs:
        assert data.ndim == 2 and data.shape[1] == 2, data.shape
        assert np.all(np.isfinite(data))
        assert np.all(np.abs(data[:, 0]) <= MAX_INSERTION_M_S + 1e-12), np.abs(data[:, 0]).max()
        assert np.all(np.abs(data[:, 1]) <= MAX_ROTATION_RAD_S + 1e-9), np.abs(data[:, 1]).max()
        hold = is_hold(data)
        ctrl, t_ctrl = data[~hold], recv[~hold]
        # one control step per reconstructed shape = per FBG sample: 100 Hz of sim time
        wall_hz = (len(t_ctrl) - 1) / (t_ctrl[-1] - t_ctrl[0])
        print(f'replay at x{NAV_RATE:g}: {len(ctrl)} control commands + {hold.sum()} holds for {len(samples)} FBG '
              f'samples; {wall_hz:.1f} Hz wall = {wall_hz / NAV_RATE:.1f} Hz of sim time; '
              f'v {ctrl[:, 0].min() * 1e3:.1f}..{ctrl[:, 0].max() * 1e3:.1f} mm/s, '
              f'|w| <= {np.abs(ctrl[:, 1]).max():.3f} rad/s')
        assert 0.95 * len(samples) <= len(ctrl) <= len(samples)
        assert wall_hz / NAV_RATE == pytest.approx(100.0, rel=0.15)
        assert np.any(ctrl[:, 0] > 0), 'the policy never advanced the wire'
        assert 'episode 0: navigating to T3' in nav_log
        controls.append(ctrl)

    a, b = controls
    identical = len(runs[0][0]) == len(runs[1][0]) and np.array_equal(runs[0][0], runs[1][0])
    assert len(a) == len(b), (len(a), len(b))
    d = np.abs(a - b)
    first = int(np.argmax(np.any(d > 0, axis=1))) if np.any(d > 0) else None
    print(f'determinism: bit-identical {identical}; control streams first differ at step {first}, '
          f'{int(np.any(d > 0, axis=1).sum())} of {len(a)} differ; |dw| median {np.median(d[:, 1]):.4f}, '
          f'p90 {np.percentile(d[:, 1], 90):.4f}, max {d[:, 1].max():.3f} rad/s; '
          f'|dv| max {d[:, 0].max() * 1e3:.2f} mm/s')
    # Not bit-identical (see the module docstring): the policy's rotations agree but for a few steps, the
    # insertion speeds are both the driver's random draws in 8-20 mm/s
    assert np.median(d[:, 1]) <= DET_ROTATION_MEDIAN_RAD_S
    assert np.percentile(d[:, 1], 90) <= DET_ROTATION_P90_RAD_S
    assert d[:, 0].max() <= DET_INSERTION_MAX_M_S
