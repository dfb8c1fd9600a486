"""``wavebias replay``: replay a rosbag2/MCAP bag onto a ROS 2 graph (like ``ros2 bag
play``), optionally recording what is published (like ``ros2 bag record``) in the same
process.

Sub-command module of `wavebias_ros.cli` (``HELP``, ``add_arguments``, ``run``); rclpy is
imported only inside `run`. Conventions: those of `replay.Player` and `record.Recorder`
(raw bytes, reliable keep-last QoS, ``/clock`` with the bag time). A progress line
(percent, messages, elapsed) goes to stderr -- rewritten in place on a terminal, one line
every 5 s otherwise. Ctrl-C (SIGINT) or SIGTERM stops playing, closes the recording (a
valid bag) and exits with status 130 (143 for SIGTERM). Exit status otherwise: 0 done,
1 playing failed or the recording missed messages, 2 bad arguments or an unreadable bag.
"""
import argparse
import math
import sys
import time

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


def _start_suite_nodes(ctx, params_by_node):
    """The three wavebias nodes on ``ctx``, on bag time (/clock), with reliable inputs."""
    from rclpy.parameter import Parameter

    from .node import ProcessorNode
    from .suite import processor_classes

    nodes = []
    for cls in processor_classes():
        params = dict(params_by_node.get(cls.NAME, {}))
        params['use_sim_time'] = True
        params['input_reliability'] = 'reliable'
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        nodes.append(ProcessorNode(cls, context=ctx, parameter_overrides=overrides))
    return nodes


def _matched(node, sub):
    return node.count_publishers(sub.topic_name) > 0


def _drain(suite_nodes, timeout):
    """Wait until the nodes have stopped receiving (they work through their queues)."""
    last = None
    quiet_since = time.monotonic()
    deadline = time.monotonic() + max(timeout, 1.0) * 6
    while time.monotonic() < deadline:
        now = tuple(sn.processor.counts['received'] for sn in suite_nodes)
        if now != last:
            last, quiet_since = now, time.monotonic()
        elif time.monotonic() - quiet_since > 1.0:
            return
        time.sleep(0.05)


def run(args):
    with _Interrupts() as interrupts:
        return _run(args, interrupts)


def _run(args, interrupts):
    import logging
    import signal
    import threading

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from .bag import BagError, BagReader
    from .record import Recorder
    from .replay import Player

    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.WARNING, format='wavebias replay: %(message)s')
    if args.rate < 0 or math.isnan(args.rate):
        return _error(f'--rate must be >= 0, got {args.rate}')
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        return _error(f'--domain-id must be in 0..232, got {args.domain_id}')
    node_params = None
    if args.with_nodes:
        from .processor import ParameterError
        from .suite import load_params_file
        try:
            node_params = load_params_file(args.params_file)
        except ParameterError as exc:
            return _error(str(exc))
    try:
        reader = BagReader(args.bag)
    except BagError as exc:
        return _error(str(exc))

    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=args.domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    nodes, executor, spin_thread = [], None, None
    player = recorder = progress = None
    status = 0
    try:
        node = rclpy.create_node('wavebias_replay', context=ctx)
        nodes.append(node)
        try:
            player = Player(node, reader, rate=args.rate, topics=args.topics,
                            publish_clock=not args.no_clock, loop=args.loop)
        except ValueError as exc:
            return _error(str(exc))
        progress = _Progress(player, enabled=not args.quiet)
        player.progress = progress
        suite_nodes = []
        if node_params is not None:
            from .processor import ParameterError
            try:
                suite_nodes = _start_suite_nodes(ctx, node_params)
            except ParameterError as exc:
                return _error(str(exc))
            nodes.extend(suite_nodes)
        if args.record:
            rnode = rclpy.create_node('wavebias_record', context=ctx)
            nodes.append(rnode)
            types = dict(player.topics)
            for sn in suite_nodes:
                types.update(sn.processor.OUTPUTS)
                types.setdefault('wavebias/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')
            if not args.no_clock and '/clock' not in types:
                types['/clock'] = 'rosgraph_msgs/msg/Clock'
            try:
                recorder = Recorder(rnode, args.record, types)
            except BagError as exc:
                return _error(str(exc))
        # One thread is enough (the player publishes from its own thread) and keeps up with
        # far higher rates than rclpy's MultiThreadedExecutor, whose per-callback overhead
        # and GIL contention make the recorder lag.
        executor = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            executor.add_node(n)
        spin_thread = threading.Thread(target=executor.spin, name='wavebias-replay-spin',
                                       daemon=True)
        spin_thread.start()
        if recorder is not None:
            if not (player.wait_for_subscribers(timeout=args.wait_timeout) and
                    recorder.wait_for_publishers(timeout=args.wait_timeout)):
                print('wavebias replay: warning: the recorder did not connect to every topic '
                      f'within {args.wait_timeout} s; some messages may be missed',
                      file=sys.stderr)
        if args.delay > 0:
            time.sleep(args.delay)
        if suite_nodes:
            for sn in suite_nodes:
                for sub in sn.subscriptions:
                    deadline = time.monotonic() + args.wait_timeout
                    while sub.topic_name.lstrip('/') in {t.lstrip('/') for t in player.topics} and \
                            time.monotonic() < deadline and not _matched(sn, sub):
                        time.sleep(0.01)
        progress.start = time.monotonic()
        player.start()
        while not player.wait(0.1):
            pass
        if suite_nodes:
            _drain(suite_nodes, args.wait_timeout)
        if player.error is not None:
            progress.finish(player.fraction, player.sent, 'FAILED')
            print(f'wavebias replay: error: {player.error}', file=sys.stderr)
            status = 1
        else:
            progress.finish(player.fraction, player.sent, 'done')
        if recorder is not None:
            expected = dict(player.sent_by_topic)
            for sn in suite_nodes:
                p = sn.processor
                for topic in p.OUTPUTS:
                    expected[topic] = expected.get(topic, 0) + sn.published.get(topic, 0)

            def complete():
                return all(recorder.counts.get(t, 0) >= n for t, n in expected.items())
            deadline = time.monotonic() + args.wait_timeout
            while not complete() and time.monotonic() < deadline:
                time.sleep(0.01)
            if not complete():
                missing = {t: n - recorder.counts.get(t, 0) for t, n in expected.items()
                           if recorder.counts.get(t, 0) < n}
                print(f'wavebias replay: warning: recording missed messages {missing}',
                      file=sys.stderr)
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
            if not args.quiet:
                print(f'wavebias replay: recorded {recorder.message_count} messages into '
                      f'{path}', file=sys.stderr)
        if player is not None:
            player.stop()
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)
        if spin_thread is not None:
            spin_thread.join(5.0)
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        ctx.try_shutdown()
    return status
