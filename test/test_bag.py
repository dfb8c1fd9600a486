"""rosbag2-compatible MCAP bags: our writer/reader, the MCAP structure, the independent
``rosbags`` reader, truncated and damaged files, the rosbag2 folder layout, and the
message-definition / time helpers they rely on."""
import logging
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip('rclpy')
from rclpy.serialization import serialize_message  # noqa: E402

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from wavebias_ros.ros.bag.bagfile import (  # noqa: E402
    BagError, BagReader, BagWriter, parse_qos_profiles, qos_profiles_yaml)
from wavebias_ros.ros.wire.messages import (  # noqa: E402
    MessageTypeError, get_message, message_definition, ns_to_stamp, stamp_to_ns, type_hash,
    type_name_of)
from wavebias_ros.ros.wire.pointcloud import make_cloud, read_cloud  # noqa: E402

T0 = 1_700_000_000_000_000_000
TYPES = {
    '/imu': 'sensor_msgs/msg/Imu',
    '/adcp/cloud': 'sensor_msgs/msg/PointCloud2',
    '/odom': 'nav_msgs/msg/Odometry',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/clock': 'rosgraph_msgs/msg/Clock',
}


def _header(t, frame):
    return Header(stamp=ns_to_stamp(t), frame_id=frame)


def make_messages(n=20):
    """``[(topic, msg, log_time_ns, cdr_bytes)]`` of all five types, times unique, sorted.

    The bytes are serialized once and written as such: CDR alignment padding is not
    zeroed by the serializer, so serializing the same message twice can differ there."""
    out = []
    for i in range(n):
        t = T0 + i * 50_000_000
        imu = Imu(header=_header(t, 'imu'))
        imu.angular_velocity.x = 0.01 * i
        imu.linear_acceleration.z = 9.81 + 0.001 * i
        imu.orientation.w = 1.0
        imu.orientation_covariance = [float(k) for k in range(9)]
        out.append(('/imu', imu, t))
        odom = Odometry(header=_header(t + 1_000_000, 'odom'), child_frame_id='base_link')
        odom.pose.pose.position.x = 1.5 * i
        odom.twist.twist.linear.y = -0.25 * i
        odom.pose.covariance = [0.5] * 36
        out.append(('/odom', odom, t + 1_000_000))
        out.append(('/clock', Clock(clock=ns_to_stamp(t + 2_000_000)), t + 2_000_000))
        if i % 2 == 0:
            x = np.linspace(0, 1, 200, dtype=np.float32).reshape(4, 50) + i
            x[0, 0] = np.nan
            cloud = make_cloud(_header(t + 3_000_000, 'adcp'), {
                'x': x, 'y': np.zeros((4, 50)), 'z': -np.ones((4, 50), np.float32),
                'beam': np.tile(np.arange(4, dtype=np.uint8)[:, None], (1, 50))})
            out.append(('/adcp/cloud', cloud, t + 3_000_000))
        if i % 4 == 0:
            st = DiagnosticStatus(level=DiagnosticStatus.WARN, name=f'adcp {i}',
                                  message='tilt high', hardware_id='sn123',
                                  values=[KeyValue(key='tilt_deg', value=str(12 + i)),
                                          KeyValue(key='pings', value='4')])
            arr = DiagnosticArray(header=_header(t + 4_000_000, ''), status=[
                st, DiagnosticStatus(level=DiagnosticStatus.OK, name='imu')])
            out.append(('/diagnostics', arr, t + 4_000_000))
    return [(topic, msg, t, serialize_message(msg)) for topic, msg, t in out]


def write_bag(path, messages, objects=False, **kw):
    with BagWriter(path, **kw) as w:
        for topic in TYPES:
            w.add_topic(topic, TYPES[topic])
        for topic, msg, t, raw in messages:
            w.write(topic, msg if objects else raw, t)
    return path


@pytest.fixture(scope='module')
def sample(tmp_path_factory):
    msgs = make_messages()
    path = write_bag(tmp_path_factory.mktemp('bag') / 'sample.mcap', msgs, chunk_size=8192)
    return path, msgs


# ------------------------------------------------------------------ our reader

def test_round_trip_with_our_reader(sample):
    path, msgs = sample
    reader = BagReader(path)
    assert not reader.truncated
    assert reader.topics() == TYPES
    got = list(reader.messages())
    assert [(m.topic, m.type_name, m.log_time_ns) for m in got] == \
        [(t, TYPES[t], ts) for t, _, ts, _ in msgs]
    assert [m.data for m in got] == [raw for *_, raw in msgs]
    assert reader.message_count() == len(msgs)
    assert reader.message_count(['/imu']) == 20
    assert reader.time_range() == (msgs[0][2], msgs[-1][2])
    # topic filter keeps log-time order
    only = list(reader.messages(['/odom', '/clock']))
    assert [m.log_time_ns for m in only] == \
        [ts for t, _, ts, _ in msgs if t in ('/odom', '/clock')]
    # deserialize gives the field values back
    imu = reader.deserialize('sensor_msgs/msg/Imu', got[0].data)
    assert imu.angular_velocity.x == 0.0 and imu.linear_acceleration.z == pytest.approx(9.81)
    cloud_raw = next(m for m in got if m.topic == '/adcp/cloud')
    cloud = reader.deserialize('sensor_msgs/PointCloud2', cloud_raw.data)
    arrays = read_cloud(cloud)
    assert np.isnan(arrays['x'][0, 0]) and arrays['beam'][3, 0] == 3
    assert cloud.is_dense is False
    rec = next(reader.records(['/imu']))
    assert rec.publish_time_ns == rec.log_time_ns


def test_reader_merges_out_of_order_writes_by_log_time(tmp_path):
    msgs = make_messages(12)
    by_topic = sorted(msgs, key=lambda m: list(TYPES).index(m[0]))   # topic after topic
    path = write_bag(tmp_path / 'ooo.mcap', by_topic, chunk_size=1024)
    got = list(BagReader(path).messages())
    assert [m.log_time_ns for m in got] == sorted(ts for _, _, ts, _ in msgs)
    assert [m.data for m in got] == [raw for *_, raw in msgs]
    # equal log times keep file order
    with BagWriter(tmp_path / 'ties.mcap', chunk_size=64) as w:
        for i in range(10):
            w.write('/clock', Clock(clock=Time(sec=i)), T0 + (i % 2))
    got = [BagReader.deserialize('rosgraph_msgs/msg/Clock', m.data).clock.sec
           for m in BagReader(tmp_path / 'ties.mcap').messages()]
    assert got == [0, 2, 4, 6, 8, 1, 3, 5, 7, 9]


@pytest.mark.parametrize('compression', ['none', 'lz4', 'zstd'])
def test_compressions(tmp_path, compression):
    msgs = make_messages(6)
    path = write_bag(tmp_path / f'c_{compression}.mcap', msgs, compression=compression,
                     chunk_size=2048, objects=True)            # serialized by the writer
    reader = BagReader(path)
    got = [reader.deserialize(m.type_name, m.data) for m in reader.messages()]
    assert got == [msg for _, msg, _, _ in msgs]


# ------------------------------------------------------------------ MCAP structure

def test_mcap_structure_is_rosbag2s(sample):
    from mcap.reader import make_reader
    path, msgs = sample
    with open(path, 'rb') as f:
        r = make_reader(f)
        header = r.get_header()
        summary = r.get_summary()
        metadata = {m.name: m.metadata for m in r.iter_metadata()}
    assert header.profile == 'ros2'
    assert 'wavebias_ros' in header.library
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(TYPES.values())
    for name, s in schemas.items():
        assert s.encoding == 'ros2msg'
        assert s.data.decode() == message_definition(name)
    for ch in summary.channels.values():
        assert ch.message_encoding == 'cdr'
        assert summary.schemas[ch.schema_id].name == TYPES[ch.topic]
        qos = yaml.safe_load(ch.metadata['offered_qos_profiles'])
        assert qos[0]['reliability'] == 'reliable' and qos[0]['history'] == 'keep_last'
        assert qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
        assert ch.metadata['topic_type_hash'] == type_hash(TYPES[ch.topic])
        assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
    assert summary.statistics.message_count == len(msgs)
    assert len(summary.chunk_indexes) > 1

    rosbag2 = metadata['rosbag2']
    assert rosbag2['ROS_DISTRO'] == 'jazzy'
    meta = yaml.safe_load(rosbag2['serialized_metadata'])
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == len(msgs)
    assert meta['starting_time'] == {'nanoseconds_since_epoch': msgs[0][2]}
    assert meta['duration'] == {'nanoseconds': msgs[-1][2] - msgs[0][2]}
    assert meta['relative_file_paths'] == ['sample.mcap']
    assert meta['files'][0]['message_count'] == len(msgs)
    assert meta['compression_format'] == '' and meta['compression_mode'] == ''
    assert meta['ros_distro'] == 'jazzy'
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    assert counts == {t: sum(1 for m in msgs if m[0] == t) for t in TYPES}
    tm = meta['topics_with_message_count'][0]['topic_metadata']
    assert tm['serialization_format'] == 'cdr'
    assert isinstance(tm['offered_qos_profiles'], list)
    assert tm['type_description_hash'].startswith('RIHS01_')
    assert BagReader(path).metadata == meta


# ------------------------------------------------------------------ rosbags (independent)

def _rosbags_messages(paths):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    # An EMPTY typestore forces rosbags to build its types from our MCAP schemas.
    with AnyReader([Path(p) for p in paths],
                   default_typestore=get_typestore(Stores.EMPTY)) as ar:
        topics = {c.topic: c.msgtype for c in ar.connections}
        out = [(c.topic, t, raw, ar.deserialize(raw, c.msgtype)) for c, t, raw in ar.messages()]
    return topics, out


def _check_rosbags_decoding(out, msgs):
    assert [(t, ts) for t, ts, _, _ in out] == [(t, ts) for t, _, ts, _ in msgs]
    for (topic, _, raw, dec), (_, msg, _, sent) in zip(out, msgs):
        assert bytes(raw) == sent
        assert dec.__msgtype__ == type_name_of(msg)
        if topic == '/imu':
            assert dec.header.stamp.sec == msg.header.stamp.sec
            assert dec.header.stamp.nanosec == msg.header.stamp.nanosec
            assert dec.header.frame_id == 'imu'
            assert dec.angular_velocity.x == msg.angular_velocity.x
            assert dec.linear_acceleration.z == msg.linear_acceleration.z
            np.testing.assert_array_equal(dec.orientation_covariance,
                                          list(msg.orientation_covariance))
        elif topic == '/odom':
            assert dec.child_frame_id == 'base_link'
            assert dec.pose.pose.position.x == msg.pose.pose.position.x
            assert dec.twist.twist.linear.y == msg.twist.twist.linear.y
            np.testing.assert_array_equal(dec.pose.covariance, list(msg.pose.covariance))
        elif topic == '/clock':
            assert (dec.clock.sec, dec.clock.nanosec) == (msg.clock.sec, msg.clock.nanosec)
        elif topic == '/adcp/cloud':
            assert (dec.height, dec.width, dec.point_step, dec.row_step) == \
                (msg.height, msg.width, msg.point_step, msg.row_step)
            assert [(f.name, f.offset, f.datatype, f.count) for f in dec.fields] == \
                [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
            assert bytes(dec.data) == bytes(msg.data)
            assert dec.is_dense == msg.is_dense
        elif topic == '/diagnostics':
            assert [s.name for s in dec.status] == [s.name for s in msg.status]
            assert dec.status[0].level == 1 == ord(DiagnosticStatus.WARN)   # byte
            assert dec.status[0].hardware_id == 'sn123'
            assert [(kv.key, kv.value) for kv in dec.status[0].values] == \
                [(kv.key, kv.value) for kv in msg.status[0].values]


def test_rosbags_reads_our_mcap_file(sample):
    path, msgs = sample
    topics, out = _rosbags_messages([path])
    assert topics == TYPES
    _check_rosbags_decoding(out, msgs)


def test_rosbag2_folder_layout(tmp_path, caplog):
    from rosbags.rosbag2 import Reader
    msgs = make_messages(8)
    folder = write_bag(tmp_path / 'run1', msgs, chunk_size=4096)
    assert sorted(p.name for p in folder.iterdir()) == ['metadata.yaml', 'run1_0.mcap']
    doc = yaml.safe_load((folder / 'metadata.yaml').read_text())
    info = doc['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == ['run1_0.mcap'] and info['version'] == 9
    assert info['message_count'] == len(msgs)

    ours = BagReader(folder)
    assert ours.folder_metadata == info and not ours.truncated
    assert [m.data for m in ours.messages()] == [raw for *_, raw in msgs]

    with Reader(folder) as r:               # rosbags' rosbag2 reader: needs metadata.yaml
        assert r.message_count == len(msgs)
        assert set(r.topics) == set(TYPES)
        assert r.ros_distro == 'jazzy'
        assert r.start_time == msgs[0][2]
    topics, out = _rosbags_messages([folder])
    _check_rosbags_decoding(out, msgs)

    # An interrupted recording has no metadata.yaml: read the .mcap files, with a warning.
    (folder / 'metadata.yaml').unlink()
    with caplog.at_level(logging.WARNING):
        again = BagReader(folder)
    assert 'no metadata.yaml' in caplog.text
    assert [m.data for m in again.messages()] == [raw for *_, raw in msgs]


def test_folder_with_split_files_merges_them(tmp_path):
    msgs = make_messages(10)
    folder = tmp_path / 'split'
    folder.mkdir()
    for k, part in enumerate((msgs[0::2], msgs[1::2])):        # interleaved in time
        write_bag(folder / f'split_{k}.mcap', part)
    (folder / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': 'mcap',
        'relative_file_paths': ['split_0.mcap', 'split_1.mcap']}}))
    got = list(BagReader(folder).messages())
    assert [m.log_time_ns for m in got] == [ts for _, _, ts, _ in msgs]


# ------------------------------------------------------------------ damaged files

def test_truncated_files_yield_a_prefix_without_raising(tmp_path, caplog):
    msgs = make_messages(20)
    expected = [raw for *_, raw in msgs]
    for compression in ('zstd', 'none'):
        path = write_bag(tmp_path / f'full_{compression}.mcap', msgs, chunk_size=4096,
                         compression=compression)
        data = path.read_bytes()
        cuts = [9, 40] + [int(len(data) * q) for q in (0.1, 0.25, 0.4, 0.55, 0.7, 0.85, 0.95)] \
            + [len(data) - 30, len(data) - 1]
        counts = []
        for cut in cuts:
            cut_path = tmp_path / f'cut_{compression}_{cut}.mcap'
            cut_path.write_bytes(data[:cut])
            caplog.clear()
            with caplog.at_level(logging.WARNING, logger='wavebias_ros.ros.bag.bagfile'):
                reader = BagReader(cut_path)
                got = [m.data for m in reader.messages()]
            assert reader.truncated, cut
            assert str(cut_path) in caplog.text
            assert got == expected[:len(got)], cut
            counts.append(len(got))
        assert counts == sorted(counts)
        assert counts[0] == 0 and counts[-1] == len(msgs)     # cut in the summary: all there
        assert 0 < counts[4] < len(msgs)


def test_partial_last_chunk_is_recovered(tmp_path):
    """One big uncompressed chunk cut in the middle: its complete messages are read."""
    msgs = make_messages(20)
    path = write_bag(tmp_path / 'one_chunk.mcap', msgs, compression='none',
                     chunk_size=10 * 2**20)
    data = path.read_bytes()
    cut = tmp_path / 'one_chunk_cut.mcap'
    cut.write_bytes(data[:len(data) // 2])
    reader = BagReader(cut)
    got = [m.data for m in reader.messages()]
    assert reader.truncated
    assert 10 < len(got) < len(msgs)
    assert got == [raw for *_, raw in msgs][:len(got)]
    assert reader.topics()['/imu'] == 'sensor_msgs/msg/Imu'


def test_bad_files_raise_bag_error_naming_the_path(tmp_path):
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    text = tmp_path / 'notes.mcap'
    text.write_text('this is not a bag\n')
    short = tmp_path / 'short.mcap'
    short.write_bytes(b'\x89MCA')
    (tmp_path / 'nothing').mkdir()
    for p, why in ((empty, 'empty'), (text, 'not an MCAP'), (short, 'truncated'),
                   (tmp_path / 'missing.mcap', 'no such'),
                   (tmp_path / 'nothing', 'not a rosbag2')):
        with pytest.raises(BagError, match=why) as err:
            BagReader(p)
        assert str(p) in str(err.value)


def test_writer_errors(tmp_path):
    path = tmp_path / 'w.mcap'
    with BagWriter(path) as w:
        with pytest.raises(BagError, match='not added'):
            w.write('/raw', b'\x00\x01\x00\x00', T0)
        w.add_topic('/imu', 'sensor_msgs/Imu')
        w.add_topic('/imu', 'sensor_msgs/msg/Imu')          # idempotent
        with pytest.raises(BagError, match='already added'):
            w.add_topic('/imu', 'nav_msgs/msg/Odometry')
        with pytest.raises(BagError, match='has type'):
            w.write('/imu', Odometry(), T0)
        with pytest.raises(BagError, match='negative'):
            w.write('/imu', Imu(), -1)
        w.write('/imu', serialize_message(Imu()), T0)
    with pytest.raises(BagError, match='closed'):
        w.write('/imu', Imu(), T0)
    with pytest.raises(BagError, match='already exists'):
        BagWriter(path)
    BagWriter(path, overwrite=True).close()
    assert BagReader(path).message_count() == 0
    assert list(BagReader(path).messages()) == []


def test_custom_qos_profiles(tmp_path):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with BagWriter(tmp_path / 'q.mcap') as w:
        w.add_topic('/a', 'std_msgs/msg/String', [qos])
        w.add_topic('/b', 'std_msgs/msg/String', 'history: 1\ndepth: 5\nreliability: 1\n'
                    'durability: 2\nliveliness: 1\n')             # v8-style ints
    r = BagReader(tmp_path / 'q.mcap')
    a = r.qos_profiles('/a')[0]
    assert (a['reliability'], a['durability'], a['depth']) == ('best_effort', 'transient_local', 1)
    assert a['deadline'] == {'sec': 0, 'nsec': 0}
    b = r.qos_profiles('/b')[0]
    assert (b['history'], b['reliability'], b['durability']) == ('keep_last', 'reliable',
                                                                'volatile')
    assert parse_qos_profiles(qos_profiles_yaml([a])) == [a]


# ------------------------------------------------------------------ messages helpers

def test_message_definition_matches_rosbag2_layout():
    text = message_definition('sensor_msgs/msg/Imu')
    imu_msg = (Path(get_message('sensor_msgs/Imu').__module__.split('.')[0]).name)
    assert imu_msg == 'sensor_msgs'
    parts = text.split('\n' + '=' * 80 + '\n')
    names = [p.split('\n', 1)[0] for p in parts[1:]]
    # depth first, dependencies of each type in sorted order, each type once
    assert names == ['MSG: geometry_msgs/Quaternion', 'MSG: geometry_msgs/Vector3',
                     'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    from wavebias_ros.ros.wire.messages import interface_file
    assert parts[0] == interface_file('sensor_msgs/msg/Imu').read_text()
    assert parts[3].split('\n', 1)[1] == interface_file('std_msgs/msg/Header').read_text()
    assert message_definition('sensor_msgs/Imu') == text
    odom = message_definition('nav_msgs/msg/Odometry')
    names = [line for line in odom.splitlines() if line.startswith('MSG: ')]
    assert names == ['MSG: geometry_msgs/PoseWithCovariance', 'MSG: geometry_msgs/Pose',
                     'MSG: geometry_msgs/Point', 'MSG: geometry_msgs/Quaternion',
                     'MSG: geometry_msgs/TwistWithCovariance', 'MSG: geometry_msgs/Twist',
                     'MSG: geometry_msgs/Vector3', 'MSG: std_msgs/Header',
                     'MSG: builtin_interfaces/Time']
    assert odom.count('=' * 80 + '\n') == len(names)
    # the local (same-package) type of DiagnosticArray is qualified with its package
    diag = message_definition('diagnostic_msgs/msg/DiagnosticArray')
    assert 'MSG: diagnostic_msgs/DiagnosticStatus' in diag
    assert 'MSG: diagnostic_msgs/KeyValue' in diag
    assert message_definition('rosgraph_msgs/msg/Clock').endswith(
        interface_file('builtin_interfaces/msg/Time').read_text())


def test_get_message_and_time_helpers():
    assert get_message('sensor_msgs/msg/Imu') is Imu
    assert get_message('sensor_msgs/Imu') is Imu
    assert get_message(Imu) is Imu
    assert type_name_of(Imu()) == 'sensor_msgs/msg/Imu'
    for bad in ('sensor_msgs', 'sensor_msgs/msg/NoSuchType', 'no_such_pkg/msg/X', 'a/b/c/d'):
        with pytest.raises(MessageTypeError):
            get_message(bad)
    for ns in (0, 1, 999_999_999, 1_000_000_000, T0 + 123, -1, -1_500_000_000):
        st = ns_to_stamp(ns)
        assert 0 <= st.nanosec < 1_000_000_000
        assert stamp_to_ns(st) == ns
    assert ns_to_stamp(-1) == Time(sec=-1, nanosec=999_999_999)
    with pytest.raises(ValueError):
        ns_to_stamp(2**31 * 1_000_000_000)


def test_message_definitions_found_via_ament_prefix_path(tmp_path, monkeypatch):
    """Under a ROS install the .msg files come from AMENT_PREFIX_PATH prefixes."""
    from wavebias_ros.ros.wire import messages
    share = tmp_path / 'prefix' / 'share'
    (share / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (share / 'ament_index' / 'resource_index' / 'packages' / 'fake_msgs').write_text('')
    (share / 'fake_msgs' / 'msg').mkdir(parents=True)
    (share / 'fake_msgs' / 'msg' / 'Thing.msg').write_text('Part a\nstd_msgs/Header h\n')
    (share / 'fake_msgs' / 'msg' / 'Part.msg').write_text('float64 v\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path / 'prefix'))
    for fn in (messages.interface_file, messages.schema_for):
        fn.cache_clear()
    try:
        text = messages.message_definition('fake_msgs/msg/Thing')
    finally:
        for fn in (messages.interface_file, messages.schema_for):
            fn.cache_clear()
    assert text.startswith('Part a\nstd_msgs/Header h\n\n' + '=' * 80 + '\nMSG: fake_msgs/Part\n'
                           'float64 v\n\n' + '=' * 80 + '\nMSG: std_msgs/Header\n')
    assert 'MSG: builtin_interfaces/Time' in text


def test_copy_of_bag_reads_identically(sample, tmp_path):
    path, msgs = sample
    copy = tmp_path / 'copy.mcap'
    shutil.copy(path, copy)
    assert os.path.getsize(copy) == os.path.getsize(path)
    assert [m.data for m in BagReader(copy).messages()] == \
        [m.data for m in BagReader(path).messages()]


def test_unchunked_mcap_file_is_complete_not_truncated(tmp_path):
    """MCAP without chunks (e.g. rosbag2's 'fastwrite' preset): messages are top-level
    records, found by scanning; the file is complete. Cut, it is truncated."""
    from mcap.writer import Writer
    msgs = make_messages(5)
    path = tmp_path / 'flat.mcap'
    with open(path, 'wb') as f:
        w = Writer(f, use_chunking=False)
        w.start(profile='ros2', library='test')
        ids = {}
        for topic, type_name in TYPES.items():
            sid = w.register_schema(type_name, 'ros2msg', message_definition(type_name).encode())
            ids[topic] = w.register_channel(topic, 'cdr', sid,
                                            {'offered_qos_profiles': ''})
        for topic, _, t, raw in msgs:
            w.add_message(ids[topic], t, raw, t)
        w.finish()
    reader = BagReader(path)
    assert not reader.truncated
    assert [m.data for m in reader.messages()] == [raw for *_, raw in msgs]
    assert reader.qos_profiles('/imu') == []
    data = path.read_bytes()
    cut = tmp_path / 'flat_cut.mcap'
    cut.write_bytes(data[:len(data) * 2 // 3])
    reader = BagReader(cut)
    got = [m.data for m in reader.messages()]
    assert reader.truncated and 0 < len(got) < len(msgs)
    assert got == [raw for *_, raw in msgs][:len(got)]


# ------------------------------------------------------------------ our MCAP writer, checked
#                                                                    by the mcap package

def _write_many(path, n=60, **kw):
    """A bag of all five topics with many chunks; returns the messages in write order."""
    msgs = make_messages(n)
    with BagWriter(path, **kw) as w:
        for topic in TYPES:
            w.add_topic(topic, TYPES[topic])
        for k, (topic, _msg, t, raw) in enumerate(msgs):
            w.write(topic, raw, t, publish_time_ns=t - 1000, sequence=k)
    return msgs


def _record_at(data, offset):
    """The record at ``offset`` of the file bytes, decoded by the mcap package."""
    import io
    from mcap.stream_reader import StreamReader
    return next(iter(StreamReader(io.BytesIO(data[offset:]), skip_magic=True,
                                  emit_chunks=True).records))


def _check_mcap_layout(path, msgs, compression):
    """Every index and summary record of the file agrees with its data (mcap's decoding)."""
    import io
    import zlib

    from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
                              MessageIndex, Metadata, MetadataIndex, Schema, Statistics,
                              SummaryOffset)
    from mcap.stream_reader import StreamReader, breakup_chunk
    data = Path(path).read_bytes()
    # the whole file, in order, with the chunk and data section CRCs validated
    records = list(StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records)
    kinds = [type(r) for r in records]
    assert kinds[0] is Header and kinds[-1] is Footer
    data_end = kinds.index(DataEnd)
    assert records[data_end].data_section_crc == zlib.crc32(data[:_data_end_offset(data)])
    assert records[data_end].data_section_crc != 0
    first_chunk = kinds.index(Chunk)
    assert set(kinds[1:first_chunk]) == {Schema, Channel}          # defined before use
    body = kinds[first_chunk:data_end]
    assert set(body) == {Chunk, MessageIndex, Metadata}
    assert body[-1] is Metadata and body.count(Metadata) == 1
    chunks = [r for r in records[:data_end] if isinstance(r, Chunk)]
    assert len(chunks) > 5
    assert {c.compression for c in chunks} == {'' if compression == 'none' else compression}
    for c in chunks:
        assert zlib.crc32(breakup_chunk_data(c)) == c.uncompressed_crc != 0
        assert len(breakup_chunk_data(c)) == c.uncompressed_size
        times = [m.log_time for m in breakup_chunk(c) if isinstance(m, Message)]
        assert (c.message_start_time, c.message_end_time) == (min(times), max(times))
    summary = records[data_end + 1:-1]
    order = [type(r) for r in summary]
    assert order == sorted(order, key=[Schema, Channel, Statistics, ChunkIndex, MetadataIndex,
                                       SummaryOffset].index)
    footer = records[-1]
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start:len(data) - 8 - 4])
    assert isinstance(_record_at(data, footer.summary_start), Schema)
    assert isinstance(_record_at(data, footer.summary_offset_start), SummaryOffset)
    # summary offsets: each group holds exactly the summary records of its opcode
    groups = {}
    for so in (r for r in summary if isinstance(r, SummaryOffset)):
        group = data[so.group_start:so.group_start + so.group_length]
        groups[so.group_opcode] = [type(r) for _pos, r in _records_in(group)]
    assert groups == {3: [Schema] * len(TYPES), 4: [Channel] * len(TYPES), 11: [Statistics],
                      8: [ChunkIndex] * len(chunks), 13: [MetadataIndex]}
    # chunk indexes -> the chunks and their message indexes
    channels = {r.id: r for r in summary if isinstance(r, Channel)}
    indexes = [r for r in summary if isinstance(r, ChunkIndex)]
    for ci, chunk in zip(indexes, chunks):
        at = _record_at(data, ci.chunk_start_offset)
        assert at == chunk
        assert data[ci.chunk_start_offset] == 0x06
        assert int.from_bytes(data[ci.chunk_start_offset + 1:ci.chunk_start_offset + 9],
                              'little') + 9 == ci.chunk_length
        assert (ci.message_start_time, ci.message_end_time) == \
            (chunk.message_start_time, chunk.message_end_time)
        assert (ci.compression, ci.compressed_size, ci.uncompressed_size) == \
            (chunk.compression, len(chunk.data), chunk.uncompressed_size)
        in_chunk = {}
        for pos, rec in _records_in(breakup_chunk_data(chunk)):
            if isinstance(rec, Message):
                in_chunk.setdefault(rec.channel_id, []).append((rec.log_time, pos))
        assert set(ci.message_index_offsets) == set(in_chunk)
        end = ci.chunk_start_offset + ci.chunk_length
        index_end = end
        for cid, offset in ci.message_index_offsets.items():
            mi = _record_at(data, offset)
            assert isinstance(mi, MessageIndex) and mi.channel_id == cid
            assert mi.records == in_chunk[cid]
            assert cid in channels
            index_end = max(index_end, offset + 9 + 2 + 4 + 16 * len(mi.records))
        assert ci.message_index_length == index_end - end
    stats = next(r for r in summary if isinstance(r, Statistics))
    assert stats.message_count == len(msgs)
    assert (stats.message_start_time, stats.message_end_time) == \
        (min(m[2] for m in msgs), max(m[2] for m in msgs))
    assert {channels[c].topic: n for c, n in stats.channel_message_counts.items()} == \
        {t: sum(1 for m in msgs if m[0] == t) for t in TYPES}
    assert (stats.schema_count, stats.channel_count, stats.chunk_count, stats.metadata_count,
            stats.attachment_count) == (len(TYPES), len(TYPES), len(chunks), 1, 0)
    mi = next(r for r in summary if isinstance(r, MetadataIndex))
    assert mi.name == 'rosbag2'
    assert isinstance(_record_at(data, mi.offset), Metadata)
    assert data[mi.offset + mi.length] == 0x0F                    # DataEnd right after


def _records_in(buf):
    """``(offset, record)`` of the records filling ``buf`` exactly."""
    pos = 0
    while pos < len(buf):
        yield pos, _record_at(buf, pos)
        pos += 9 + int.from_bytes(buf[pos + 1:pos + 9], 'little')
    assert pos == len(buf)


def breakup_chunk_data(chunk):
    from mcap.stream_reader import get_chunk_data_stream
    stream, length = get_chunk_data_stream(chunk)
    return stream.read(length)


def _data_end_offset(data):
    """Offset of the DataEnd record (the 13 bytes before the summary section)."""
    summary_start = int.from_bytes(data[-8 - 20:-8 - 12], 'little')
    return summary_start - 13


class _Unseekable:
    """A stream the mcap package must read front to back (its NonSeekingReader)."""

    def __init__(self, f):
        self._f = f

    def read(self, n=-1):
        return self._f.read(n)

    def seekable(self):
        return False


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_mcap_package_reads_our_chunked_bags(tmp_path, compression):
    from mcap.reader import make_reader
    path = tmp_path / f'many_{compression}.mcap'
    msgs = _write_many(path, compression=compression, chunk_size=2048)
    expected = [(t, ts, raw, ts - 1000, k) for k, (t, _, ts, raw) in enumerate(msgs)]

    def triples(it):
        return [(ch.topic, m.log_time, m.data, m.publish_time, m.sequence) for _s, ch, m in it]
    with open(path, 'rb') as f:                       # through the summary / chunk indexes
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 5
        assert triples(r.iter_messages()) == expected
        assert triples(r.iter_messages(topics=['/odom', '/diagnostics'])) == \
            [e for e in expected if e[0] in ('/odom', '/diagnostics')]
        assert triples(r.iter_messages(log_time_order=False)) == expected
        schemas = {s.name: s for s in summary.schemas.values()}
        assert {n: s.data.decode() for n, s in schemas.items()} == \
            {n: message_definition(n) for n in TYPES.values()}
    with open(path, 'rb') as f:                       # front to back, without the index
        r = make_reader(_Unseekable(f), validate_crcs=True)
        assert type(r).__name__ == 'NonSeekingReader'
        assert triples(r.iter_messages()) == expected
    _check_mcap_layout(path, msgs, compression)
    # rosbags, the independent reader, decodes every message
    topics, out = _rosbags_messages([path])
    assert topics == TYPES
    _check_rosbags_decoding(out, msgs)
    # and ours, with publish times and sequence numbers
    got = [(r.topic, r.log_time_ns, r.data, r.publish_time_ns, r.sequence)
           for r in BagReader(path).records()]
    assert got == expected


def test_empty_bag_is_valid_mcap(tmp_path):
    from mcap.reader import make_reader
    path = tmp_path / 'empty_topics.mcap'
    with BagWriter(path) as w:
        w.add_topic('/imu', 'sensor_msgs/msg/Imu')
    with open(path, 'rb') as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        assert list(r.iter_messages()) == []
    assert summary.statistics.message_count == 0 and summary.chunk_indexes == []
    assert [c.topic for c in summary.channels.values()] == ['/imu']
    reader = BagReader(path)
    assert reader.topics() == {'/imu': 'sensor_msgs/msg/Imu'} and not reader.truncated
    assert reader.metadata['message_count'] == 0


def test_flushed_file_is_readable_before_close(tmp_path, caplog):
    """flush() writes the chunk in progress: a copy taken then (a crash) has everything."""
    msgs = make_messages(30)
    path = tmp_path / 'live.mcap'
    w = BagWriter(path, chunk_size=10 * 2**20)                 # one chunk unless flushed
    for topic in TYPES:
        w.add_topic(topic, TYPES[topic])
    half = len(msgs) // 2
    for topic, _m, t, raw in msgs[:half]:
        w.write(topic, raw, t)
    w.flush()
    copy = tmp_path / 'crash.mcap'
    shutil.copy(path, copy)
    for topic, _m, t, raw in msgs[half:half + 3]:               # not flushed: not in a copy
        w.write(topic, raw, t)
    shutil.copy(path, tmp_path / 'crash2.mcap')
    w.flush()
    w.flush()                                                   # nothing pending: no-op
    for topic, _m, t, raw in msgs[half + 3:]:
        w.write(topic, raw, t)
    with caplog.at_level(logging.WARNING, logger='wavebias_ros.ros.bag.bagfile'):
        reader = BagReader(copy)
        got = [m.data for m in reader.messages()]
    assert reader.truncated and 'without a footer' in caplog.text
    assert got == [raw for *_, raw in msgs[:half]]
    assert reader.topics() == TYPES                              # all topics, even unused
    assert [m.data for m in BagReader(tmp_path / 'crash2.mcap').messages()] == got
    w.close()
    full = BagReader(path)
    assert not full.truncated
    assert [m.data for m in full.messages()] == [raw for *_, raw in msgs]
    assert full.message_count() == len(msgs)
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        assert len(make_reader(f).get_summary().chunk_indexes) == 3


def test_merge_order_with_overlapping_chunks_and_files(tmp_path):
    """Random, repeated log times over many overlapping chunks and two files: log-time
    order, ties in file order (first file first, then write order)."""
    rng = np.random.default_rng(7)
    folder = tmp_path / 'mixed'
    folder.mkdir()
    written = []
    for k in range(2):
        with BagWriter(folder / f'mixed_{k}.mcap', chunk_size=700) as w:
            w.add_topic('/a', 'std_msgs/msg/String')
            w.add_topic('/b', 'std_msgs/msg/String')
            for j in range(400):
                t = T0 + int(rng.integers(0, 60)) * 1000
                topic = '/a' if rng.random() < 0.6 else '/b'
                raw = f'{k}:{j}'.encode() * int(rng.integers(1, 30))
                w.write(topic, raw, t)
                written.append((t, k, topic, raw))
    expected = sorted(written, key=lambda x: (x[0], x[1]))       # stable: write order
    reader = BagReader(folder)
    got = [(m.log_time_ns, m.topic, m.data) for m in reader.messages()]
    assert got == [(t, topic, raw) for t, _k, topic, raw in expected]
    only_b = [(m.log_time_ns, m.data) for m in reader.messages(['/b'])]
    assert only_b == [(t, raw) for t, _k, topic, raw in expected if topic == '/b']
    assert reader.message_count(['/a']) == sum(1 for x in written if x[2] == '/a')
