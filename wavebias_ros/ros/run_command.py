"""``wavebias run``: the three nodes on the live graph, in one process (composed, the default)
or each in its own (``--processes``)."""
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
    import sys

    from .processor import ParameterError
    from .suite import load_params_file, run_live, run_processes

    try:
        load_params_file(args.params_file)  # fail early and clearly on an unreadable file
        if args.processes:
            return run_processes(args.params_file, args.ros_args, executor=args.executor)
        run_live(args.params_file, args.ros_args, executor=args.executor)
    except ParameterError as exc:
        print(f'wavebias run: error: {exc}', file=sys.stderr)
        return 2
    return 0
