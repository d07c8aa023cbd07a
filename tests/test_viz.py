"""gwnav viz: the conversions to Foxglove messages, the shipped layout, and the live server seen by a WebSocket
client (subprotocol foxglove.websocket.v1): channels advertised, an image and an episode status received."""
import asyncio
import json
import socket
import struct
import sys
import time

import pytest
import websockets

from guidewire_bringup.ros.bag_bench import make_message
from guidewire_bringup.ros.viz_bridge import (
    CENTERLINE_TOPICS,
    EPISODE_TOPIC,
    IMAGE_TOPIC,
    SHAPE_TOPICS,
    TARGET_TOPIC,
    episode_json,
    image_message,
    markers_update,
    path_update,
    target_update,
)
from guidewire_bringup.viz_cli import layout_path
from guidewire_common.ros import qos as graph_qos
from guidewire_common.ros.conversions import episode_status, point_stamped

GWNAV = [sys.executable, '-m', 'guidewire_bringup.cli']
PUBLISHER = [sys.executable, '-m', 'guidewire_bringup.ros.bag_bench', 'publish']
# foxglove-sdk 0.30 accepts only 'foxglove.sdk.v1' (measured: a client offering just 'foxglove.websocket.v1' is
# dropped, "handshake failed"); its framing is that of foxglove.websocket.v1. Foxglove offers both.
SUBPROTOCOLS = ['foxglove.websocket.v1', 'foxglove.sdk.v1']
BRIDGED = (IMAGE_TOPIC, *SHAPE_TOPICS, *CENTERLINE_TOPICS, TARGET_TOPIC, EPISODE_TOPIC)


@pytest.mark.unit
def test_conversions_keep_geometry_and_status():
    assert len(image_message(make_message('/fluoro/image', 1)).encode()) > 256 * 256 * 2
    # the SDK's messages have no getters: their repr shows the fields
    shape = repr(path_update(make_message('/guidewire/shape_truth', 3), SHAPE_TOPICS[1]))
    assert shape.count('Point3 {') == 40 and 'Point3 { x: 0.039, y: 0.0003' in shape
    assert 'frame_id: "patient"' in shape and f'id: "{SHAPE_TOPICS[1]}"' in shape
    lines = repr(markers_update(make_message('/vessels/centerlines_truth', 0), CENTERLINE_TOPICS[1]))
    assert lines.count('LinePrimitive {') == 8 and lines.count('Point3 {') == 8 * 30 and 'thickness: 0.004' in lines
    target = repr(target_update(point_stamped(1.0, [10.0, 20.0, 30.0])))
    assert 'SpherePrimitive' in target and 'x: 0.01, y: 0.02, z: 0.03' in target
    status = episode_json(episode_status(2.5, 4, 'T3', 'success', reason='reached'))
    assert status['episode'] == '4' and status['target'] == 'T3' and status['outcome'] == 'success'
    assert status['stamp_s'] == pytest.approx(2.5)


@pytest.mark.unit
def test_layout_has_image_3d_and_status_panels_on_the_bridged_topics():
    layout = json.load(open(layout_path()))
    panels = layout['configById']
    assert panels['Image!fluoro']['imageMode']['imageTopic'] == IMAGE_TOPIC
    three_d = panels['3D!patient']
    assert three_d['followTf'] == 'patient'
    assert set(three_d['topics']) == {*SHAPE_TOPICS, *CENTERLINE_TOPICS, TARGET_TOPIC}
    assert panels['RawMessages!episode']['topicPath'] == EPISODE_TOPIC
    text = json.dumps(layout['layout'])
    assert all(pid in text for pid in panels)        # every configured panel is placed


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


async def _subscribe_and_receive(port: int, topics: list[str], publish, timeout_s: float):
    """Connect, collect the advertised channels, subscribe to ``topics``; call ``publish()`` while waiting;
    return (channels by topic, {topic: first payload})."""
    async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol == 'foxglove.sdk.v1'
        channels = {}
        deadline = time.monotonic() + timeout_s
        while not all(t in channels for t in BRIDGED):
            msg = json.loads(await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic())))
            if msg['op'] == 'advertise':
                channels.update({c['topic']: c for c in msg['channels']})
        sub_ids = {i + 1: t for i, t in enumerate(topics)}
        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': i, 'channelId': channels[t]['id']} for i, t in sub_ids.items()]}))
        received = {}
        while len(received) < len(topics):
            publish()
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.2)
            except asyncio.TimeoutError:
                if time.monotonic() > deadline:
                    raise
                continue
            if isinstance(frame, bytes) and frame[0] == 0x01:
                sub_id, _log_time = struct.unpack_from('<IQ', frame, 1)
                received.setdefault(sub_ids[sub_id], frame[13:])
        return channels, received


@pytest.mark.slow
def test_server_advertises_channels_and_forwards_image_and_status(start_process, ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    port = free_port()
    viz = start_process([*GWNAV, 'viz', '--port', str(port)], name='viz')
    viz.wait_for_output('Foxglove WebSocket server on', 30)
    start_process([*PUBLISHER, '--duration', '60', '--topics', '/fluoro/image'], name='publisher')
    episode_pub = ros_node.create_publisher(DiagnosticArray, EPISODE_TOPIC, graph_qos.EPISODE)
    sent = []

    def publish():
        if not sent or time.monotonic() - sent[-1] > 0.5:
            episode_pub.publish(episode_status(1.0, 7, 'T2', 'running'))
            sent.append(time.monotonic())
    channels, received = asyncio.run(_subscribe_and_receive(port, [IMAGE_TOPIC, EPISODE_TOPIC], publish, 30))
    assert channels[IMAGE_TOPIC]['schemaName'] == 'foxglove.RawImage'
    assert channels[SHAPE_TOPICS[0]]['schemaName'] == 'foxglove.SceneUpdate'
    assert channels[EPISODE_TOPIC]['encoding'] == 'json'
    assert len(received[IMAGE_TOPIC]) > 256 * 256 * 2               # the frame's pixels travel
    status = json.loads(received[EPISODE_TOPIC])
    assert status['episode'] == '7' and status['outcome'] == 'running' and status['target'] == 'T2'
