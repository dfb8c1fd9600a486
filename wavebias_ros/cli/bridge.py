"""``wavebias bridge``: a Foxglove WebSocket server for the topics of the live graph.

Sub-command module of `wavebias_ros.cli` (``HELP``, ``add_arguments``, ``run``); rclpy and
foxglove are imported only inside `run`. Conventions: those of `bridge.FoxgloveBridge`
(raw CDR forwarded unchanged with ros2msg schemas, the docs/interfaces.md topics by
default, new topics picked up as they appear). The server listens on 127.0.0.1 unless
``--host`` says otherwise; it has no authentication. Ctrl-C stops it. Exit status: 0
stopped, 2 bad arguments or the address cannot be listened on.
"""
import argparse
import sys
from typing import Optional, Sequence

from ..ros.tools.bridge import DEFAULT_HOST, DEFAULT_PORT

HELP = 'serve the live topics to the Foxglove app (Foxglove WebSocket server, Ctrl-C to stop)'

EPILOG = """\
examples:
  wavebias bridge                                  # ws://127.0.0.1:8765, the suite's topics
  wavebias bridge --port 8766 --topics wavebias/attitude wavebias/diagnostics
  wavebias bridge -- -r __ns:=/vehicle1            # the suite's topics under /vehicle1
then in the Foxglove app: Open connection -> Foxglove WebSocket -> ws://127.0.0.1:8765,
and Layout -> Import from file -> config/foxglove_layout.json.
The server has no authentication: to watch from another machine, forward the port over
SSH (ssh -L 8765:127.0.0.1:8765 HOST) rather than listening on --host 0.0.0.0.
"""


def add_arguments(parser):
    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument('--host', default=DEFAULT_HOST, metavar='ADDR',
                        help=f'address to listen on (default {DEFAULT_HOST}: this machine only; '
                             '0.0.0.0 exposes every topic, unauthenticated, to the network)')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT, metavar='N',
                        help=f'TCP port to listen on (default {DEFAULT_PORT}; 0 = any free port)')
    parser.add_argument('--topics', nargs='+', metavar='T',
                        help='bridge these topics (relative names take the namespace; default: '
                             'the topics of docs/interfaces.md), as they appear on the graph')
    parser.add_argument('--all-topics', action='store_true',
                        help='bridge every topic of the graph (overrides --topics)')
    parser.add_argument('--discovery-period', type=float, default=1.0, metavar='S',
                        help='look for new topics on the graph every S seconds (default 1)')
    parser.add_argument('ros_args', nargs='*', metavar='ROS_ARG',
                        help='further ROS arguments after "--", e.g. -- -r __ns:=/vehicle1')


def _error(msg):
    print(f'wavebias bridge: error: {msg}', file=sys.stderr)
    return 2


def run(args):
    """The command line's adapter: the parsed arguments -> `bridge`."""
    return bridge(args.host, args.port, topics=args.topics, all_topics=args.all_topics,
                  discovery_period=args.discovery_period, ros_args=args.ros_args)


def bridge(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, topics: Optional[Sequence[str]] = None,
           all_topics: bool = False, discovery_period: float = 1.0, ros_args: Sequence[str] = ()) -> int:
    """Serve the graph's topics to Foxglove on ws://host:port until Ctrl-C; returns the exit
    status (2 for a bad argument or a port in use)."""
    import logging

    from ..ros.tools.bridge import BridgeError, check_host, check_port

    try:
        check_host(host, '--host')
        check_port(port, '--port')
    except ValueError as exc:
        return _error(str(exc))
    if not discovery_period > 0:
        return _error(f'--discovery-period must be > 0, got {discovery_period}')
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format='wavebias bridge: %(message)s')
    logging.getLogger('wavebias_ros.ros.tools.bridge').setLevel(logging.INFO)

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ..ros.nodes.node import make_executor, spin

    from ..ros.tools.bridge import FoxgloveBridge

    rclpy.init(args=['wavebias', '--ros-args', *ros_args])
    node = server = executor = None
    try:
        node = rclpy.create_node('wavebias_bridge')
        try:
            server = FoxgloveBridge(node, host, port, topics,
                                    all_topics=all_topics,
                                    discovery_period=discovery_period)
        except BridgeError as exc:
            return _error(f'{exc}; choose another --port (or --host)')
        except ValueError as exc:
            return _error(f'--{exc}')
        print(f'wavebias bridge: serving on {server.url} (Ctrl-C to stop)', file=sys.stderr)
        executor = make_executor('events')
        executor.add_node(node)
        try:
            spin(executor)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except RuntimeError:
            # Ctrl-C shuts the context down under the executor: a stop, not an error
            if rclpy.ok():
                raise
    finally:
        if executor is not None:
            executor.shutdown()
        if server is not None:
            server.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
