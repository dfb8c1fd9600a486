"""Speed of ``wavebias process BAG... -o OUTDIR`` (a fleet's bags in parallel) against serial.

Simulates a fleet of 16 bags (``--bags``; ``--duration`` s each, default 600 s; the three
scenarios in turn, asv_down, float_up and auv_propelled, seeds 1..16, each vehicle in its own
folder) and processes it with ``wavebias process ARCHIVE -o OUTDIR`` in a child process
(the command as a user runs it: Python start-up, manifest, fleet summary included):

* with ``--jobs 1`` (serial: one bag after the other, in one process), 2 and N (the cores,
  if not 2), on the local process pool;
* with ``--dask --jobs N`` (a local dask.distributed cluster of N single-threaded worker
  processes, started by the command: its start-up is in the figure);

printing the wall time, bags per minute, the ratio serial / wall (the speed-up) against
the goal of 1.8x with 2 jobs on 2 cores, and the sums of the per-bag wall and CPU times
(manifest) to tell the work from the overhead and from waiting for a core. Every run's outputs are checked to be the serial run's bytes.

Then how the cost grows: one asv_down bag of 150, 300, 600 and 1200 s, one job (seconds per
bag and per hour of data), and 4, 8 and 16 bags at 2 jobs (seconds per bag).

Parameters: config/<scenario>.yaml with the spectrum window shortened to half the bag
(``window_s`` = duration / 2, ``update_s`` 60) so that every bag has spectra and bias
predictions, as in a deployment of several windows.

Run: .venv/bin/python bench/fleet_speed.py [--bags 16] [--duration 600] [--keep DIR]
     [--no-dask] [--no-scaling]
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))
from bench_common import machine_line  # noqa: E402

GOAL_2_JOBS = 1.8
SCENARIOS = ('asv_down', 'float_up', 'auv_propelled')


def params_text(scenario, duration):
    text = (ROOT / 'config' / f'{scenario}.yaml').read_text()
    window = max(60.0, duration / 2)
    text = re.sub(r'window_s: *[0-9.]+', f'window_s: {window:.1f}', text)
    return re.sub(r'update_s: *[0-9.]+', 'update_s: 60.0', text)


def make_fleet(folder, n, duration, first_seed=1):
    from wavebias_ros.ros.bag.scenario import write_scenario_bag
    from wavebias_ros.scenarios import simulate_scenario
    folder.mkdir(parents=True, exist_ok=True)
    bags = []
    for i in range(n):
        sc = SCENARIOS[i % len(SCENARIOS)]
        path = folder / f'{sc}_{i // len(SCENARIOS) + 1:02d}' / 'deployment.mcap'
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            write_scenario_bag(simulate_scenario(sc, duration=duration, seed=first_seed + i), path)
        bags.append(path)
    return bags


def params_args(tmp, duration):
    args = []
    for sc in SCENARIOS:
        p = tmp / f'{sc}_{int(duration)}.yaml'
        p.write_text(params_text(sc, duration))
        args += ['--params-for', f'*{sc}_*={p}']
    return args


def run_fleet(inputs, outdir, extra):
    if outdir.exists():
        shutil.rmtree(outdir)
    cmd = [sys.executable, '-m', 'wavebias_ros.cli', 'process', *map(str, inputs), '-o', str(outdir), '--quiet',
           *extra]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        print(p.stdout[-3000:], p.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f'fleet_speed: {" ".join(cmd)} exited {p.returncode}')
    m = json.loads((outdir / 'manifest.json').read_text())
    work = sum(e['seconds'] for e in m['bags'].values())
    cpu = sum(e.get('cpu_seconds') or 0.0 for e in m['bags'].values())
    return wall, work, cpu


def messages(path):
    from wavebias_ros.ros.bag.bagfile import BagReader
    return [(m.topic, m.log_time_ns, bytes(m.data)) for m in BagReader(path).messages()]


def same_outputs(a, b):
    names = sorted(p.name for p in a.glob('*.mcap'))
    if names != sorted(p.name for p in b.glob('*.mcap')):
        return False
    return all(messages(a / n) == messages(b / n) for n in names)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--bags', type=int, default=16)
    ap.add_argument('--duration', type=float, default=600.0, help='seconds of data per bag (default 600)')
    ap.add_argument('--keep', metavar='DIR', help='simulate the bags into DIR and keep them (reused next time)')
    ap.add_argument('--no-dask', action='store_true')
    ap.add_argument('--no-scaling', action='store_true', help='skip the bag-length and bag-count runs')
    args = ap.parse_args(argv)
    sys.stdout.reconfigure(line_buffering=True)
    cores = os.cpu_count() or 1
    print(machine_line('wavebias process fleet speed (wavebias process ARCHIVE -o OUTDIR)'))
    print(f'# {args.bags} bags of {args.duration:.0f} s ({", ".join(SCENARIOS)} in turn); goal: >= {GOAL_2_JOBS}x '
          'serial with 2 jobs on 2 cores; ratio = serial wall / wall')
    tmp = Path(tempfile.mkdtemp(prefix='wavebias_fleet_bench_'))
    try:
        store = Path(args.keep) if args.keep else tmp / 'bags'
        t0 = time.perf_counter()
        archive = store / f'fleet_{args.bags}x{int(args.duration)}'
        make_fleet(archive, args.bags, args.duration)
        print(f'# simulated (or reused) the bags in {time.perf_counter() - t0:.1f} s: {archive}')
        pargs = params_args(tmp, args.duration)
        print()
        print(f'{"run":34s} {"wall":>8s} {"bags/min":>9s} {"ratio":>6s} {"goal":>5s} {"sum of bag times":>17s} '
              f'{"bag CPU":>8s} {"same bytes":>10s}')
        runs = [('serial (--jobs 1)', ['--jobs', '1'])] + [(f'pool --jobs {j}', ['--jobs', str(j)])
                                                           for j in sorted({2, cores}) if j > 1]
        if not args.no_dask:
            runs.append((f'dask LocalCluster --jobs {cores}', ['--dask', '--jobs', str(cores)]))
        serial = serial_dir = None
        for label, extra in runs:
            out = tmp / ('out_' + re.sub(r'\W+', '_', label))
            wall, work, cpu = run_fleet([archive], out, pargs + extra)
            if serial is None:
                serial, serial_dir, same = wall, out, '-'
            else:
                same = 'yes' if same_outputs(serial_dir, out) else 'NO'
            ratio = serial / wall
            goal = f'{GOAL_2_JOBS:.1f}' if extra[-1] == '2' and '--dask' not in extra else ''
            print(f'{label:34s} {wall:7.1f}s {60 * args.bags / wall:9.1f} {ratio:6.2f} {goal:>5s} '
                  f'{work:16.1f}s {cpu:7.1f}s {same:>10s}')
            if out != serial_dir:
                shutil.rmtree(out, ignore_errors=True)
        print(f'# load average after: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')

        if not args.no_scaling:
            print()
            print('cost against bag length (one asv_down bag, --jobs 1, the whole command)')
            print(f'{"duration":>9s} {"wall":>8s} {"bag work":>9s} {"s per hour of data":>19s}')
            for d in (150.0, 300.0, 600.0, 1200.0):
                folder = store / f'length_{int(d)}'
                bag = make_fleet(folder, 1, d, first_seed=100)[0]
                wall, work, _ = run_fleet([bag], tmp / 'len_out', params_args(tmp, d) + ['--jobs', '1'])
                print(f'{d:8.0f}s {wall:7.2f}s {work:8.2f}s {3600 * work / d:18.1f}s')
            print()
            print('cost against bag count (the first N bags of the fleet, --jobs 2)')
            print(f'{"bags":>5s} {"wall":>8s} {"s per bag":>10s} {"sum of bag times":>17s}')
            bags = sorted(archive.glob('*/deployment.mcap'))
            for n in (4, 8, 16):
                if n > len(bags):
                    continue
                wall, work, _ = run_fleet(bags[:n], tmp / 'count_out', pargs + ['--jobs', '2'])
                print(f'{n:5d} {wall:7.1f}s {wall / n:10.2f} {work:16.1f}s')
        print(f'# load average at the end: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == '__main__':
    main()
