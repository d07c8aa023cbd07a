"""fbg_shape_node with ``lumen_constraint``: it takes the vessels from ``vessels/centerlines`` (bad markers are
dropped with a warning, the last good vessels kept), keeps the sparse array's reconstruction inside them and
counts the samples it moved; without the parameter it does not subscribe. In-process node (its callbacks
called with messages built as the simulator node builds them)."""
import numpy as np
import pytest
from rclpy.parameter import Parameter

from guidewire_common.ros import conversions as conv
from guidewire_common.ros import fbg_msgs


def _state():
    """A heart wire ~40 mm in (oracle run), its strain sample on the fbg-array preset, its moved vessels."""
    from guidewire_sim.core.harness.oracle import OracleController
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene
    from guidewire_sim.core.sensors.models import ShapeSensor, sensor_config
    scene = build_scene('heart', moving=False, seed=0)
    sim = Simulator(scene.motion, scene.wire)
    sim.reset(initial_rotation_rad=0.3)
    target = scene.tree.targets[0].name
    oracle = OracleController(target, dt_s=sim.config.dt_s)
    for _ in range(400):
        res = sim.step(*oracle.command(sim, sim.tree))
        if res.state.insertion_mm > 40.0 and res.converged:
            break
    sensor = ShapeSensor(sensor_config('fbg-array'), scene.wire, 0)
    return sim, res.state, sensor.measure(res.state)


def _messages(t_s, state, sample):
    frame = sample.reference_frame
    exit_arc = sample.tip_arc_length_mm - state.insertion_mm
    exit_mm = sample.reference_position_mm + (exit_arc - sample.reference_arc_length_mm) * frame[:, 2]
    joints = conv.joint_state(t_s, state.insertion_mm, state.rotation_rad, (0.0, 0.0), 0.0, 0.0)
    return (fbg_msgs.strain_cloud(t_s, sample.tip_distance_mm, sample.wavelength_shift_pm),
            fbg_msgs.introducer_pose(t_s, exit_mm, frame), joints)


def _node(ros_context, lumen: bool):
    from fbg_shape.ros.fbg_shape_node import FbgShapeNode
    return FbgShapeNode(context=ros_context, parameter_overrides=[
        Parameter('sensor', value='fbg-array'), Parameter('reconstruction', value='mechanics'),
        Parameter('lumen_constraint', value=lumen)])


@pytest.mark.ros
def test_lumen_from_centerlines_moves_a_wire_outside_them_and_drops_bad_markers(ros_context):
    sim, state, sample = _state()
    strain, pose, joints = _messages(1.0, state, sample)
    published = {}
    nodes = {k: _node(ros_context, k == 'lumen') for k in ('free', 'lumen')}
    try:
        for name, node in nodes.items():
            node.pub_shape.publish = lambda data, name=name: published.setdefault(name, []).append(data)
        topics = {k: {s.topic_name for s in n.subscriptions} for k, n in nodes.items()}
        assert '/vessels/centerlines' in topics['lumen'] and '/vessels/centerlines' not in topics['free']
        node = nodes['lumen']
        # the vessels 1.2 mm to the side: the wire (inside the true ones) now pokes through their wall
        branches = sim.vessels_now().branches
        shifted = [type('B', (), {'id': b.id, 'points': b.points + [1.2, 0.0, 0.0], 'radius': b.radius})()
                   for b in branches]
        node._on_centerlines(conv.centerline_markers(1.0, shifted))
        assert node.lumen is not None
        good = node.lumen
        bad = conv.centerline_markers(1.0, shifted)
        bad.markers[0].points[1].x = float('nan')
        node._on_centerlines(bad)
        assert node.dropped == 1 and node.lumen is good      # the last good vessels are kept
        for n in nodes.values():
            n._on_pose(pose)
            n._on_joints(joints)
            n._on_strain(strain)
        assert len(published['free']) == len(published['lumen']) == 1
        assert node.lumen_refined == 1 and nodes['free'].lumen_refined == 0
        free = conv.decode_shape_path(published['free'][0]).positions_m / conv.MM
        moved = conv.decode_shape_path(published['lumen'][0]).positions_m / conv.MM
        inside = good.signed_distance(moved)[0].max()
        assert good.signed_distance(free)[0].max() > inside + 0.2, (good.signed_distance(free)[0].max(), inside)
        # the same introducer pose: the insertion point moves only by what the refined moment bends the 6 mm
        # between the (deeper) reference and it
        assert np.linalg.norm(free[0] - moved[0]) < 0.05
    finally:
        for n in nodes.values():
            n.destroy_node()
