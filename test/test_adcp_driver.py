"""The ADCP driver: real instrument recordings through a pseudo-terminal at the baud rate,
UDP and TCP on loopback (with flipped bytes, dropped chunks and truncated records: no
crash, the bad records counted, every good record published), file replay at the
instrument's rate, clock alignment with a drifting clock, and `wavebias convert` to a bag
that rosbags opens and `wavebias process` runs with one output per ping.

The recordings are read from ../shared/data/instruments beside the repository (never copied here); the tests
that need them skip when the folder is absent.
"""
import argparse
import os
import socket
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from wavebias_ros.clock_alignment import ClockAlignment

# ../shared/data/instruments beside the repository (WAVEBIAS_INSTRUMENT_DATA overrides it)
DATA = Path(os.environ.get('WAVEBIAS_INSTRUMENT_DATA', Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'instruments'))
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f'no instrument recordings in {DATA}')
T_HOST0 = 1_780_000_000.0


# ====================================================================== clock alignment (no ROS)

def _drifting_clock(n, dt, ppm, offset, rng, stall_share=0.03, step_at=None, step_s=0.0):
    """(instrument, receive, true host) times of n pings: the instrument clock runs ``ppm``
    fast with an ``offset`` (a step of ``step_s`` at ping ``step_at``); the receive time is
    the true time plus 0.1 s + an exponential 20 ms latency, and 0.5-3 s on a few stalls."""
    true = T_HOST0 + dt * np.arange(n)
    instrument = true + (true - T_HOST0) * ppm * 1e-6 + offset
    if step_at is not None:
        instrument[step_at:] += step_s
    latency = 0.1 + rng.exponential(0.02, n)
    stalls = rng.random(n) < stall_share
    latency[stalls] += rng.uniform(0.5, 3.0, stalls.sum())
    return instrument, true + latency, true


def test_clock_alignment_follows_a_drifting_clock_and_ignores_the_stalls():
    rng = np.random.default_rng(7)
    instrument, receive, true = _drifting_clock(7200, 0.5, ppm=80.0, offset=-4.2, rng=rng)
    ca = ClockAlignment(window_s=600.0)
    aligned = np.empty_like(true)
    for i, (ti, tr) in enumerate(zip(instrument, receive)):
        ca.add(ti, tr)
        aligned[i] = ca.to_host(ti)
    err = aligned - (true + 0.1)            # the minimum latency (0.1 s) stays in the stamps
    settled = slice(1200, None)             # after the first window
    assert abs(ca.drift_ppm + 80.0) < 0.5   # the instrument gains 80 ppm on the host
    assert np.max(np.abs(err[settled])) < 0.005
    jitter = receive - true - 0.1
    assert np.percentile(jitter, 99) > 0.5  # what the receive stamps would have carried
    assert np.max(np.abs(err[:60])) < 0.05  # no drift known yet: the smallest delay seen


def test_clock_alignment_restarts_after_a_clock_step():
    rng = np.random.default_rng(3)
    instrument, receive, true = _drifting_clock(3000, 1.0, ppm=-30.0, offset=2.0, rng=rng,
                                                step_at=1500, step_s=-45.0)
    ca = ClockAlignment(window_s=600.0)
    err = []
    for ti, tr, tt in zip(instrument, receive, true):
        ca.add(ti, tr)
        err.append(ca.to_host(ti) - tt - 0.1)
    err = np.abs(err)
    assert ca.resets == 1
    assert err[1510:].max() < 0.05 and err[2200:].max() < 0.005


def test_clock_alignment_with_one_observation_is_the_delay():
    ca = ClockAlignment()
    assert np.isnan(ca.to_host(100.0))
    ca.add(100.0, T_HOST0)
    assert ca.to_host(101.0) == pytest.approx(T_HOST0 + 1.0)
    assert ca.drift == 0.0
    assert not ca.add(float('nan'), T_HOST0)


# ====================================================================== recordings, records, corruption

def record_spans(data, fmt):
    """[(start, end)] of the valid records of a clean recording (headers and lengths:
    PD0 0x7F 0x7F/0x79 + uint16 length + checksum; AD2CP 0xA5 + header size + data size)."""
    spans, p = [], 0
    while p + 12 <= len(data):
        n = _record_length(data, p, fmt)
        if n:
            spans.append((p, p + n))
            p += n
        else:
            p += 1
    return spans


def _record_length(data, p, fmt):
    if fmt == 'pd0':
        if data[p] != 0x7F or data[p + 1] not in (0x7F, 0x79):
            return 0
        n = struct.unpack_from('<H', data, p + 2)[0]
        if n < 6 or p + n + 2 > len(data):
            return 0
        ok = sum(data[p:p + n]) & 0xFFFF == struct.unpack_from('<H', data, p + n)[0]
        return n + 2 if ok else 0
    if data[p] != 0xA5 or data[p + 1] not in (10, 12):
        return 0
    size = struct.unpack_from('<H' if data[p + 1] == 10 else '<I', data, p + 4)[0]
    return data[p + 1] + size if p + data[p + 1] + size <= len(data) else 0


def _parser(fmt):
    from wavebias_ros.adcp_instrument import _parser as make
    return make(fmt)


def ping_stamps(records, fmt):
    """For each record (bytes), the stamps (ns, instrument time) of the pings it yields."""
    out = []
    for rec in records:
        p = _parser(fmt)
        ens = list(p.feed(rec)) + list(p.flush())
        out.append([int(round(e.time * 1e9)) for e in ens
                    if e.beam_velocity.ndim == 2 and e.n_beams >= 3 and e.n_cells >= 1])
    return out


def corrupt(data, spans, flips=(), drops=()):
    """``data`` restricted to its records, with the bytes at ``flips`` inverted and the byte
    ranges ``drops`` removed; returns (bytes, indices of the records spoilt)."""
    body = bytearray(data[spans[0][0]:spans[-1][1]])
    base = spans[0][0]
    spoilt = set()
    for pos in flips:
        body[pos - base] ^= 0xFF
        spoilt |= {i for i, (a, b) in enumerate(spans) if a <= pos < b}
    for a, b in sorted(drops, reverse=True):
        del body[a - base:b - base]
        spoilt |= {i for i, (s, e) in enumerate(spans) if s < b and a < e}
    return bytes(body), spoilt


class Recording:
    """A slice of a real recording, its records, their ping stamps, and a corrupted copy."""

    def __init__(self, name, fmt, n_records=None, skip_records=0):
        data = (DATA / name).read_bytes()
        spans = record_spans(data, fmt)[skip_records:]
        if n_records is not None:
            spans = spans[:n_records]
        self.fmt, self.data, self.spans = fmt, data, spans
        self.stamps = ping_stamps([data[a:b] for a, b in spans], fmt)
        self.clean = data[spans[0][0]:spans[-1][1]]

    def at(self, i, fraction):
        """The offset (in the recording) ``fraction`` of the way through record ``i``."""
        a, b = self.spans[i]
        return a + int((b - a) * fraction)

    def spoil(self, flip, drop, truncate, more_drops=()):
        """Flip a byte inside record ``flip``, drop the middle third of record ``drop``, cut
        record ``truncate`` after its first half, and drop the byte ranges ``more_drops``
        (offsets in the recording). Returns (stream, good stamps, bad stamps)."""
        at = self.at
        drops = [(at(drop, 1 / 3), at(drop, 2 / 3)), (at(truncate, 0.5), self.spans[truncate][1]),
                 *more_drops]
        stream, spoilt = corrupt(self.data, self.spans, flips=[at(flip, 0.6)], drops=drops)
        good = {s for i, ss in enumerate(self.stamps) if i not in spoilt for s in ss}
        bad = {s for i in spoilt for s in self.stamps[i]} - good
        return stream, good, bad


# ====================================================================== the graph

class Sink:
    """A node subscribed (reliable, deep) to the driver's pings, attitude and diagnostics."""

    def __init__(self, ros_context):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistWithCovarianceStamped
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu, PointCloud2

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        self.node = ros_context.create_node('sink')
        self.pings, self.attitude, self.bottom, self.diagnostics = [], [], [], []
        self.arrival = []
        self.subs = [
            self.node.create_subscription(PointCloud2, 'adcp/pings', self._ping, qos),
            self.node.create_subscription(Imu, 'adcp/attitude', self.attitude.append, qos),
            self.node.create_subscription(TwistWithCovarianceStamped, 'adcp/bottom_track',
                                          self.bottom.append, qos),
            self.node.create_subscription(DiagnosticArray, 'wavebias/diagnostics',
                                          self.diagnostics.append, qos)]

    def _ping(self, msg):
        self.pings.append(msg)
        self.arrival.append(time.monotonic())

    def stamps(self):
        return [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in self.pings]

    def status(self):
        """The driver's latest diagnostics key/values."""
        for arr in reversed(self.diagnostics):
            for st in arr.status:
                if st.name == 'wavebias/adcp_driver_node':
                    return {kv.key: kv.value for kv in st.values}
        return {}


def start_driver(ros_context, **params):
    """An `AdcpDriverNode` with ``params`` and a `Sink`, spun in the background."""
    from rclpy.parameter import Parameter

    from wavebias_ros.ros.nodes.adcp_transport import AdcpDriverNode
    from wavebias_ros.ros.nodes.graph import wait_for_matched

    node = AdcpDriverNode(context=ros_context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])
    ros_context.track(node)
    sink = Sink(ros_context)
    ex = ros_context.create_executor(nodes=[node, sink.node])
    ros_context.spin_in_background(ex)
    assert wait_for_matched(subscriptions=sink.subs[:1], timeout=10.0)
    return node, sink


def wait_until_quiet(node, sink, expected, timeout=10.0):
    """Wait for ``expected`` pings, then until nothing more arrives for 0.3 s."""
    from wavebias_ros.ros.nodes.graph import wait_for
    wait_for(lambda: len(sink.pings) >= expected, timeout)
    last = -1
    while len(sink.pings) != last:
        last = len(sink.pings)
        time.sleep(0.3)


def check_outcome(node, sink, good, bad, min_errors=3):
    stamps = sink.stamps()
    assert len(stamps) == len(set(stamps)), 'a ping was published twice'
    missing = good - set(stamps)
    assert not missing, f'{len(missing)} good records not published'
    assert not set(stamps) & bad, 'a corrupted record was published'
    assert set(stamps) == good
    stats = node.processor.parser_stats()
    errors = stats['bad_checksums'] + stats['bad_records']
    assert errors >= min_errors, stats
    assert node.processor.counts['dropped'] == 0


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


# ====================================================================== transports

@needs_data
def test_serial_pty_at_115200_baud_with_corruption(ros_context):
    import tty
    rec = Recording('RDI_test01.000', 'pd0')
    stream, good, bad = rec.spoil(flip=3, drop=8, truncate=14)
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        node, sink = start_driver(ros_context, transport='serial', device=os.ttyname(slave),
                                  baud=115200, format='auto')
        from wavebias_ros.ros.nodes.graph import wait_for
        assert wait_for(lambda: node.reader.connected, 5.0)
        t0 = time.monotonic()
        writer = threading.Thread(target=_write_at_baud, args=(master, stream, 115200))
        writer.start()
        writer.join(30.0)
        wire_s = time.monotonic() - t0
        wait_until_quiet(node, sink, len(good))
    finally:
        os.close(master)
        os.close(slave)
    assert wire_s >= len(stream) * 10 / 115200 * 0.95     # really paced at the baud rate
    check_outcome(node, sink, good, bad)
    assert node.processor.decoder.format == 'pd0'
    ping = sink.pings[0]
    assert (ping.height, ping.width) == (4, 36)
    assert [f.name for f in ping.fields][:4] == ['x', 'y', 'z', 'velocity']
    assert len(sink.attitude) == len(sink.pings)
    def errors():
        st = sink.status()
        return int(st.get('bad_checksums', 0)) + int(st.get('bad_records', 0))
    wait_for(lambda: errors() >= 3, 3.0)
    status = sink.status()
    assert status['format'] == 'pd0' and status['transport_type'] == 'serial'
    assert errors() >= 3


def _write_at_baud(fd, data, baud, chunk=64):
    """Write ``data`` to ``fd`` as a serial line at ``baud`` would (10 bits a byte)."""
    t0 = time.monotonic()
    for i in range(0, len(data), chunk):
        due = t0 + i * 10 / baud
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        os.write(fd, data[i:i + chunk])


@needs_data
def test_udp_loopback_with_corruption_and_lost_datagrams(ros_context):
    rec = Recording('Sig1000_online.ad2cp', 'ad2cp')
    size = 1400                                  # one datagram lost across records 45 and 46
    lost = (rec.at(45, 0.7), rec.at(45, 0.7) + size)
    stream, good, bad = rec.spoil(flip=5, drop=20, truncate=33, more_drops=[lost])
    kept = [stream[i:i + size] for i in range(0, len(stream), size)]
    port = free_udp_port()
    node, sink = start_driver(ros_context, transport='udp', udp_address='127.0.0.1', udp_port=port,
                              format='ad2cp')
    from wavebias_ros.ros.nodes.graph import wait_for
    assert wait_for(lambda: node.reader.connected, 5.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for datagram in kept:
            s.sendto(datagram, ('127.0.0.1', port))
            time.sleep(0.0005)
    wait_until_quiet(node, sink, len(good))
    check_outcome(node, sink, good, bad)
    assert (sink.pings[0].height, sink.pings[0].width) == (4, 21)
    names = [f.name for f in sink.pings[0].fields]
    assert names == ['x', 'y', 'z', 'velocity', 'correlation', 'amplitude']


@needs_data
def test_tcp_loopback_reconnects_and_counts_the_corruption(ros_context):
    rec = Recording('RDI_withBT.000', 'pd0', n_records=80, skip_records=506)   # in the water
    # the connection drops 200 bytes into record 25; after it, 250 bytes are lost
    cut, resume = rec.at(25, 0.0) + 200, rec.at(25, 0.0) + 450
    stream, good, bad = rec.spoil(flip=10, drop=40, truncate=61, more_drops=[(cut, resume)])
    cut -= rec.spans[0][0]
    server = socket.create_server(('127.0.0.1', 0))
    port = server.getsockname()[1]
    node, sink = start_driver(ros_context, transport='tcp', tcp_host='127.0.0.1', tcp_port=port,
                              reconnect_min_s=0.1, format='auto')
    server.settimeout(10.0)
    for part in (stream[:cut], stream[cut:]):
        conn, _ = server.accept()
        for i in range(0, len(part), 2048):
            conn.sendall(part[i:i + 2048])
            time.sleep(0.001)
        time.sleep(0.1)
        conn.close()
    server.close()
    wait_until_quiet(node, sink, len(good))
    check_outcome(node, sink, good, bad)
    assert node.reader.reconnects >= 1 and node.processor.driver_counts['stream_breaks'] >= 1
    assert sink.bottom, 'no bottom-track velocity published'
    assert node.processor._conversion['converted_to_beam'] is True   # an earth-coordinates recording


@needs_data
def test_file_replay_at_the_instruments_rate(ros_context):
    rec = Recording('Sig1000_online.ad2cp', 'ad2cp')
    stamps = sorted(s for ss in rec.stamps for s in ss)
    rate = 4.0
    node, sink = start_driver(ros_context, transport='file', file_path=str(DATA / 'Sig1000_online.ad2cp'),
                              file_rate=rate, time_source='receive')
    assert node.finished.wait(15.0)
    wait_until_quiet(node, sink, len(stamps))
    assert len(sink.pings) == len(stamps)
    wall = sink.arrival[-1] - sink.arrival[0]
    paced = (stamps[-1] - stamps[0]) * 1e-9 / rate
    assert wall > paced * 0.9          # paced: never faster than the rate (slower on a loaded machine)
    received = np.diff(sink.stamps()) * 1e-9            # receive-time stamps follow the pacing
    assert np.median(received) == pytest.approx(np.median(np.diff(stamps)) * 1e-9 / rate, rel=0.3)


def test_bad_parameters_fail_at_start_up_naming_themselves(ros_context):
    from rclpy.parameter import Parameter

    from wavebias_ros.ros.nodes.adcp_transport import AdcpDriverNode
    from wavebias_ros.ros.nodes.processor import ParameterError

    cases = [({'transport': 'tcp', 'tcp_port': 9000}, 'tcp_host'),
             ({'transport': 'udp'}, 'udp_port'),
             ({'transport': 'file'}, 'file_path'),
             ({'baud': 12345}, 'baud'),
             ({'format': 'nmea'}, 'format'),
             ({'time_source': 'gps'}, 'time_source'),
             ({'no_such_parameter': 1}, 'no_such_parameter')]
    for params, name in cases:
        with pytest.raises(ParameterError, match=name):
            AdcpDriverNode(context=ros_context, parameter_overrides=[
                Parameter(k, value=v) for k, v in params.items()])


def test_driver_executable_reports_a_bad_parameter_and_exits_2():
    import subprocess
    import sys
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID='98')
    out = subprocess.run([sys.executable, '-m', 'wavebias_ros.ros.nodes.adcp_transport', '--ros-args',
                          '-p', 'transport:=tcp', '-p', 'tcp_port:=9000'],
                         capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 2
    assert 'tcp_host' in out.stderr


# ====================================================================== messages (no graph)

@needs_data
def test_stream_decoder_detects_the_format_behind_garbage():
    from wavebias_ros.adcp_instrument import StreamDecoder
    rng = np.random.default_rng(0)
    for name, fmt in (('RDI_7f79.000', 'pd0'), ('sentinelv_b5.pd0', 'pd0'),
                      ('BenchFile01.ad2cp', 'ad2cp'), ('Sig100_avg.ad2cp', 'ad2cp')):
        data = (DATA / name).read_bytes()
        expected = list(_parser(fmt).feed(data))
        dec = StreamDecoder('auto')
        stream = rng.integers(0, 256, 3000, dtype=np.uint8).tobytes() + data
        got = []
        for i in range(0, len(stream), 1000):
            got += dec.feed(stream[i:i + 1000])
        assert dec.format == fmt, name
        assert len(got) == len(expected), name


@needs_data
def test_messages_follow_the_interface():
    from wavebias_ros.adcp_processing import quaternion_to_matrix
    from wavebias_ros.adcp_instrument import instrument_to_enu
    from wavebias_ros.ros.nodes.adcp_driver_processor import AdcpDriverProcessor
    from wavebias_ros.ros.wire.pointcloud import read_cloud

    proc = AdcpDriverProcessor({'transport': 'file', 'file_path': 'x', 'atmospheric_pressure': 100000.0})
    ens = proc.feed((DATA / 'Sig1000_online.ad2cp').read_bytes())[0]
    out = dict(proc.messages(ens))
    assert set(out) == {'adcp/pings', 'adcp/attitude', 'pressure', 'adcp/temperature'}
    cloud = read_cloud(out['adcp/pings'])
    assert cloud['x'].shape == (4, 21) and cloud['x'].dtype == np.float32
    np.testing.assert_allclose(np.stack([cloud[k] for k in 'xyz'], -1), ens.cell_positions(), rtol=1e-6)
    assert np.all(cloud['z'] > 0)                        # the head frame: z out of the face
    np.testing.assert_allclose(cloud['velocity'], ens.beam_velocity, rtol=1e-6)
    np.testing.assert_allclose(cloud['correlation'], ens.correlation, rtol=1e-6)
    assert out['adcp/pings'].header.frame_id == 'adcp_link'
    stamp = out['adcp/pings'].header.stamp
    assert stamp.sec + stamp.nanosec * 1e-9 == pytest.approx(ens.time, abs=1e-6)
    o = out['adcp/attitude'].orientation
    R = quaternion_to_matrix(np.array([o.x, o.y, o.z, o.w]))
    np.testing.assert_allclose(R, instrument_to_enu(ens), atol=1e-9)
    from wavebias_ros.ad2cp import instrument_attitude
    np.testing.assert_allclose(R, instrument_attitude(ens), atol=1e-3)   # a float32 AHRS matrix
    assert out['adcp/attitude'].angular_velocity_covariance[0] == -1.0
    assert out['pressure'].fluid_pressure == pytest.approx(ens.pressure_pa + 100000.0)
    assert out['adcp/temperature'].temperature == pytest.approx(ens.temperature_c)


@needs_data
def test_instrument_attitude_is_the_rotation_the_instrument_used():
    """An earth-coordinates PD0 recording: the parser turned ENU back into beams with the
    instrument's own transform; the head-frame velocity rotated with `instrument_to_enu`
    gives the instrument's ENU again (and a level, north-facing, up-looking head is ENU)."""
    from wavebias_ros.pd0 import beam_to_rdi
    from wavebias_ros.adcp_instrument import instrument_to_enu
    p = _parser('pd0')
    data = (DATA / 'RDI_withBT.000').read_bytes()
    start = record_spans(data, 'pd0')[506][0]                       # in the water
    ensembles = p.feed(data[start:start + 60000])
    checked = 0
    for ens in ensembles[:40]:
        R = instrument_to_enu(ens)
        enu = beam_to_rdi(ens)[:, :3]
        for c in range(ens.n_cells):
            b = ens.beam_velocity[:4, c]
            if np.all(np.isfinite(b)) and np.all(np.isfinite(enu[c])):
                v_head = np.linalg.lstsq(ens.beam_vectors[:4], b, rcond=None)[0]
                np.testing.assert_allclose(R @ v_head, enu[c], atol=2e-3)
                checked += 1
    assert checked > 100
    level = ensembles[0]
    level.heading_deg = level.pitch_deg = level.roll_deg = 0.0
    level.orientation = 'up'
    np.testing.assert_allclose(instrument_to_enu(level), np.eye(3), atol=1e-12)


def test_bottom_track_is_the_heads_velocity_over_ground():
    from wavebias_ros.adcp_instrument import bottom_track_velocity
    t = np.radians(20.0)
    E = np.array([[np.sin(t), 0, np.cos(t)], [-np.sin(t), 0, np.cos(t)],
                  [0, np.sin(t), np.cos(t)], [0, -np.sin(t), np.cos(t)]])
    v_head = np.array([0.8, -0.3, 0.05])
    radial = E @ (-v_head)                               # the bottom seen moving the other way
    v, cov, n = bottom_track_velocity(E, radial)
    np.testing.assert_allclose(v, v_head, atol=1e-12)
    assert n == 4 and np.allclose(cov, 0.0, atol=1e-20)
    v3, cov3, n3 = bottom_track_velocity(E, np.r_[radial[:3], np.nan])   # a 3-beam solution
    np.testing.assert_allclose(v3, v_head, atol=1e-12)
    assert n3 == 3 and cov3 is None
    assert bottom_track_velocity(E, np.r_[radial[:2], np.nan, np.nan])[0] is None


# ====================================================================== convert -> rosbags -> process

def _convert(*argv):
    from wavebias_ros.cli import convert as convert_command
    parser = argparse.ArgumentParser()
    convert_command.add_arguments(parser)
    return convert_command.run(parser.parse_args([str(a) for a in argv]))


def _profile_counts(path):
    from wavebias_ros.ros.bag.bagfile import BagReader
    from wavebias_ros.ros.wire.pointcloud import read_cloud
    reader = BagReader(path)
    counts, valid = {}, 0
    for topic, type_name, _, raw in reader.messages():
        counts[topic] = counts.get(topic, 0) + 1
        if topic == 'wavebias/profile/attitude_corrected':
            valid += int(read_cloud(reader.deserialize(type_name, raw), required=())['valid'].sum())
    return counts, valid


@needs_data
def test_convert_opens_with_rosbags_and_runs_through_the_suite(tmp_path, capsys):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from wavebias_ros.cli import main as wavebias

    src = DATA / 'RDI_test01.000'
    n_pings = sum(len(s) for s in Recording('RDI_test01.000', 'pd0').stamps)
    bag = tmp_path / 'adcp.mcap'
    assert _convert(src, '-o', bag, '--attitude-from-instrument', '--quiet') == 0
    assert 'ensembles' in capsys.readouterr().out
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as ar:
        topics = {c.topic: c.msgtype for c in ar.connections}
        counts = {}
        first = None
        for c, _, raw in ar.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
            if c.topic == 'adcp/pings' and first is None:
                first = ar.deserialize(raw, c.msgtype)
    assert topics['adcp/pings'] == 'sensor_msgs/msg/PointCloud2'
    assert topics['wavebias/attitude'] == 'sensor_msgs/msg/Imu'
    assert counts['adcp/pings'] == n_pings == counts['wavebias/attitude']
    assert (first.height, first.width) == (4, 36) and first.header.frame_id == 'adcp_link'
    assert [f.name for f in first.fields][:4] == ['x', 'y', 'z', 'velocity']
    assert counts.get('wavebias/diagnostics', 0) >= 1

    out = tmp_path / 'out.mcap'
    assert wavebias(['process', str(bag), '-o', str(out), '--quiet']) == 0
    counts, valid = _profile_counts(out)
    for topic in ('wavebias/profile/attitude_corrected', 'wavebias/profile/bias_corrected',
                  'wavebias/profile/bias'):
        assert counts[topic] == n_pings, topic
    assert valid > 0, 'the instrument attitude did not let the correction node rotate the pings'

    # without the instrument's attitude the suite has none: one output per ping, all invalid
    bare = tmp_path / 'bare.mcap'
    assert _convert(src, '-o', bare, '--quiet') == 0
    out2 = tmp_path / 'out2.mcap'
    assert wavebias(['process', str(bare), '-o', str(out2), '--quiet']) == 0
    counts, valid = _profile_counts(out2)
    assert counts['wavebias/profile/attitude_corrected'] == n_pings and valid == 0
