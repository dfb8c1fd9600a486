"""Replay a bag onto an isolated graph and record it back: every message, byte for byte,
per topic in order; /clock; pacing; the ``wavebias replay`` command and its Ctrl-C."""
import argparse
import os
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')
from rclpy.serialization import serialize_message  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from wavebias_ros.ros.nodes import graph  # noqa: E402
from wavebias_ros.ros.bag.bagfile import BagReader, BagWriter  # noqa: E402
from wavebias_ros.ros.wire.messages import ns_to_stamp, stamp_to_ns  # noqa: E402
from wavebias_ros.ros.wire.pointcloud import make_cloud  # noqa: E402
from wavebias_ros.ros.bag.record import Recorder  # noqa: E402
from wavebias_ros.ros.bag.replay import Player  # noqa: E402

T0 = 1_700_000_000_000_000_000
TYPES = {'/imu': 'sensor_msgs/msg/Imu', '/odom': 'nav_msgs/msg/Odometry',
         '/adcp/cloud': 'sensor_msgs/msg/PointCloud2',
         '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}


def write_mixed_bag(path, n=120, dt_ns=10_000_000):
    """~n * 2.5 messages over n * dt of bag time: imu and odom every step, a 4 x 50 cloud
    every 2nd, diagnostics every 10th. Returns {topic: [bytes]} in log-time order."""
    sent = {t: [] for t in TYPES}
    with BagWriter(path, chunk_size=16 * 1024) as w:
        for topic, type_name in TYPES.items():
            w.add_topic(topic, type_name)
        for i in range(n):
            t = T0 + i * dt_ns
            imu = Imu(header=Header(stamp=ns_to_stamp(t), frame_id='imu'))
            imu.angular_velocity.z = 0.1 * i
            odom = Odometry(header=Header(stamp=ns_to_stamp(t + 1), frame_id='odom'))
            odom.pose.pose.position.x = float(i)
            msgs = [('/imu', imu, t), ('/odom', odom, t + 1)]
            if i % 2 == 0:
                msgs.append(('/adcp/cloud', make_cloud(
                    Header(stamp=ns_to_stamp(t + 2), frame_id='adcp'),
                    {'x': np.full((4, 50), i, np.float32), 'y': np.zeros((4, 50), np.float32),
                     'z': -np.tile(np.arange(50, dtype=np.float32), (4, 1))}), t + 2))
            if i % 10 == 0:
                msgs.append(('/diagnostics', DiagnosticArray(
                    header=Header(stamp=ns_to_stamp(t + 3)),
                    status=[DiagnosticStatus(name='adcp', message=f'ok {i}',
                                             values=[KeyValue(key='i', value=str(i))])]),
                    t + 3))
            for topic, msg, ts in msgs:
                raw = serialize_message(msg)
                w.write(topic, raw, ts)
                sent[topic].append(raw)
    return sent


def recorded_by_topic(path):
    out = {}
    for m in BagReader(path).messages():
        out.setdefault(m.topic, []).append(m)
    return out


@pytest.fixture
def mixed_bag(tmp_path):
    path = tmp_path / 'mixed.mcap'
    return path, write_mixed_bag(path)


def _replay_and_record(ctx, bag, out, rate, recorder_topics, multi_threaded=True):
    player_node = ctx.create_node('player')
    recorder_node = ctx.create_node('recorder')
    progress = []
    player = Player(player_node, bag, rate=rate, progress=lambda f, n: progress.append((f, n)))
    recorder = Recorder(recorder_node, out, recorder_topics)
    ex = ctx.create_executor(multi_threaded=multi_threaded, nodes=[player_node, recorder_node])
    ctx.spin_in_background(ex)
    expected_topics = list(TYPES) + ['/clock']
    assert graph.wait_for(lambda: set(recorder.topics) >= set(expected_topics), timeout=5.0)
    assert player.wait_for_subscribers(timeout=5.0), player.subscription_counts()
    assert recorder.wait_for_publishers(timeout=5.0), recorder.publisher_counts()
    t0 = time.monotonic()
    player.start()
    assert player.wait(10.0) and player.error is None
    wall = time.monotonic() - t0
    assert graph.wait_for(
        lambda: all(recorder.counts[t] >= n for t, n in player.sent_by_topic.items()) and
        recorder.counts['/clock'] >= player.clock_published,
        timeout=5.0), (dict(recorder.counts), player.sent_by_topic, player.clock_published)
    recorder.stop()
    player.close()
    return player, recorder, progress, wall


def test_replay_is_recorded_byte_for_byte(ros_context, mixed_bag, tmp_path):
    bag, sent = mixed_bag
    total = sum(len(v) for v in sent.values())
    assert total >= 250
    out = tmp_path / 'recorded.mcap'
    types = dict(TYPES, **{'/clock': 'rosgraph_msgs/msg/Clock'})
    player, recorder, progress, wall = _replay_and_record(ros_context, bag, out, 20.0, types)
    assert player.sent == player.total == total
    assert wall >= (119 * 0.01) / 20 * 0.9          # paced at 20x: >= bag duration / 20

    rec = recorded_by_topic(out)
    assert set(rec) == set(TYPES) | {'/clock'}
    for topic, raws in sent.items():
        assert [m.data for m in rec[topic]] == raws, topic          # all, in order, identical
        assert {m.type_name for m in rec[topic]} == {TYPES[topic]}
    # /clock carried the bag time, monotonically, within the bag's span
    reader = BagReader(out)
    clocks = [stamp_to_ns(reader.deserialize('rosgraph_msgs/msg/Clock', m.data).clock)
              for m in rec['/clock']]
    assert len(clocks) == player.clock_published > 10
    assert clocks == sorted(clocks)
    assert T0 <= clocks[0] and clocks[-1] <= T0 + 119 * 10_000_000 + 3
    # recorded topics carry the publishers' QoS and the type hash, as rosbag2 writes them
    qos = reader.qos_profiles('/imu')[0]
    assert qos['reliability'] == 'reliable' and qos['durability'] == 'volatile'
    assert reader.type_description_hash('/imu').startswith('RIHS01_')
    # receive times as log times, publish (source) times recorded too
    r = next(reader.records(['/imu']))
    assert 0 < r.publish_time_ns <= r.log_time_ns
    # progress: increasing, ends at 100 %
    assert progress[-1] == (1.0, total)
    assert [n for _, n in progress] == sorted(n for _, n in progress)


def test_replay_as_fast_as_possible_with_discovery_recording(ros_context, mixed_bag, tmp_path):
    bag, sent = mixed_bag
    out = tmp_path / 'discovered'                                  # rosbag2 folder
    player, recorder, _, wall = _replay_and_record(ros_context, bag, out, 0, None,
                                                   multi_threaded=False)
    assert wall < 2.0
    rec = recorded_by_topic(out)
    for topic, raws in sent.items():
        assert [m.data for m in rec[topic]] == raws, topic
    assert len(rec['/clock']) == player.clock_published > 0
    assert (out / 'metadata.yaml').is_file()


def test_pacing_follows_the_rate(ros_context, tmp_path):
    path = tmp_path / 'short.mcap'
    write_mixed_bag(path, n=31, dt_ns=10_000_000)                  # 0.3 s of bag time
    node = ros_context.create_node('pacer')
    # never faster than the rate; the upper bounds only catch a player that does not pace at
    # all (a loaded machine is slower, never faster)
    for rate, lo, hi in ((1.0, 0.29, 10.0), (4.0, 0.07, 5.0)):
        player = Player(node, path, rate=rate)
        t0 = time.monotonic()
        assert player.play(timeout=5.0)
        wall = time.monotonic() - t0
        assert lo <= wall <= hi, (rate, wall)
        # /clock between sparse messages is also published while waiting (100 Hz)
        assert player.clock_published >= 0.3 / rate * 100 * 0.5
        player.close()
    with pytest.raises(ValueError):
        Player(node, path, rate=-1)
    with pytest.raises(ValueError, match='not in bag'):
        Player(node, path, topics=['/nope'])


def test_loop_and_stop(ros_context, tmp_path):
    path = tmp_path / 'loop.mcap'
    write_mixed_bag(path, n=10)
    node = ros_context.create_node('looper')
    player = Player(node, path, rate=0, loop=True, topics=['/imu'], publish_clock=False)
    player.start()
    assert graph.wait_for(lambda: player.sent > 35, timeout=5.0)
    player.stop()
    assert player.done and player.loops >= 3 and player.error is None
    assert '/clock' not in player.publishers
    player.close()


def _command_args(argv):
    from wavebias_ros.cli import replay as replay_command
    parser = argparse.ArgumentParser(prog='wavebias replay')
    replay_command.add_arguments(parser)
    return replay_command, parser.parse_args(argv)


def test_replay_command_records_everything(mixed_bag, tmp_path, monkeypatch, capsys):
    bag, sent = mixed_bag
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    out = tmp_path / 'cli.mcap'
    domain = graph.unique_domain_id()
    try:
        cmd, args = _command_args([str(bag), '--rate', '0', '--record', str(out),
                                   '--domain-id', str(domain)])
        assert cmd.run(args) == 0
    finally:
        graph.release_domain_id(domain)
    err = capsys.readouterr().err
    assert '100.0%' in err and f'{sum(map(len, sent.values()))}/' in err
    rec = recorded_by_topic(out)
    for topic, raws in sent.items():
        assert [m.data for m in rec[topic]] == raws
    assert '/clock' in rec

    cmd, args = _command_args([str(tmp_path / 'missing.mcap')])
    assert cmd.run(args) == 2
    assert 'missing.mcap' in capsys.readouterr().err


@pytest.mark.parametrize('signum, status', [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_replay_command_exits_cleanly_on_ctrl_c(mixed_bag, tmp_path, signum, status):
    bag, _ = mixed_bag
    out = tmp_path / 'interrupted.mcap'
    domain = graph.unique_domain_id()
    code = ('import sys; from wavebias_ros.cli.replay import add_arguments, run; '
            'import argparse; p = argparse.ArgumentParser(); add_arguments(p); '
            'sys.exit(run(p.parse_args(sys.argv[1:])))')
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    try:
        proc = subprocess.Popen(
            [sys.executable, '-c', code, str(bag), '--loop', '--rate', '1', '--record', str(out),
             '--domain-id', str(domain)], stderr=subprocess.PIPE, text=True, env=env)
        try:
            # The first progress line (stderr is not a tty: one line, then every 5 s) means
            # the recorder is connected and playing has started.
            ready, _, _ = select.select([proc.stderr], [], [], 10.0)
            assert ready, 'wavebias replay did not start within 10 s'
            first = proc.stderr.readline()
            assert first.startswith('replay loop 1'), first
            time.sleep(0.3)                                        # let it play a bit
            proc.send_signal(signum)
            _, err = proc.communicate(timeout=10.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    finally:
        graph.release_domain_id(domain)
    err = first + err
    assert proc.returncode == status, err
    assert 'interrupted' in err and 'Traceback' not in err
    reader = BagReader(out)                                        # a complete, valid bag
    assert not reader.truncated
    assert reader.message_count() > 0


def test_replay_command_fits_the_cli_registry(monkeypatch, capsys):
    """The module has HELP / add_arguments / run, imports no rclpy at module level, and
    plugs into wavebias_ros.cli.COMMANDS as 'replay'."""
    code = ('import sys, wavebias_ros.cli.replay as m; '
            'assert "rclpy" not in sys.modules, "rclpy imported"; '
            'assert isinstance(m.HELP, str) and callable(m.add_arguments) and callable(m.run)')
    subprocess.run([sys.executable, '-c', code], check=True)
    from wavebias_ros import cli
    monkeypatch.setitem(cli.COMMANDS, 'replay', 'wavebias_ros.cli.replay')
    args = cli.build_parser().parse_args(['replay', 'x.mcap', '--rate', '2', '--topics', '/a',
                                          '/b', '--no-clock', '--domain-id', '7'])
    assert (args.bag, args.rate, args.topics, args.no_clock, args.domain_id) == \
        ('x.mcap', 2.0, ['/a', '/b'], True, 7)
    with pytest.raises(SystemExit):
        cli.main(['replay', '--help'])
    assert 'rosbag2' in capsys.readouterr().out


def test_flow_control_keeps_a_slow_subscriber_whole(ros_context, tmp_path):
    """A subscriber that takes 2 ms a message behind a queue of 5, fed as fast as possible:
    with flow control it gets every message, in order; the player's pace is the subscriber's.
    Without it, the queue overflows (the player does not wait)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from wavebias_ros.ros.bag.flow_control import FlowControl
    from wavebias_ros.ros.nodes.node import make_executor, spin
    import threading

    path = tmp_path / 'imu.mcap'
    sent = write_mixed_bag(path, n=400, dt_ns=1_000_000)['/imu']
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)

    def run(flow):
        node = ros_context.create_node(f'slow_{flow is not None}')
        got, taken = [], {'/imu': 0}

        def slow(raw):
            time.sleep(0.002)
            got.append(raw)
            taken['/imu'] += 1
        sub = node.create_subscription(Imu, '/imu', slow, qos, raw=True)
        if flow is not None:
            flow.add_consumer('slow', taken, ['/imu'])
        player = Player(node, path, rate=0, topics=['/imu'], publish_clock=False, flow=flow,
                        qos_overrides={'/imu': qos})
        ex = make_executor('events', context=ros_context)
        ex.add_node(node)
        stop = threading.Event()
        th = threading.Thread(target=spin, args=(ex, ros_context, stop, 0.05), daemon=True)
        th.start()
        try:
            assert player.wait_for_subscribers(timeout=30.0)
            assert graph.wait_for(lambda: sub.get_publisher_count() > 0, timeout=30.0)
            assert player.play(timeout=120.0)
            graph.wait_for(lambda: len(got) >= len(sent), timeout=10.0 if flow is not None else 2.0)
        finally:
            stop.set()
            th.join(5.0)
            ex.shutdown()
        return got, player
    got, player = run(FlowControl(window=3))
    assert got == sent                                  # all of them, in order
    assert player.achieved_rate is not None and player.flow.missing() == {}
    got, _ = run(None)
    assert len(got) < len(sent)                         # what flow control prevents


def test_flow_control_orders_topics_and_waits_for_busy_work():
    """Before a message on another topic of an ordered consumer, everything sent to it must be
    taken and nothing of it busy; within a topic up to `window` messages may be in flight."""
    from wavebias_ros.ros.bag.flow_control import FlowControl

    flow = FlowControl(window=3)
    taken = {'imu': 0, 'mag': 0}
    busy = [False]
    flow.add_consumer('suite', taken, ['imu', 'mag'], ordered=True, busy=lambda: busy[0])
    assert flow._clear(flow.sent, switch=False)
    for _ in range(3):
        flow.published('/imu')                          # '/imu' and 'imu': one topic
    assert not flow._clear(flow.sent, switch=False)     # a window of 3 in flight
    taken['imu'] = 1
    assert flow._clear(flow.sent, switch=False)
    assert not flow._clear(flow.sent, switch=True)      # 'mag' next: 'imu' not all taken
    taken['imu'] = 3
    assert flow._clear(flow.sent, switch=True)
    busy[0] = True
    assert not flow._clear(flow.sent, switch=False)     # a worker thread still computes
    busy[0] = False
    flow.published('mag')
    assert flow.missing() == {'suite': {'mag': 1}}


def test_flow_control_gives_up_on_a_subscriber_that_takes_nothing():
    """A consumer that stops taking messages ends the wait with a reason, never a hang."""
    from wavebias_ros.ros.bag.flow_control import FlowControl

    flow = FlowControl(window=2, stall_s=1.5)
    flow.add_consumer('gone', {'imu': 0}, ['imu'])
    flow.published('imu')
    flow.published('imu')
    t0 = time.monotonic()
    assert flow.wait('imu') is False
    assert time.monotonic() - t0 >= 1.5
    assert 'took nothing' in flow.stalled and "'imu': 2" in flow.stalled
