"""fluoro_motion_node over real DDS. With a biplane network (issue 40): frames of two C-arms with the same stamp go
to the biplane network together; when the second C-arm stops, the node falls back to its single-view network.
A matched C-arm that sends nothing is reported (issue 39: a restarted node that DDS matched but never served)."""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from ros_helpers import spin_until, wait_for_subscription_count

pytestmark = [pytest.mark.ros]

NODE_START_TIMEOUT_S = 120.0


def _tiny_models(tmp_path):
    """A 64 x 64 single-view (lateral) and a biplane (lateral + frontal) network, untrained, as model files."""
    from fluoro_motion.core.dataset import MOTION_VIEW, DatasetConfig, roi_grid
    from fluoro_motion.core.field_sampling import VoxelGrid
    from fluoro_motion.core.model_io import save_model
    from fluoro_motion.core.network import MotionNet, MotionNetConfig
    from guidewire_sim.core.imaging.carm import CArm
    frontal = dataclasses.replace(MOTION_VIEW, lao_deg=0.0)
    lateral_carm, frontal_carm = CArm(MOTION_VIEW.binned(4)), CArm(frontal.binned(4))
    grid = VoxelGrid.from_dict(roi_grid().to_dict())
    net = MotionNetConfig(image_hw=(64, 64), encoder_width=0.125, decoder_width=0.5)
    data = DatasetConfig(image_binning=4)
    single = save_model(tmp_path / 'single.pt', MotionNet(net, lateral_carm.P, grid).eval(),
                        {'dataset': {'config': data.to_dict()}})
    bi = save_model(tmp_path / 'bi.pt', MotionNet(dataclasses.replace(net, views=2), lateral_carm.P, grid,
                                                  frontal_carm.P).eval(),
                    {'dataset': {'config': dataclasses.replace(data, carm_b=frontal).to_dict()}})
    return single, bi, lateral_carm, frontal_carm


def test_frames_of_two_carms_go_to_the_biplane_network_and_one_view_when_the_second_stops(start_process, ros_node,
                                                                                        tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from visualization_msgs.msg import MarkerArray

    from guidewire_common.ros import fluoro_msgs, qos
    single, bi, lateral, frontal = _tiny_models(tmp_path)
    proc = start_process(['fluoro_motion_node', '--ros-args', '-p', f'model:={single}', '-p', f'model_biplane:={bi}',
                          '-p', 'biplane_timeout:=0.3'], name='fluoro_motion_node')
    diag, lines = [], []
    ros_node.create_subscription(DiagnosticArray, 'fluoro_motion/diagnostics', diag.append, qos.DIAGNOSTICS)
    ros_node.create_subscription(MarkerArray, 'vessels/centerlines', lines.append, qos.CENTERLINES)
    pubs = {}
    for prefix in ('fluoro', 'fluoro_b'):
        pubs[prefix] = (ros_node.create_publisher(fluoro_msgs.Image, f'{prefix}/image', qos.FLUORO),
                        ros_node.create_publisher(fluoro_msgs.CameraInfo, f'{prefix}/camera_info', qos.FLUORO),
                        ros_node.create_publisher(fluoro_msgs.TransformStamped, f'{prefix}/extrinsics', qos.FLUORO))
    for p in pubs['fluoro'] + pubs['fluoro_b']:
        wait_for_subscription_count(p, 1, timeout_s=NODE_START_TIMEOUT_S)
    rng = np.random.default_rng(0)
    t = [0.0]

    def send(prefix, carm, t_s):
        image, info, extr = pubs[prefix]
        info.publish(fluoro_msgs.camera_info_msg(t_s, carm.K, 64, 64))
        extr.publish(fluoro_msgs.extrinsics_msg(t_s, carm.source_mm, carm.camera_axes))
        image.publish(fluoro_msgs.image_msg(t_s, rng.random((64, 64)).astype(np.float32)))

    def tick(both: bool, b_first: bool = False):
        t[0] += 1 / 15
        order = [('fluoro', lateral), ('fluoro_b', frontal)]
        if b_first:
            order.reverse()
        for prefix, carm in order:
            if both or prefix == 'fluoro':
                send(prefix, carm, t[0])
        return False

    def views():
        return [kv.value for m in diag for s in m.status for kv in s.values if kv.key == 'views']
    # both C-arms (the second C-arm's frame before or after the first's): the biplane network
    spin_until(lambda: tick(True, b_first=len(views()) % 2 == 1) or views().count('2') >= 6, timeout_s=60,
               node=ros_node, what='biplane predictions')
    assert lines, 'no centerlines published'
    # the second C-arm stops: after biplane_timeout the first view alone
    k = len(views())
    spin_until(lambda: tick(False) or views()[k:].count('1') >= 3, timeout_s=30, node=ros_node,
               what='single-view predictions after the second C-arm stopped')
    tail = views()[k:]
    assert '1' in tail and tail[-1] == '1'
    # and back
    k = len(views())
    spin_until(lambda: tick(True) or views()[k:].count('2') >= 3, timeout_s=30, node=ros_node,
               what='biplane again')
    assert proc.alive


def test_a_matched_carm_that_sends_nothing_is_reported_and_its_return_noted(start_process, ros_node, tmp_path):
    from guidewire_common.ros import fluoro_msgs, qos
    single, _, lateral, _ = _tiny_models(tmp_path)
    proc = start_process(['fluoro_motion_node', '--ros-args', '-p', f'model:={single}', '-p', 'silence_warn:=1.0'],
                         name='fluoro_motion_node')
    image = ros_node.create_publisher(fluoro_msgs.Image, 'fluoro/image', qos.FLUORO)
    info = ros_node.create_publisher(fluoro_msgs.CameraInfo, 'fluoro/camera_info', qos.FLUORO)
    extr = ros_node.create_publisher(fluoro_msgs.TransformStamped, 'fluoro/extrinsics', qos.FLUORO)
    for p in (image, info, extr):
        wait_for_subscription_count(p, 1, timeout_s=NODE_START_TIMEOUT_S)
    # matched, nothing sent yet: an info line (a graph's start looks like this while the clock is not up)
    proc.wait_for_output(r'INFO.*fluoro/image: nothing for \d+\.\d s \(since the start\) although 1 publisher',
                         timeout_s=20)
    rng = np.random.default_rng(0)
    sent = [0]

    def send():
        t_s = (sent[0] + 1) / 15
        info.publish(fluoro_msgs.camera_info_msg(t_s, lateral.K, 64, 64))
        extr.publish(fluoro_msgs.extrinsics_msg(t_s, lateral.source_mm, lateral.camera_axes))
        image.publish(fluoro_msgs.image_msg(t_s, rng.random((64, 64)).astype(np.float32)))
        sent[0] += 1
        return False
    spin_until(lambda: send() or 'fluoro/image: messages again after' in proc.output(), timeout_s=30,
               node=ros_node, what='the note that frames returned')
    # frames, then silence from a C-arm that stays matched: a warning naming the frames received before it
    proc.wait_for_output(r'WARN.*fluoro/image: nothing for \d+\.\d s \(after \d+ received\) although 1 '
                         r'publisher\(s\) are matched', timeout_s=20)
    assert proc.alive
    proc.stop()
    assert re.search(r'frames predicted \(0 from two views, 0 unpaired\) of \d+ on fluoro/image', proc.output())
