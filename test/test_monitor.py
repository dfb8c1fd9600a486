"""``wavebias monitor``: the statistics and the rendering on plain data; the monitor run
headless against a replay (the first 150 s of bags/default.mcap, processed by the suite so
the bag holds the wavebias outputs, replayed through the Player at 20x with /clock) and
what it printed; the command's exit status at the end of --duration and on SIGINT."""
import argparse
import io
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip('rich')

from wavebias_ros.ros.tools import monitor  # noqa: E402
from wavebias_ros.ros.tools.monitor import (MonitorModel, TopicStats, render_text,  # noqa: E402
                                      text_plot)

S = 1_000_000_000
T0 = 1_780_272_000 * S                      # 2026-06-01T00:00:00Z, like the scenario bags
BAG = Path(__file__).resolve().parent.parent / 'bags' / 'default.mcap'
PARAMS = """
ahrs_node:
  ros__parameters:
    publish_decimation: 5
    motion_before_settled: true    # 150 s of data: the display, not the accuracy
spectrum_node:
  ros__parameters:
    window_s: 60.0
    update_s: 20.0
    platform_depth_m: 0.3
correction_node:
  ros__parameters:
    platform_depth_m: 0.3
    propulsion_mps: 0.8
"""


# ------------------------------------------------------------------ plain data

def test_rate_latency_and_stale():
    stats = TopicStats('imu', window_s=5.0)
    stats.publishers = 1
    for i in range(500):                    # 50 Hz for 10 s, received 3 ms after the stamp
        stamp = T0 + i * S // 50
        stats.record(stamp + 3_000_000, stamp, seq=i + 1)
    now = T0 + 499 * S // 50 + 3_000_000
    row = stats.row(now)
    assert row.count == 500 and row.rate_hz == pytest.approx(50.0, rel=1e-3)
    assert row.latency_median_ms == pytest.approx(3.0) and row.latency_max_ms == pytest.approx(3.0)
    assert row.lost == 0 and row.gaps == 0 and not row.stale and row.age_s == 0.0
    later = stats.row(now + 6 * S)          # silent for longer than the window
    assert later.stale and later.age_s == pytest.approx(6.0)
    assert later.rate_hz == pytest.approx(50.0, rel=1e-3)       # the last known rate


def test_slow_topic_has_a_rate_from_its_last_arrivals():
    stats = TopicStats('spectrum', window_s=5.0)
    for i in range(4):                      # every 30 s
        stats.record(T0 + i * 30 * S, T0 + i * 30 * S)
    row = stats.row(T0 + 95 * S)
    assert row.rate_hz == pytest.approx(1 / 30) and not row.stale
    single = TopicStats('once')
    single.record(T0, T0)
    assert single.row(T0 + 60 * S).rate_hz is None and not single.row(T0 + 60 * S).stale


def test_drops_from_sequence_numbers_and_stamp_gaps():
    stats = TopicStats('pings')
    stats.publishers = 1
    seqs = [1, 2, 3, 4, 5, 6, 7, 8, 11, 12]           # 9 and 10 lost on the way
    stamps = [0, 1, 2, 3, 4, 5, 6, 7, 10, 11]         # 8 and 9 missing from the stream
    for q, k in zip(seqs, stamps):
        stats.record(T0 + k * S, T0 + k * S, seq=q)
    assert stats.lost == 2 and stats.gaps == 2
    # a source missing pings (stamps jump) with a complete sequence: gaps only
    stats2 = TopicStats('pings')
    stats2.publishers = 1
    for q, k in enumerate([0, 1, 2, 3, 4, 5, 6, 9, 10]):
        stats2.record(T0 + k * S, T0 + k * S, seq=q + 1)
    assert stats2.lost == 0 and stats2.gaps == 2
    # several publishers on one topic: sequence numbers are not compared
    stats3 = TopicStats('diagnostics')
    stats3.publishers = 3
    for q in (5, 1, 9, 2, 6, 3):
        stats3.record(T0 + q * S, None, seq=q)
    assert stats3.lost == 0


def test_diagnostics_of_three_nodes_are_three_stamp_streams():
    model = MonitorModel(['wavebias/diagnostics'])
    for k in range(10):
        for j, name in enumerate(('wavebias/ahrs_node', 'wavebias/spectrum_node',
                                  'wavebias/correction_node')):
            stamp = T0 + k * S + j * 10_000_000
            msg = _diagnostics(name, level=b'\x01' if j == 2 else b'\x00', stamp=stamp)
            model.receive('wavebias/diagnostics', stamp, stamp, '', None, msg)
    snap = model.snapshot(T0 + 10 * S)
    assert snap.topics[0].gaps == 0 and snap.topics[0].count == 30
    assert [(n.name, n.level) for n in snap.nodes] == [
        ('wavebias/ahrs_node', 0), ('wavebias/correction_node', 1), ('wavebias/spectrum_node', 0)]
    assert snap.nodes[0].values['received'] == '7' and snap.nodes[0].age_s == pytest.approx(1.0)


def test_stamp_from_cdr_matches_rclpy():
    pytest.importorskip('rclpy')
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Header

    from wavebias_ros.ros.wire.messages import ns_to_stamp
    raw = serialize_message(Imu(header=Header(stamp=ns_to_stamp(T0 + 123), frame_id='imu_link')))
    assert monitor.stamp_from_cdr(raw) == (T0 + 123, 'imu_link')
    assert monitor.stamp_from_cdr(b'\x00\x01') is None


def test_text_plot_places_markers_by_depth_and_value():
    z = np.array([-1.0, -2.0, -3.0, -4.0])
    lines = text_plot([('a', z, np.array([0.10, 0.05, 0.0, -0.05])),
                       ('b', z, np.array([0.10, 0.0, 0.0, -0.05]))], width=21, height=4)
    grid = [line[9:] for line in lines[:4]]
    assert lines[0].startswith('   -1.0 |') and lines[3].startswith('   -4.0 |')
    assert grid[0][20] == '*'                     # both at +10 cm/s on the top row
    assert grid[1][13] == 'a' and grid[1][7] == 'b'      # b on the zero line
    assert grid[0][7] == ':'                      # the zero line where nothing is
    assert grid[2][7] == '*'                      # both at zero
    assert grid[3][0] == '*'                      # both at -5 cm/s, the left edge
    assert lines[5].split() == ['-5.0', 'cm/s', '10.0']
    assert text_plot([('a', z, np.full(4, np.nan))]) == ['(no data)']


def test_raw_ping_is_solved_into_head_frame_velocities():
    pytest.importorskip('sensor_msgs')
    from std_msgs.msg import Header

    from wavebias_ros.ros.wire.pointcloud import make_cloud
    angle = np.deg2rad(20.0)
    az = np.deg2rad([0.0, 180.0, 90.0, 270.0])
    e = np.stack([np.sin(angle) * np.cos(az), np.sin(angle) * np.sin(az),
                  -np.full(4, np.cos(angle))], axis=1)      # a downward Janus head
    ranges = np.arange(1.0, 11.0)
    pos = e[:, None, :] * (ranges / np.cos(angle))[None, :, None]
    flow = np.array([0.3, -0.2, 0.0])                          # head frame, m/s
    beams = np.repeat((e @ flow)[:, None], ranges.size, axis=1)
    ping = make_cloud(Header(), {'x': pos[..., 0].astype(np.float32),
                                 'y': pos[..., 1].astype(np.float32),
                                 'z': pos[..., 2].astype(np.float32),
                                 'velocity': beams.astype(np.float32)})
    profile = monitor.raw_profile_from_ping(ping, T0)
    assert profile.valid.all() and np.allclose(profile.z, -ranges, atol=1e-4)
    assert np.allclose(profile.u, 0.3, atol=1e-5) and np.allclose(profile.v, -0.2, atol=1e-5)
    bad = make_cloud(Header(), {'x': np.zeros((2, 3), np.float32)})
    assert 'unreadable' in monitor.raw_profile_from_ping(bad, T0).note


def test_render_text_shows_every_part():
    pytest.importorskip('sensor_msgs')
    from std_msgs.msg import Header

    from wavebias_ros.ros.wire.messages import ns_to_stamp
    from wavebias_ros.ros.wire.pointcloud import make_cloud
    topics = ['imu/data_raw', 'wavebias/sea_state', 'pressure',
              'wavebias/profile/attitude_corrected']
    model = MonitorModel(topics)
    for i in range(100):
        stamp = T0 + i * S // 50
        model.receive('imu/data_raw', stamp + 2_000_000, stamp, 'imu_link', i + 1)
    model.receive('wavebias/sea_state', T0 + 2 * S, T0 + 2 * S, '', None, _sea_state(T0 + 2 * S))
    z = -np.arange(1.0, 13.0, dtype=np.float32)
    cloud = make_cloud(Header(stamp=ns_to_stamp(T0)), {
        'z': z, 'u': np.full(12, 0.05, np.float32), 'v': np.full(12, -0.02, np.float32),
        'valid': np.ones(12, np.uint8), 'reference': np.zeros(12, np.uint8)})
    model.receive('wavebias/profile/attitude_corrected', T0 + S, T0, 'enu', None, cloud)
    model.clock = 'sim'
    snap = model.snapshot(T0 + 2 * S, elapsed_s=1.5)
    text = render_text(snap, width=120)
    assert 'sim time 2026-06-01 00:00:02 UTC' in text
    imu_row = next(line for line in text.splitlines() if line.startswith('imu/data_raw'))
    assert imu_row.split()[2:5] == ['100', '50', '2.0']        # msgs, rate, latency
    assert 'waiting' in next(line for line in text.splitlines() if line.startswith('pressure'))
    assert 'Hs 2.03 m   Tp 9.1 s   from 270 deg (peak), 268 deg (mean), spread 30 deg' in text
    assert 'Stokes drift 1.23 cm/s towards 90 deg (east 1.23, north 0.00)' in text
    assert 'gamma hydrostatic' in text and 'quality 0.90' in text
    assert '(no diagnostics yet)' in text
    assert 'a = wavebias/profile/attitude_corrected, relative, 12/12 cells, age 1.0 s' in text
    plot = [row.replace('(no data)', '') for row in _plot_rows(text)]
    assert sum(row.count('a') for row in plot) == 24         # 12 rows, in the u and v plots


# ------------------------------------------------------------------ against a replay

@pytest.fixture(scope='module')
def processed_bag(tmp_path_factory):
    """The first 150 s of bags/default.mcap, processed by the suite (inputs + outputs)."""
    from wavebias_ros.ros.bag.bagfile import BagReader, BagWriter
    from wavebias_ros.ros.nodes.suite import process_bag
    folder = tmp_path_factory.mktemp('monitor')
    head = folder / 'head.mcap'
    reader = BagReader(BAG)
    with BagWriter(head) as writer:
        for topic, type_name in reader.topics().items():
            writer.add_topic(topic, type_name, reader.qos_profiles_yaml(topic))
        t0 = None
        for rec in reader.records():
            t0 = rec.log_time_ns if t0 is None else t0
            if rec.log_time_ns - t0 > 150 * S:
                break
            writer.write(rec.topic, rec.data, rec.log_time_ns, rec.publish_time_ns)
    params = folder / 'params.yaml'
    params.write_text(PARAMS)
    out = folder / 'processed.mcap'
    process_bag(head, out, params)
    return out


def test_monitor_headless_during_a_replay(ros_context, processed_bag):
    from wavebias_ros.ros.nodes import graph
    from wavebias_ros.cli import monitor as monitor_command
    from wavebias_ros.ros.bag.replay import Player

    from wavebias_ros.ros.bag.flow_control import FlowControl

    # The monitor times each arrival on its node's clock, the player's /clock. Played freely,
    # a busy machine lets the monitor take data ahead of the /clock before it and the rates
    # come out wrong; so the player goes in lockstep with the monitor (flow control, a window
    # of one): each message only once the monitor has counted the previous ones and its clock
    # shows the player's last /clock. A slow machine then replays slower, never differently.
    flow = FlowControl(window=1)
    player = Player(ros_context.create_node('player'), processed_bag, rate=20.0, flow=flow)
    ros_context.spin_in_background(ros_context.create_executor(nodes=[player.node]), 'player')
    node = ros_context.create_node('monitor')
    model = MonitorModel(monitor_command.default_topics())
    subscriber = monitor_command.MonitorSubscriber(node, model)     # sim time: auto
    ros_context.spin_in_background(ros_context.create_executor(nodes=[node]), 'monitor')
    watched = [t for t in model.topics if t in player.publishers]

    class Taken:                        # what the monitor has counted, and its clock
        def get(self, topic, default=0):
            if topic == '/clock':
                n = player.clock_published
                last = player._last_clock_ns
                return n if last is None or node.get_clock().now().nanoseconds >= last else n - 1
            stats = model.topics.get(topic)
            return default if stats is None else stats.count
    flow.add_consumer('monitor', Taken(), watched + ['/clock'])

    def connected():
        subscriber.refresh()
        return model.clock == 'sim' and all(
            player.publishers[t].get_subscription_count() for t in watched)
    assert graph.wait_for(connected, timeout=10.0, step=0.1)
    assert model.clock == 'sim'                     # the player's /clock was found

    out = io.StringIO()
    start = time.monotonic()
    player.start()

    def enough():
        # the sea state alone is not enough: the ping after the first spectrum waits for its
        # bias prediction, so on a loaded machine the latest bias-corrected profile can still
        # be the flagged one of the ping before; stop once it holds valid cells
        bias = model.topics['wavebias/profile/bias_corrected']
        seen_enough = time.monotonic() - start > 4.0 and model.sea_state is not None and \
            bias.count > 60
        if seen_enough:
            latest = model.snapshot(subscriber.now_ns()).profiles.get('bias_corrected')
            seen_enough = latest is not None and bool(latest.valid.any())
        return seen_enough or player.done
    monitor_command.watch(subscriber, monitor_command.plain_printer(out, 120), 4.0,
                          duration=90.0, should_stop=enough)   # a bound: it stops at enough
    player.stop()
    text = out.getvalue()
    last = text[text.rindex('--- wavebias monitor'):]
    print(last)
    assert text.count('--- wavebias monitor') >= 10
    assert 'sim time 2026-06-01 00:0' in last
    rows = _topic_rows(last)
    assert _rate(rows['imu/data_raw']) == pytest.approx(50.0, rel=0.2)     # bag time
    assert _rate(rows['adcp/pings']) == pytest.approx(1.0, rel=0.2)
    assert _rate(rows['wavebias/attitude']) == pytest.approx(10.0, rel=0.2)
    assert _rate(rows['wavebias/profile/bias_corrected']) == pytest.approx(1.0, rel=0.2)
    assert rows['pressure'][2] == 'waiting'         # not in this bag
    assert rows['imu/data_raw'][0] == '1'           # one publisher: the player
    for name in ('wavebias/ahrs_node', 'wavebias/spectrum_node', 'wavebias/correction_node'):
        assert any(line.startswith(name) for line in last.splitlines()), name
    hs, tp = (float(x) for x in re.search(r'^Hs (\S+) m   Tp (\S+) s', last, re.M).groups())
    assert 0.5 < hs < 4.0 and 4.0 < tp < 20.0
    assert re.search(r'^Stokes drift \d+\.\d\d cm/s towards \d+ deg', last, re.M)
    plot = _plot_rows(last)
    assert len(plot) == monitor.PLOT_HEIGHT
    assert sum(row.count('x') for row in plot) >= monitor.PLOT_HEIGHT    # raw, every row
    assert sum(row.count('b') + row.count('*') for row in plot) >= monitor.PLOT_HEIGHT
    # the legend counts the valid cells of the latest ping: all 30 nearly always, but a ping now
    # and then has a cell without a solution (about 1% of the default bag's pings have fewer than
    # 30), and whichever ping comes last is counted
    cells = {k: int(n) for k, n in re.findall(
        r'^(a|b) = wavebias/profile/\w+, relative, (\d+)/30 cells', last, re.M)}
    assert set(cells) == {'a', 'b'} and min(cells.values()) >= 28, cells
    assert 'error:' not in text


def _topic_rows(text):
    """{topic: [pubs, msgs, rate, ...]} from a plain snapshot's topic table."""
    lines = text.splitlines()
    first = lines.index('topics') + 3
    rows = {}
    for line in lines[first:]:
        if not line.strip():
            break
        name, *cells = line.split()
        rows[name] = cells
    return rows


def _rate(cells):
    return float(cells[2])


def _plot_rows(text):
    """The grid rows of the profile plots (the lines with a z axis '|')."""
    return [line for line in text.splitlines() if '|' in line and not line.startswith('-')]


def _diagnostic_array(stamp, name, level, values):
    """A DiagnosticArray look-alike with one status (plain data, no ROS)."""
    kvs = [SimpleNamespace(key=k, value=v) for k, v in values.items()]
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=stamp // S, nanosec=stamp % S)),
        status=[SimpleNamespace(name=name, level=level, message='ok', values=kvs)])


def _diagnostics(name, level, stamp):
    return _diagnostic_array(stamp, name, level, {'received': '7', 'dropped': '0'})


def _sea_state(stamp):
    values = {'hs_m': '2.03', 'tp_s': '9.1', 'peak_direction_deg': '270',
              'mean_direction_deg': '268', 'spread_deg': '30',
              'stokes_surface_east_mps': '0.0123', 'stokes_surface_north_mps': '0',
              'gamma': 'hydrostatic', 'quality': '0.9'}
    return _diagnostic_array(stamp, 'wavebias: sea state', b'\x00', values)


# ------------------------------------------------------------------ the command

MONITOR = ('import sys, argparse; from wavebias_ros.cli import monitor as m; '
           'p = argparse.ArgumentParser(); m.add_arguments(p); '
           'sys.exit(m.run(p.parse_args(sys.argv[1:])))')


def _monitor_process(domain, *argv):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.Popen([sys.executable, '-c', MONITOR, *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def test_command_ends_after_duration_and_on_sigint():
    from wavebias_ros.ros.nodes import graph
    domain = graph.unique_domain_id()
    try:
        timed = _monitor_process(domain, '--duration', '2', '--headless', '--rate', '2')
        endless = _monitor_process(domain, '--rate', '4')        # stdout a pipe: plain
        try:
            out, err = timed.communicate(timeout=20.0)
            ready, _, _ = select.select([endless.stdout], [], [], 20.0)
            assert ready, 'wavebias monitor printed nothing within 20 s'
            time.sleep(0.5)
            endless.send_signal(signal.SIGINT)
            t = time.monotonic()
            out2, err2 = endless.communicate(timeout=10.0)
            stop_s = time.monotonic() - t
        finally:
            for proc in (timed, endless):
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    finally:
        graph.release_domain_id(domain)
    assert timed.returncode == 0, err
    assert 4 <= out.count('--- wavebias monitor at') <= 6, out      # 0, 0.5, ... 2.0 s
    assert 'imu/data_raw' in out and 'waiting' in out and 'Traceback' not in err
    assert endless.returncode == 0, err2
    assert out2.startswith('--- wavebias monitor at') and 'Traceback' not in err2
    assert stop_s < 5.0


def test_command_fits_the_cli_and_rejects_bad_arguments(monkeypatch, capsys):
    code = ('import sys, wavebias_ros.cli.monitor as m; '
            'assert "rclpy" not in sys.modules and "rich" not in sys.modules; '
            'assert isinstance(m.HELP, str) and callable(m.add_arguments) and callable(m.run)')
    subprocess.run([sys.executable, '-c', code], check=True)
    from wavebias_ros import cli
    monkeypatch.setitem(cli.COMMANDS, 'monitor', 'wavebias_ros.cli.monitor')
    args = cli.build_parser().parse_args(['monitor', '--plain', '--duration', '3',
                                          '--topics', 'adcp/pings', '/clock'])
    assert args.headless and args.duration == 3.0 and args.topics == ['adcp/pings', '/clock']
    assert args.use_sim_time == 'auto' and args.rate == 2.0
    from wavebias_ros.cli import monitor as monitor_command
    parser = argparse.ArgumentParser()
    monitor_command.add_arguments(parser)
    assert monitor_command.run(parser.parse_args(['--rate', '0'])) == 2
    assert '--rate must be > 0' in capsys.readouterr().err
