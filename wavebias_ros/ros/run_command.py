"""``wavebias run``: the three nodes in one process on the live graph."""
HELP = 'run the AHRS, spectrum and correction nodes in one process (Ctrl-C to stop)'


def add_arguments(parser):
    parser.add_argument('--params-file', metavar='YAML', help='ROS 2 parameters file, e.g. config/asv_down.yaml')
    parser.add_argument('ros_args', nargs='*', metavar='ROS_ARG',
                        help='further ROS arguments after "--", e.g. -- -r imu/data_raw:=/imu')


def run(args):
    import sys

    from .processor import ParameterError
    from .suite import load_params_file, run_live

    try:
        load_params_file(args.params_file)  # fail early and clearly on an unreadable file
        run_live(args.params_file, args.ros_args)
    except ParameterError as exc:
        print(f'wavebias run: error: {exc}', file=sys.stderr)
        return 2
    return 0
