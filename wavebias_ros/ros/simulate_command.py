"""``wavebias simulate``: a scenario bag from the semi-analytical model and sensor models."""
HELP = 'simulate a scenario (model + sensor models + truth) into a rosbag2 MCAP bag'


def add_arguments(parser):
    from ..scenarios import SCENARIOS
    parser.add_argument('--scenario', default='asv_down', choices=sorted(SCENARIOS),
                        help='which deployment (default asv_down)')
    parser.add_argument('-o', '--output', required=True, metavar='FILE.mcap',
                        help='output bag: a .mcap file, or a rosbag2 folder for any other path')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='seconds to simulate (default: the scenario\'s, 1500 s)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (phases, noise)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.add_argument('--list', action='store_true', help='list the scenarios and exit')


def run(args):
    import sys

    from ..progress import Progress
    from ..scenarios import SCENARIOS, simulate_scenario
    from .bag import BagError
    from .scenario_bag import write_scenario_bag

    if args.list:
        for name, sc in sorted(SCENARIOS.items()):
            print(f'{name:15s} {sc.description}')
        return 0
    if args.duration is not None and args.duration <= 0:
        print('wavebias simulate: error: --duration must be positive', file=sys.stderr)
        return 2
    progress = Progress(f'simulate {args.scenario}')
    data = simulate_scenario(args.scenario, args.duration, args.seed,
                             progress=lambda f, s: progress(0.5 * f, s))
    try:
        n = write_scenario_bag(data, args.output, overwrite=args.overwrite,
                               progress=lambda f, s: progress(0.5 + 0.5 * f, s))
    except BagError as exc:
        print(f'wavebias simulate: error: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {n} messages to {args.output}')
    return 0
