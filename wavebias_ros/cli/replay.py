"""``wavebias replay``: replay a rosbag2/MCAP bag onto a ROS 2 graph (like ``ros2 bag
play``), optionally recording what is published (like ``ros2 bag record``) in the same
process.

Sub-command module of `wavebias_ros.cli` (``HELP``, ``add_arguments``, ``run``); rclpy is
imported only inside `run`. Conventions: those of `replay.Player` and `record.Recorder`
(raw bytes, reliable keep-last QoS, ``/clock`` with the bag time). A progress line
(percent, messages, elapsed) goes to stderr -- rewritten in place on a terminal, one line
every 5 s otherwise. Ctrl-C (SIGINT) or SIGTERM stops playing, closes the recording (a
valid bag) and exits with status 130 (143 for SIGTERM). Exit status otherwise: 0 done,
1 playing failed, or the nodes or the recording missed messages (each an error line),
2 bad arguments or an unreadable bag.

The player is flow-controlled (`flow_control.FlowControl`): it waits for the nodes and the
recorder of this process, so none of them misses a message whatever the machine's speed, and
it prints the rate it reached.
"""
import argparse
import math
import sys
import time
from typing import Optional, Sequence

from ..ros.wire.topics import CLOCK, DIAGNOSTICS

HELP = ('replay a rosbag2/MCAP bag onto the ROS 2 graph (like ros2 bag play), '
        'optionally recording it')

EPILOG = """\
examples:
  wavebias replay bags/run1.mcap
  wavebias replay bags/run1 --rate 4 --topics /adcp/cloud /imu/data
  wavebias replay bags/run1.mcap --rate 0 --record /tmp/out.mcap --domain-id 42
"""


def add_arguments(parser):
    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument('bag', metavar='BAG', help='.mcap file or rosbag2 bag folder')
    parser.add_argument('--rate', type=float, default=1.0, metavar='R',
                        help='playback rate relative to real time (default 1; 0 = as fast as '
                             'possible, in order)')
    parser.add_argument('--record', metavar='OUT',
                        help='record the replayed topics (and /clock) into OUT (.mcap file, '
                             'or a rosbag2 folder for any other name)')
    parser.add_argument('--topics', nargs='+', metavar='T',
                        help='replay only these topics (default: all; give BAG before --topics)')
    parser.add_argument('--domain-id', type=int, default=None, metavar='N',
                        help='ROS domain id (default: $ROS_DOMAIN_ID, else 0)')
    parser.add_argument('--no-clock', action='store_true',
                        help='do not publish /clock with the bag time')
    parser.add_argument('--loop', action='store_true', help='replay again and again until Ctrl-C')
    parser.add_argument('--delay', type=float, default=0.0, metavar='S',
                        help='wait S seconds before playing, so subscribers can connect')
    parser.add_argument('--wait-timeout', type=float, default=5.0, metavar='S',
                        help='with --record: at most S seconds to wait for the recorder to '
                             'connect before playing, and for the last messages to arrive')
    parser.add_argument('--with-nodes', action='store_true',
                        help='also run the three wavebias nodes in this process on the replayed '
                             'data (use_sim_time, reliable inputs); with --record their outputs '
                             'are recorded too')
    parser.add_argument('--params-file', metavar='YAML',
                        help='with --with-nodes: ROS 2 parameters file for the nodes')
    parser.add_argument('--clock-rate', type=float, default=100.0, metavar='HZ',
                        help='/clock messages per second of bag time (default 100)')
    parser.add_argument('--no-flow-control', action='store_true',
                        help='publish at --rate whatever the subscribers take (messages may be lost)')
    parser.add_argument('--ack-window', type=int, default=100, metavar='N',
                        help='every N messages on a topic, wait until the reliable subscribers of other '
                             'processes have acknowledged them (0: never; default 100)')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help="rclpy executor of this process's nodes (default: events)")
    parser.add_argument('--quiet', '-q', action='store_true', help='no progress line')


class _Progress:
    def __init__(self, player, stream=None, enabled=True):
        self.player = player
        self.total = player.total
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.tty = bool(getattr(stream, 'isatty', lambda: False)())
        self.start = time.monotonic()
        self.last = -math.inf
        self.drawn = False

    def line(self, fraction, sent):
        elapsed = time.monotonic() - self.start
        if self.player.loop:
            return (f'replay loop {self.player.loops + 1} {100.0 * fraction:5.1f}%  '
                    f'{sent} msgs  {elapsed:6.1f} s elapsed')
        return (f'replay {100.0 * fraction:5.1f}%  {sent}/{self.total} msgs  '
                f'{elapsed:6.1f} s elapsed')

    def __call__(self, fraction, sent):
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            self.stream.write('\r' + self.line(fraction, sent))
            self.stream.flush()
            self.drawn = True
        elif now - self.last >= 5.0:
            self.last = now
            self.stream.write(self.line(fraction, sent) + '\n')
            self.stream.flush()

    def finish(self, fraction, sent, note=''):
        if not self.enabled:
            return
        prefix = '\r' if self.tty and self.drawn else ''
        self.stream.write(prefix + self.line(fraction, sent) + (f'  {note}' if note else '') + '\n')
        self.stream.flush()


def _error(msg):
    print(f'wavebias replay: error: {msg}', file=sys.stderr)
    return 2


class _Interrupts:
    """While active, SIGINT and SIGTERM raise KeyboardInterrupt in the main thread (even
    if the process was started with SIGINT ignored, as background jobs of a
    non-interactive shell are), remembering which signal came; handlers are restored on
    exit."""

    def __init__(self):
        self.signum = None
        self._saved = {}

    def _handler(self, signum, frame):
        self.signum = signum
        raise KeyboardInterrupt

    def __enter__(self):
        import signal
        import threading
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._saved[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        import signal
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)
        return False


def _drain(suite_nodes, timeout):
    """Wait until the nodes have stopped receiving and their worker threads are done."""
    container = suite_nodes[0].container
    last = None
    quiet_since = time.monotonic()
    deadline = time.monotonic() + max(timeout, 1.0) * 6
    while time.monotonic() < deadline:
        now = tuple(sn.processor.counts['received'] for sn in suite_nodes)
        if now != last or container.busy():
            last, quiet_since = now, time.monotonic()
        elif time.monotonic() - quiet_since > 0.5:
            return
        time.sleep(0.02)


def run(args):
    """The command line's adapter: the parsed arguments -> `replay`."""
    return replay(args.bag, rate=args.rate, record=args.record, topics=args.topics,
                  domain_id=args.domain_id, clock=not args.no_clock, loop=args.loop,
                  delay=args.delay, wait_timeout=args.wait_timeout, with_nodes=args.with_nodes,
                  params_file=args.params_file, clock_rate=args.clock_rate,
                  flow_control=not args.no_flow_control, ack_window=args.ack_window,
                  executor=args.executor, quiet=args.quiet)


def replay(bag: str, *, rate: float = 1.0, record: Optional[str] = None,
           topics: Optional[Sequence[str]] = None, domain_id: Optional[int] = None,
           clock: bool = True, loop: bool = False, delay: float = 0.0, wait_timeout: float = 5.0,
           with_nodes: bool = False, params_file: Optional[str] = None, clock_rate: float = 100.0,
           flow_control: bool = True, ack_window: int = 100, executor: str = 'events',
           quiet: bool = False) -> int:
    """Replay ``bag`` (an .mcap file or a rosbag2 folder) onto a ROS 2 graph; returns the
    exit status (0 done; 1 playing failed or messages were missed; 2 bad arguments or an
    unreadable bag; 130/143 interrupted by SIGINT/SIGTERM).

    Each keyword is the option of the same name (``--rate``, ``--record``, ...); ``clock``
    and ``flow_control`` are the opposites of ``--no-clock`` and ``--no-flow-control``.
    """
    with _Interrupts() as interrupts:
        return _replay(interrupts, bag, rate, record, topics, domain_id, clock, loop, delay,
                       wait_timeout, with_nodes, params_file, clock_rate, flow_control,
                       ack_window, executor, quiet)


def _replay(interrupts, bag, rate, record, topics, domain_id, clock, loop, delay, wait_timeout,
            with_nodes, params_file, clock_rate, flow_control, ack_window, executor, quiet):
    import logging
    import signal
    import threading

    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from ..ros.bag.bagfile import BagError, BagReader
    from ..ros.bag.flow_control import FlowControl
    from ..ros.nodes.node import make_executor, spin
    from ..ros.bag.record import Recorder
    from ..ros.bag.replay import Player

    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.WARNING, format='wavebias replay: %(message)s')
    if rate < 0 or math.isnan(rate):
        return _error(f'--rate must be >= 0, got {rate}')
    if domain_id is not None and not 0 <= domain_id <= 232:
        return _error(f'--domain-id must be in 0..232, got {domain_id}')
    if clock_rate <= 0:
        return _error(f'--clock-rate must be > 0, got {clock_rate}')
    node_params = None
    if with_nodes:
        from ..ros.nodes.processor import ParameterError
        from ..ros.nodes.suite import load_params_file
        try:
            node_params = load_params_file(params_file)
        except ParameterError as exc:
            return _error(str(exc))
    try:
        reader = BagReader(bag)
    except BagError as exc:
        return _error(str(exc))

    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    nodes, ex, spin_thread = [], None, None
    stop_spin = threading.Event()
    player = recorder = progress = None
    status = 0
    try:
        node = rclpy.create_node('wavebias_replay', context=ctx)
        nodes.append(node)
        flow = FlowControl(ack_window=ack_window) if flow_control else None
        try:
            player = Player(node, reader, rate=rate, topics=topics,
                            publish_clock=clock, loop=loop,
                            clock_rate_hz=clock_rate, flow=flow)
        except ValueError as exc:
            return _error(str(exc))
        progress = _Progress(player, enabled=not quiet)
        player.progress = progress
        suite_nodes = []
        if node_params is not None:
            from ..ros.nodes.processor import ParameterError
            from ..ros.nodes.suite import start_suite
            try:
                suite_nodes = start_suite(ctx, node_params, composed=True, use_sim_time=True,
                                          input_reliability='reliable')
            except ParameterError as exc:
                return _error(str(exc))
            nodes.extend(suite_nodes)
            container = suite_nodes[0].container
            if flow is not None:
                flow.add_consumer('the nodes', container.taken, container.taken, ordered=True,
                                  busy=container.busy)
        if record:
            rnode = rclpy.create_node('wavebias_record', context=ctx)
            nodes.append(rnode)
            types = dict(player.topics)
            for sn in suite_nodes:
                types.update(sn.processor.OUTPUTS)
                types.setdefault(DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray')
            if clock and CLOCK not in types:
                types[CLOCK] = 'rosgraph_msgs/msg/Clock'
            try:
                recorder = Recorder(rnode, record, types)
            except BagError as exc:
                return _error(str(exc))
            if flow is not None:
                played = [t for t in types if t in player.topics or t == CLOCK]
                flow.add_consumer('the recorder', recorder.counts, played)
                for sn in suite_nodes:
                    flow.add_relay(sn.published, recorder.counts, sn.processor.OUTPUTS)
        # One thread spins every node (the player publishes from its own thread)
        ex = make_executor(executor, context=ctx)
        for n in nodes:
            ex.add_node(n)
        spin_thread = threading.Thread(target=spin, args=(ex, ctx, stop_spin, 0.05),
                                       name='wavebias-replay-spin', daemon=True)
        spin_thread.start()
        if recorder is not None:
            if not (player.wait_for_subscribers(timeout=wait_timeout) and
                    recorder.wait_for_publishers(timeout=wait_timeout)):
                print('wavebias replay: error: the recorder did not connect to every topic '
                      f'within {wait_timeout} s', file=sys.stderr)
                return 1
        if suite_nodes:
            played = {t.lstrip('/') for t in player.topics}
            for sub in container.subscriptions:
                deadline = time.monotonic() + wait_timeout
                while sub.topic_name.lstrip('/') in played and sub.get_publisher_count() == 0:
                    if time.monotonic() > deadline:
                        print(f'wavebias replay: error: the nodes did not connect to {sub.topic_name} '
                              f'within {wait_timeout} s', file=sys.stderr)
                        return 1
                    time.sleep(0.01)
        if delay > 0:
            time.sleep(delay)
        progress.start = time.monotonic()
        player.start()
        while not player.wait(0.1):
            pass
        if suite_nodes:
            _drain(suite_nodes, wait_timeout)
        achieved = player.achieved_rate
        reached = '' if achieved is None else f'  at {achieved:.2f}x real time'
        if player.error is not None:
            progress.finish(player.fraction, player.sent, 'FAILED')
            print(f'wavebias replay: error: {player.error}', file=sys.stderr)
            status = 1
        else:
            progress.finish(player.fraction, player.sent, 'done' + reached)
        if flow is not None and not quiet:
            print(f'wavebias replay: flow control waited {flow.waits} times, {flow.wait_s:.1f} s in all'
                  + (f'; {flow.ack_timeouts} acknowledgement time-outs' if flow.ack_timeouts else ''),
                  file=sys.stderr)
        missed = {}
        if suite_nodes:
            lost = {t: player.sent_by_topic.get(t, 0) - container.taken.get(t.lstrip('/'), 0)
                    for t in player.sent_by_topic if t.lstrip('/') in container.taken}
            lost = {t: n for t, n in lost.items() if n}
            if lost:
                missed['the nodes'] = lost
        if recorder is not None:
            expected = dict(player.sent_by_topic)
            if player.clock_published:
                expected[CLOCK] = player.clock_published
            for sn in suite_nodes:
                for topic, n in sn.published.items():
                    expected[topic] = expected.get(topic, 0) + n

            def complete():
                return all(recorder.counts.get(t, 0) >= n for t, n in expected.items())
            deadline = time.monotonic() + wait_timeout
            while not complete() and time.monotonic() < deadline:
                time.sleep(0.01)
            lost = {t: n - recorder.counts.get(t, 0) for t, n in expected.items()
                    if recorder.counts.get(t, 0) < n}
            if lost:
                missed['the recorder'] = lost
        for who, lost in missed.items():
            total = sum(lost.values())
            print(f'wavebias replay: error: {who} missed {total} messages: {lost}', file=sys.stderr)
            status = status or 1
    except KeyboardInterrupt:
        if player is not None:
            player.stop()
            if progress is not None:
                progress.finish(player.fraction, player.sent, 'interrupted')
        status = 128 + (interrupts.signum or signal.SIGINT)     # 130 for Ctrl-C
    finally:
        if recorder is not None:
            path = recorder.stop()
            if not quiet:
                print(f'wavebias replay: recorded {recorder.message_count} messages into '
                      f'{path}', file=sys.stderr)
        if player is not None:
            player.stop()
        stop_spin.set()
        if spin_thread is not None:
            spin_thread.join(5.0)
        if ex is not None:
            ex.shutdown()
        for n in nodes:
            close = getattr(getattr(n, 'processor', None), 'close', None)
            if close is not None:
                close()
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        ctx.try_shutdown()
    return status
