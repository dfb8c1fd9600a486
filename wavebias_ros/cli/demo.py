"""``wavebias demo``: replay the default bag live through the three nodes, record, evaluate."""
from typing import Optional

HELP = 'replay the default bag through the live nodes, record their outputs and print the evaluation'


def add_arguments(parser):
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    parser.add_argument('--bag', default=str(root / 'bags' / 'default.mcap'), help='bag to replay')
    parser.add_argument('--params-file', default=str(root / 'config' / 'asv_down.yaml'),
                        help='parameters of the nodes')
    parser.add_argument("--rate", type=float, default=10.0,
                        help="replay rate (x real time, default 10: at most; flow control slows it to what the graph takes)")
    parser.add_argument('--output', default=str(root / 'out' / 'demo.mcap'), help='where to record')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain id (default: a free one, so the demo crosses no other graph)')


def run(args):
    """The command line's adapter: the parsed arguments -> `demo`."""
    return demo(args.bag, params_file=args.params_file, rate=args.rate, output=args.output,
                domain_id=args.domain_id)


def demo(bag: str, *, params_file: str, rate: float = 10.0, output: str = 'out/demo.mcap',
         domain_id: Optional[int] = None) -> int:
    """Replay ``bag`` through the live nodes (`replay.replay` with the nodes, recording into
    ``output``), then print the evaluation of what was recorded; returns the exit status."""
    import os
    import shutil
    import sys
    from pathlib import Path

    from .replay import replay
    from .evaluate import evaluate, format_summary
    from ..ros.nodes.graph import release_domain_id, unique_domain_id

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    out = Path(output)
    if out.exists():
        shutil.rmtree(out) if out.is_dir() else out.unlink()
    out.parent.mkdir(parents=True, exist_ok=True)
    domain = domain_id
    allocated = domain is None
    if allocated:
        domain = unique_domain_id()
    print(f'wavebias demo: replaying {bag} at up to {rate:g}x through ahrs_node, spectrum_node and '
          f'correction_node on ROS domain {domain}, recording to {out}', file=sys.stderr)
    try:
        status = replay(bag, rate=rate, record=str(out), domain_id=domain, wait_timeout=30.0,
                        clock_rate=20.0, with_nodes=True, params_file=params_file)
    finally:
        if allocated:
            release_domain_id(domain)
    if status not in (0, 1) or not out.exists():
        return status or 1
    result = evaluate(out, skip_s=120.0)
    print(format_summary(result))
    if status:
        print('wavebias demo: error: the replay lost messages (above): these figures are not to be trusted',
              file=sys.stderr)
        return status
    if 'error' in result:
        return 1
    if not result.get('profiles'):
        print('wavebias demo: error: no head had bias-corrected profiles to score', file=sys.stderr)
        return 1
    return 0
