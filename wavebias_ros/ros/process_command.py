"""``wavebias process``: the node suite over a bag, without DDS, deterministic, fast."""
HELP = 'run the three nodes over a bag offline (no DDS) and write inputs + outputs to a new bag'


def add_arguments(parser):
    parser.add_argument('bag', metavar='BAG', help='input: an .mcap file or a rosbag2 folder')
    parser.add_argument('-o', '--output', required=True, metavar='OUT.mcap', help='output bag')
    parser.add_argument('--params-file', metavar='YAML', help='ROS 2 parameters file (config/<platform>.yaml)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.add_argument('--quiet', action='store_true', help='no progress line')


def run(args):
    import sys
    import time

    from ..progress import Progress
    from .bag import BagError
    from .processor import ParameterError
    from .suite import process_bag

    t0 = time.monotonic()
    try:
        counts = process_bag(args.bag, args.output, args.params_file,
                             progress=None if args.quiet else Progress('process'),
                             overwrite=args.overwrite)
    except (BagError, ParameterError) as exc:
        print(f'wavebias process: error: {exc}', file=sys.stderr)
        return 2
    dt = time.monotonic() - t0
    print(f"processed {counts['read']} messages in {dt:.1f} s, wrote {counts['written']} to {args.output}")
    for name in ('ahrs_node', 'spectrum_node', 'correction_node'):
        c = counts.get(name, {})
        print(f"  {name:16s} received {c.get('received', 0):7d}  published {c.get('published', 0):7d}  "
              f"flagged {c.get('flagged', 0):5d}  dropped {c.get('dropped', 0):5d}")
    if counts.get('truncated_input'):
        print('  warning: the input bag was truncated; everything readable was processed')
    return 0
