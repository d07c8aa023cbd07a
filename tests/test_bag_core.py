"""The ROS-free bag core: write, read back with rosbags and with the independent mcap + mcap_ros2 readers,
recover truncated files, repair, and the CLI's error contract (no DDS here)."""
import functools
import json

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message

from guidewire_bringup import cli
from guidewire_bringup.core.bag_info import repair_bag, summarize
from guidewire_bringup.core.bag_read import mcap_is_complete, open_bag
from guidewire_bringup.core.bag_write import BagError, BagWriter, WriterConfig, jazzy_typestore, qos_profile
from guidewire_bringup.ros.bag_bench import BY_TOPIC, make_message

TOPICS = ['/fluoro/image', '/joint_states', '/guidewire/shape_truth', '/vessels/centerlines_truth', '/clock']
COUNTS = {'/fluoro/image': 12, '/joint_states': 60, '/guidewire/shape_truth': 20, '/vessels/centerlines_truth': 2,
          '/clock': 60}
QOS = {'/guidewire/shape_truth': qos_profile(reliable=False, depth=5),
       '/vessels/centerlines_truth': qos_profile(transient_local=True, depth=1)}


@functools.lru_cache(maxsize=1)
def _serialized():
    """Serialized once: rclpy leaves CDR padding bytes uninitialised, so two serializations of one message
    can differ in their padding (measured); a bag must return the very bytes it was given."""
    out = []
    for topic, n in COUNTS.items():
        for k in range(n):
            stamp = 1_000_000_000 + int(round(k / BY_TOPIC[topic].rate_hz * 1e9))
            out.append((topic, stamp, serialize_message(make_message(topic, k))))
    return tuple(sorted(out, key=by_time))


def expected_messages():
    """(topic, stamp_ns, bytes) of the test streams, stamps 1 s + k / rate, sorted by stamp."""
    return list(_serialized())


def by_time(message):
    """Time order; ties (same stamp on two topics) by topic name: their order is no contract."""
    return message[1], message[0]


def write_bag(path, messages, config=WriterConfig()):
    with BagWriter(path, config) as w:
        for topic in TOPICS:
            w.add_topic(topic, BY_TOPIC[topic].msgtype, [QOS.get(topic, qos_profile())])
        for topic, stamp, data in messages:
            w.write(topic, stamp, data)
    return path


@pytest.fixture(scope='module')
def bag_dir(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp('bags') / 'ref', expected_messages())


@pytest.mark.unit
def test_metadata_is_rosbag2_v9_mcap_with_offered_qos(bag_dir):
    info = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {n: t['message_count'] for n, t in topics.items()} == COUNTS
    shape = topics['/guidewire/shape_truth']['topic_metadata']
    assert shape['offered_qos_profiles'][0]['reliability'] == 'best_effort'
    assert shape['type_description_hash'] == jazzy_typestore().hash_rihs01('nav_msgs/msg/Path')
    latched = topics['/vessels/centerlines_truth']['topic_metadata']['offered_qos_profiles'][0]
    assert latched['durability'] == 'transient_local' and latched['depth'] == 1


@pytest.mark.unit
def test_read_back_bit_identical_with_rosbags(bag_dir):
    with open_bag(bag_dir) as bag:
        assert not bag.truncated and bag.storage == 'mcap'
        got = list(bag.messages())
        assert [m[1] for m in got] == sorted(m[1] for m in got)
        assert sorted(got, key=by_time) == expected_messages()
        store = jazzy_typestore()                   # rosbags' own CDR decoder takes every message too
        for topic, _, data in got:
            decoded = store.deserialize_cdr(data, BY_TOPIC[topic].msgtype)
            if topic == '/fluoro/image':
                assert decoded.encoding == 'mono16' and decoded.data.nbytes == 256 * 256 * 2
        assert [m[0] for m in bag.messages(['fluoro/image'])] == ['/fluoro/image'] * COUNTS['/fluoro/image']


@pytest.mark.unit
def test_read_back_with_independent_mcap_ros2_decoder(bag_dir):
    expected = {}
    for topic, stamp, data in expected_messages():
        expected.setdefault(topic, []).append((stamp, data))
    got = {}
    with open(next(bag_dir.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            got.setdefault(channel.topic, []).append((message.log_time, message.data, decoded, schema.name))
    assert set(got) == set(expected)
    for topic, items in got.items():
        assert [(t, d) for t, d, _, _ in items] == expected[topic]
        assert items[0][3] == BY_TOPIC[topic].msgtype
    image = got['/fluoro/image'][3][2]
    assert bytes(image.data) == bytes(make_message('/fluoro/image', 3).data) and image.encoding == 'mono16'
    assert list(got['/joint_states'][5][2].position) == list(make_message('/joint_states', 5).position)
    assert len(got['/vessels/centerlines_truth'][1][2].markers) == 8


@pytest.mark.unit
def test_truncated_files_recover_a_prefix_of_complete_chunks(tmp_path):
    messages = expected_messages()
    src = write_bag(tmp_path / 'full', messages, WriterConfig(chunk_bytes=64 * 1024))
    data = next(src.glob('*.mcap')).read_bytes()
    recovered_counts = []
    for fraction in (0.15, 0.4, 0.7, 0.97):
        cut = tmp_path / f'cut{fraction}'
        cut.mkdir()
        (cut / 'cut.mcap').write_bytes(data[:int(len(data) * fraction)])   # no metadata.yaml: killed recorder
        assert not mcap_is_complete(cut / 'cut.mcap')
        with open_bag(cut) as bag:
            assert bag.truncated
            got = list(bag.messages())
            assert summarize(bag)['truncated'] is True and bag.message_count == len(got)
        assert 0 < len(got) < len(messages)
        assert sorted(got, key=by_time) == messages[:len(got)]   # a prefix, bytes identical
        recovered_counts.append(len(got))
    assert recovered_counts == sorted(recovered_counts) and len(set(recovered_counts)) == 4


@pytest.mark.unit
def test_repair_writes_a_complete_bag(tmp_path):
    messages = expected_messages()
    src = write_bag(tmp_path / 'full', messages, WriterConfig(chunk_bytes=64 * 1024))
    data = next(src.glob('*.mcap')).read_bytes()
    cut = tmp_path / 'cut'
    cut.mkdir()
    (cut / 'cut.mcap').write_bytes(data[:len(data) // 2])
    summary = repair_bag(cut, tmp_path / 'repaired')
    assert summary['truncated'] is False and 0 < summary['message_count'] < len(messages)
    with open_bag(tmp_path / 'repaired') as bag:
        assert sorted(bag.messages(), key=by_time) == messages[:summary['message_count']]
        assert bag.topics['/guidewire/shape_truth'].qos_profiles == (QOS['/guidewire/shape_truth'],)


@pytest.mark.unit
def test_writer_refuses_existing_dir_and_aborts_cleanly(tmp_path):
    (tmp_path / 'exists').mkdir()
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'exists')
    with pytest.raises(BagError, match='unknown message type'):
        with BagWriter(tmp_path / 'b') as w:
            w.add_topic('/x', 'nope_msgs/msg/Nope')
    assert not (tmp_path / 'b').exists()


@pytest.mark.unit
def test_open_bag_errors(tmp_path):
    with pytest.raises(BagError, match='no such bag directory'):
        open_bag(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='not a bag'):
        open_bag(tmp_path / 'empty')
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'junk.mcap').write_bytes(b'not an mcap file at all, no magic here')
    with pytest.raises(BagError, match='bad magic'):
        open_bag(tmp_path / 'junk')


@pytest.fixture
def gwnav(monkeypatch, capsys):
    """``gwnav ARGS`` in this process with only the ``bag`` group (the other groups' imports cost seconds):
    returns (exit code, stdout, stderr lines)."""
    bag_group = [ep for ep in cli.discover_groups() if ep.name == 'bag']
    monkeypatch.setattr(cli, 'discover_groups', lambda: bag_group)

    def run(*args):
        try:
            code = cli.main(list(args))
        except SystemExit as exc:
            code = exc.code
        out = capsys.readouterr()
        return code, out.out, out.err.splitlines()
    return run


def one_line_error(result):
    code, _, err = result
    return code == 2 and len(err) == 1 and err[0].startswith('gwnav: error: ')


@pytest.mark.unit
def test_cli_info_json_and_errors(bag_dir, tmp_path, gwnav):
    code, out, err = gwnav('bag', 'info', str(bag_dir), '--json')
    assert code == 0, err
    info = json.loads(out)
    assert info['message_count'] == sum(COUNTS.values()) and info['truncated'] is False
    assert info['topics']['/fluoro/image']['type'] == 'sensor_msgs/msg/Image'
    assert abs(info['duration_s'] - max((n - 1) / BY_TOPIC[t].rate_hz for t, n in COUNTS.items())) < 1e-6
    assert one_line_error(gwnav('bag', 'info', str(tmp_path / 'nope')))
    cut = tmp_path / 'cut'
    cut.mkdir()
    (cut / 'cut.mcap').write_bytes(next(bag_dir.glob('*.mcap')).read_bytes()[:40])
    assert one_line_error(gwnav('bag', 'info', str(cut)))                       # nothing recoverable
    assert one_line_error(gwnav('bag', 'play', str(bag_dir), '--topics', '/no/such/topic'))
    assert one_line_error(gwnav('bag', 'play', str(tmp_path / 'nope')))
    for spec in (['two'], ['/fluoro/image=x'], ['0'], ['/fluoro/image=0']):
        assert one_line_error(gwnav('bag', 'play', str(bag_dir), '--min-subscribers', *spec)), spec
    assert one_line_error(gwnav('bag', 'play', str(bag_dir), '--topics', '/fluoro/image', '--wait-for-subscribers',
                                '--min-subscribers', '/clock=2'))              # a topic it does not play
