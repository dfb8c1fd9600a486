"""``wavebias run``: the three nodes on the live graph, in one process (composed, the default)
or each in its own (``--processes``)."""
from typing import Optional, Sequence

HELP = 'run the AHRS, spectrum and correction nodes (one process, or --processes) until Ctrl-C'


def add_arguments(parser):
    parser.add_argument('--params-file', metavar='YAML', help='ROS 2 parameters file, e.g. config/asv_down.yaml')
    parser.add_argument('--processes', action='store_true',
                        help='each node in a process of its own, their messages through DDS (default: one '
                             'process, the messages between the nodes handed over in-process)')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help="rclpy executor: 'events' (EventsExecutor, default) or 'single' "
                             '(SingleThreadedExecutor)')
    parser.add_argument('ros_args', nargs='*', metavar='ROS_ARG',
                        help='further ROS arguments after "--", e.g. -- -r imu/data_raw:=/imu '
                             '-p ahrs_node:publish_decimation:=4')


def run(args):
    """The command line's adapter: the parsed arguments -> `run_suite`."""
    return run_suite(args.params_file, ros_args=args.ros_args, processes=args.processes,
                     executor=args.executor)


def run_suite(params_file: Optional[str] = None, *, ros_args: Sequence[str] = (),
              processes: bool = False, executor: str = 'events') -> int:
    """The three nodes on the live graph until Ctrl-C: composed in this process, or each in a
    process of its own (``processes``); returns the exit status (2 for a bad parameters file)."""
    import sys

    from ..ros.nodes.processor import ParameterError
    from ..ros.nodes.suite import load_params_file, run_live, run_processes

    try:
        load_params_file(params_file, namespace='/')  # fail early and clearly on an unreadable file
        if processes:
            return run_processes(params_file, ros_args, executor=executor)
        run_live(params_file, ros_args, executor=executor)
    except ParameterError as exc:
        print(f'wavebias run: error: {exc}', file=sys.stderr)
        return 2
    return 0
