"""gwnav bag record / play over real DDS: what the recorder writes is what a subscriber received (read back by
rosbags and by mcap + mcap_ros2), playback delivers the same bytes at the recorded timing / --rate, --clock, and a
recorder killed with SIGKILL leaves a bag that is recovered up to its last complete chunk."""
import json
import os
import signal
import sys
import time

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message
from ros_helpers import spin_until
from rosgraph_msgs.msg import Clock

from guidewire_bringup.core.bag_read import open_bag
from guidewire_bringup.ros.bag_bench import BY_TOPIC, STREAMS, make_message, message_type
from guidewire_bringup.ros.bag_qos import subscription_qos

TOPICS = [s.topic for s in STREAMS]
RELIABLE = [t for t in TOPICS if t != '/guidewire/shape_truth']
GWNAV = [sys.executable, '-m', 'guidewire_bringup.cli']
PUBLISHER = [sys.executable, '-m', 'guidewire_bringup.ros.bag_bench', 'publish']


def collect(node, topics):
    """Raw subscriptions on ``node``: topic -> list of (monotonic receive time, bytes)."""
    got = {t: [] for t in topics}
    for t in topics:
        node.create_subscription(message_type(t), t, lambda d, t=t: got[t].append((time.monotonic(), d)),
                                 subscription_qos([BY_TOPIC[t].qos], 1000), raw=True)
    return got


def published_counts(proc):
    return json.loads(proc.output().strip().splitlines()[-1])['published']


def assert_decodes_to_stream(topic, blobs):
    """Message i of the bag decodes to message i of the test stream (the bytes are the publisher's; compared after
    one CDR round trip of the expected message, which rounds its float32 fields as the wire does)."""
    cls = message_type(topic)
    for k, data in enumerate(blobs):
        expected = deserialize_message(serialize_message(make_message(topic, k)), cls)
        assert deserialize_message(data, cls) == expected, (topic, k)


@pytest.mark.slow
def test_record_read_back_and_play(start_process, ros_node, tmp_path):
    bag_dir = tmp_path / 'bag'
    rec = start_process([*GWNAV, 'bag', 'record', '--out', str(bag_dir), '--topics', *TOPICS, '--json'],
                        name='recorder')
    got = collect(ros_node, TOPICS)
    pub = start_process([*PUBLISHER, '--images', '20', '--wait-subscribers', '20', '--min-subscribers', '2'],
                        name='publisher')
    rec.wait_for_output('recording', 20)
    spin_until(lambda: not pub.alive, 30, ros_node, 'the publisher to finish')
    sent = published_counts(pub)
    assert sent['/fluoro/image'] == 20
    spin_until(lambda: all(len(got[t]) == sent[t] for t in RELIABLE), 10, ros_node, 'every reliable message')
    assert rec.stop() == 0
    summary = json.loads(rec.output().strip().splitlines()[-1])
    assert summary['stop_reason'] == 'interrupted'

    with open_bag(bag_dir) as bag:
        assert not bag.truncated
        in_bag = {t: [d for _, _, d in bag.messages([t])] for t in TOPICS}
        stamps = [s for _, s, _ in bag.messages()]
        assert bag.topics['/guidewire/shape_truth'].qos_profiles[0].reliability.name == 'BEST_EFFORT'
        assert bag.topics['/vessels/centerlines_truth'].qos_profiles[0].durability.name == 'TRANSIENT_LOCAL'
    assert stamps == sorted(stamps) and abs(stamps[0] * 1e-9 - time.time()) < 120   # receive time, wall clock
    for t in RELIABLE:
        assert in_bag[t] == [d for _, d in got[t]], t            # bit-identical to what a subscriber got
        assert_decodes_to_stream(t, in_bag[t])
    assert len(in_bag['/guidewire/shape_truth']) >= 0.9 * sent['/guidewire/shape_truth']
    with open(next(bag_dir.glob('*.mcap')), 'rb') as f:          # the independent reader and decoder
        by_mcap = {}
        for _, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages(log_time_order=True):
            by_mcap.setdefault(channel.topic, []).append((message.data, decoded))
    for t in TOPICS:
        assert [d for d, _ in by_mcap[t]] == in_bag[t], t
    assert bytes(by_mcap['/fluoro/image'][7][1].data) == bytes(make_message('/fluoro/image', 7).data)

    # play at 2x into fresh subscribers: every reliable message, identical bytes, timing / 2. The player waits
    # for its side of the match; the delay lets the subscribers' side complete (publisher after subscriber: up to
    # ~2.3 s, ../shared/FACTS.md), or the first messages arrive in one burst of retransmissions
    got = collect(ros_node, RELIABLE)
    player = start_process([*GWNAV, 'bag', 'play', str(bag_dir), '--rate', '2', '--topics', *RELIABLE,
                            '--wait-for-subscribers', '--delay', '3', '--json'], name='player')
    spin_until(lambda: not player.alive and all(len(got[t]) == len(in_bag[t]) for t in RELIABLE), 30, ros_node,
               'every played message')
    assert player.returncode == 0
    played = json.loads(player.output().strip().splitlines()[-1])
    assert played['messages'] == sum(len(in_bag[t]) for t in RELIABLE) and played['clock_source'] == 'none'
    for t in RELIABLE:
        assert [d for _, d in got[t]] == in_bag[t], t
    with open_bag(bag_dir) as bag:
        image_stamps = [s for _, s, _ in bag.messages(['/fluoro/image'])]
    bag_span = (image_stamps[-1] - image_stamps[0]) * 1e-9
    arrival_span = got['/fluoro/image'][-1][0] - got['/fluoro/image'][0][0]
    assert arrival_span == pytest.approx(bag_span / 2, rel=0.1, abs=0.03)

    # --min-subscribers: one subscriber fewer than asked for is a one-line error at the deadline, nothing played
    n_subs = ros_node.count_subscribers('/fluoro/image')
    player = start_process([*GWNAV, 'bag', 'play', str(bag_dir), '--topics', '/fluoro/image', '--wait-for-subscribers',
                            '--min-subscribers', '1', f'/fluoro/image={n_subs + 1}', '--wait-timeout', '5'],
                           name='waiting-player')
    n_before = len(got['/fluoro/image'])
    spin_until(lambda: not player.alive, 30, ros_node, 'the player to give up')
    assert player.returncode == 1
    assert f'too few subscribers on /fluoro/image ({n_subs} of {n_subs + 1}) within 5 s' in player.output()
    assert len(got['/fluoro/image']) == n_before

    # --clock without the bag's /clock: generated from the bag's stamps at 100 Hz of wall time
    clocks = []
    ros_node.create_subscription(Clock, '/clock', clocks.append, 100)
    got = collect(ros_node, ['/fluoro/image'])
    player = start_process([*GWNAV, 'bag', 'play', str(bag_dir), '--rate', '4', '--topics', '/fluoro/image',
                            '--clock', '--wait-for-subscribers', '--json'], name='clock-player')
    spin_until(lambda: not player.alive and len(got['/fluoro/image']) == 20, 30, ros_node, 'the images')
    assert json.loads(player.output().strip().splitlines()[-1])['clock_source'] == 'generated'
    ns = [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks]
    assert ns == sorted(ns) and image_stamps[0] <= ns[0] and ns[-1] <= image_stamps[-1]
    assert len(ns) >= 0.5 * 100 * bag_span / 4


@pytest.mark.slow
def test_sigkilled_recorder_leaves_a_recoverable_bag(start_process, ros_node, tmp_path):
    bag_dir = tmp_path / 'killed'
    rec = start_process([*GWNAV, 'bag', 'record', '--out', str(bag_dir), '--topics', *RELIABLE,
                         '--flush-interval', '0.2'], name='recorder')
    start_process([*PUBLISHER, '--duration', '30', '--wait-subscribers', '20', '--topics', *RELIABLE],
                  name='publisher')
    rec.wait_for_output('recording', 20)

    def mcap_bytes():
        files = list(bag_dir.glob('*.mcap'))
        return files[0].stat().st_size if files else 0
    spin_until(lambda: mcap_bytes() > 2_000_000, 20, None, '2 MB in the recorder file')
    os.killpg(rec.pid, signal.SIGKILL)
    rec.wait(10)
    assert not (bag_dir / 'metadata.yaml').exists()

    info = json.loads(_gwnav('bag', 'info', str(bag_dir), '--json').stdout)
    assert info['truncated'] is True and info['topics']['/fluoro/image']['count'] >= 10
    play = _gwnav('bag', 'play', str(bag_dir))
    err = [ln for ln in play.stderr.splitlines() if not ln.startswith('gwnav: warning')]
    assert play.returncode == 2 and len(err) == 1 and 'truncated' in err[0]
    repaired = tmp_path / 'repaired'
    out = _gwnav('bag', 'repair', str(bag_dir), '--out', str(repaired), '--json')
    assert out.returncode == 0, out.stderr
    with open_bag(repaired) as bag:
        assert not bag.truncated and bag.message_count == info['message_count']
        for t in RELIABLE:
            assert_decodes_to_stream(t, [d for _, _, d in bag.messages([t])])   # a gap-free prefix per topic


def _gwnav(*args):
    import subprocess
    return subprocess.run([*GWNAV, *args], capture_output=True, text=True, timeout=60)


@pytest.mark.ros
def test_record_unknown_topic_is_exit_2_and_leaves_nothing(tmp_path):
    out = _gwnav('bag', 'record', '--out', str(tmp_path / 'b'), '--topics', '/no/such/topic',
                 '--discovery-timeout', '1')
    err = [ln for ln in out.stderr.splitlines() if not ln.startswith('gwnav: warning')]
    assert out.returncode == 2 and len(err) == 1 and '/no/such/topic' in err[0]
    assert not (tmp_path / 'b').exists()
    (tmp_path / 'exists').mkdir()
    out = _gwnav('bag', 'record', '--out', str(tmp_path / 'exists'), '--all')
    assert out.returncode == 2 and 'exists already' in out.stderr


@pytest.mark.slow
def test_duration_max_mb_loop_and_sigterm(start_process, ros_node, tmp_path):
    pub = start_process([*PUBLISHER, '--duration', '60', '--topics', '/fluoro/image', '/clock'], name='publisher')
    pub.wait_for_output('publishing', 20)
    by_size = _gwnav('bag', 'record', '--out', str(tmp_path / 'size'), '--topics', '/fluoro/image', '--max-mb', '1',
                     '--json')
    assert by_size.returncode == 0, by_size.stderr
    result = json.loads(by_size.stdout)
    assert result['stop_reason'].startswith('--max-mb') and 1e6 <= result['file_bytes'] < 1.5e6
    by_time = _gwnav('bag', 'record', '--out', str(tmp_path / 'time'), '--topics', '/clock', '--duration', '1.5',
                     '--json')
    assert json.loads(by_time.stdout)['stop_reason'].startswith('--duration')
    with open_bag(tmp_path / 'time') as bag:
        span = bag.duration_ns * 1e-9      # the first samples arrive once the subscription has matched
        assert not bag.truncated and 0.5 < span <= 1.6
        assert bag.topics['/clock'].count == pytest.approx(100 * span, rel=0.15)
    # a bag with its own /clock: --clock plays that one, no second clock
    played = _gwnav('bag', 'play', str(tmp_path / 'time'), '--clock', '--rate', '20', '--json')
    assert json.loads(played.stdout)['clock_source'] == 'bag'
    rec = start_process([*GWNAV, 'bag', 'record', '--out', str(tmp_path / 'term'), '--all'], name='recorder')
    rec.wait_for_output('recording', 20)
    os.killpg(rec.pid, signal.SIGTERM)
    assert rec.wait(20) == 0
    with open_bag(tmp_path / 'term') as bag:
        assert not bag.truncated and {'/fluoro/image', '/clock'} <= set(bag.topics)
    pub.stop()                                  # from here on only the player publishes /clock
    clocks = []
    ros_node.create_subscription(Clock, '/clock', clocks.append, 100)
    looping = start_process([*GWNAV, 'bag', 'play', str(tmp_path / 'time'), '--loop', '--rate', '10', '--json'],
                            name='loop-player')
    n = len(list(open_bag(tmp_path / 'time').messages()))
    spin_until(lambda: len(clocks) > 1.5 * n, 30, ros_node, 'more /clock messages than the bag holds')
    assert looping.stop() == 0
    assert json.loads(looping.output().strip().splitlines()[-1])['loops'] >= 2
