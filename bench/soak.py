"""A soak of the live suite: one hour at 1x with a 400 Hz IMU and the ADCP at 2 Hz.

The sensors and the nodes of `onboard_budget.py` (``wavebias run``, composed, EventsExecutor;
magnetometer 50 Hz, GPS 5 Hz, pings 4 beams x 50 cells), with the deployed spectrum window
(600 s, updated every 60 s). Printed: drops (inputs published minus taken, pings without
their profile), the CPU over the hour, ping -> profile latency, and the resident memory of the
node process every ``--rss-every`` s, with its growth after the warm-up (``--warmup``: by then
every buffer is full: the adaptive heave's 20-minute acceleration record, the spectrum window,
the delayed motion).

Targets (issue 14): 0 drops, every ping its profiles, RSS growth < 5 MB after the warm-up.

Run: .venv/bin/python bench/soak.py [--duration 3600] [--warmup 1500] [--rate 400]
"""
import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_common import machine_line  # noqa: E402
from onboard_budget import print_case, run_case  # noqa: E402

RSS_TARGET_MB = 5.0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=3600.0, help='seconds in all (default 3600)')
    ap.add_argument('--warmup', type=float, default=1500.0, help='seconds before memory growth counts')
    ap.add_argument('--rate', type=float, default=400.0, help='IMU rate (Hz)')
    ap.add_argument('--rss-every', type=float, default=60.0)
    args = ap.parse_args(argv)
    print(machine_line('soak (bench/soak.py)'), flush=True)
    r = run_case(args.rate, 'composed', 'events', duration=args.duration - 60.0, warmup=60.0,
                 window_s=600.0, update_s=60.0, rss_every=args.rss_every)
    print_case(r)
    print('\n  resident memory of the node process (MB):')
    for t, v in r['rss']:
        print(f"    {t:7.0f} s  {v['suite']:8.1f}")
    after = [(t, v['suite']) for t, v in r['rss'] if t >= args.warmup]
    drops = r['input_drops'] + r['ping_drops'] + r['profiles_missing']
    print(f"\n## against the targets")
    print(f"  drops: {drops} (target 0)")
    if len(after) >= 2:
        growth = max(v for _, v in after) - after[0][1]
        print(f'  RSS growth after {args.warmup:.0f} s: {growth:+.1f} MB from {after[0][1]:.1f} MB '
              f'(target < {RSS_TARGET_MB:g} MB: {"met" if growth < RSS_TARGET_MB else "NOT met"})')
    else:
        print('  RSS growth: not enough samples after the warm-up')
    return 0


if __name__ == '__main__':
    sys.exit(main())
