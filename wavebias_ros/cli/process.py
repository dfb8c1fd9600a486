"""``wavebias process``: the node suite over a bag, without DDS, deterministic, fast.

``wavebias process BAG -o OUT.mcap`` processes one bag. With several bags, a folder of
bags, a glob, ``-o`` an existing folder (or ending in ``/``), or any of ``--jobs``,
``--resume``, ``--dask``, ``--scheduler``, ``--params-for``, ``--platform-from``, it is the
fleet form: every bag into ``-o OUTDIR`` (``wavebias_ros.ros.tools.fleet``), in parallel, with a
fleet summary (``wavebias_ros.fleet_summary``).
"""
from typing import Optional, Sequence

HELP = 'run the three nodes over a bag (or many, in parallel) offline (no DDS) and write inputs + outputs'

FLEET_OPTIONS = ('jobs', 'resume', 'dask', 'scheduler', 'params_for', 'platform_from')


def add_arguments(parser):
    parser.add_argument('bag', metavar='BAG', nargs='+',
                        help='input: an .mcap file or a rosbag2 folder; several, folders of bags, globs '
                             "('archive/*/*.mcap') or URLs (fsspec) for the fleet form")
    parser.add_argument('-o', '--output', required=True, metavar='OUT.mcap | OUTDIR',
                        help='output bag (one bag), or the output folder of the fleet form')
    parser.add_argument('--params-file', metavar='YAML', help='ROS 2 parameters file (config/<platform>.yaml)')
    parser.add_argument('--namespace', metavar='NS', default=None,
                        help="the nodes' namespace, for the parameters file's sections (/vehicle: its "
                             "/vehicle/ahrs_node section, as a node run under /vehicle reads it; default: the "
                             "one namespace the file's sections name, else the root)")
    parser.add_argument('--overwrite', action='store_true', help='replace existing outputs')
    parser.add_argument('--quiet', action='store_true', help='no progress line')
    g = parser.add_argument_group('fleet form (many bags into OUTDIR)')
    g.add_argument('--jobs', '-j', type=int, default=None, metavar='N',
                   help='bags processed at once (default: the cores; with --dask: its workers)')
    g.add_argument('--resume', action='store_true',
                   help='skip the bags that OUTDIR/manifest.json says finished with the same input, parameters '
                        'and code')
    g.add_argument('--params-for', action='append', default=[], metavar='PATTERN=YAML',
                   help='parameters file for the bags whose name or path matches PATTERN (fnmatch); repeatable, '
                        'the first match wins, --params-file for the others')
    g.add_argument('--platform-from', choices=('parent', 'stem'), default=None,
                   help="the platform (vehicle) of a bag in the summary: 'parent', the folder holding it "
                        "(default), or 'stem', the bag's own name")
    d = g.add_mutually_exclusive_group()
    d.add_argument('--dask', action='store_true',
                   help='run the bags on a local dask.distributed cluster of --jobs worker processes')
    d.add_argument('--scheduler', metavar='tcp://HOST:PORT',
                   help='run the bags on this dask.distributed scheduler (its workers must see the inputs)')


def is_fleet(args):
    import os
    from ..ros.tools.fleet import _GLOB, is_rosbag_folder, is_url
    bags = args.bag if isinstance(args.bag, (list, tuple)) else [args.bag]
    if len(bags) != 1 or any(getattr(args, k, None) not in (None, False, []) for k in FLEET_OPTIONS):
        return True
    b, out = str(bags[0]), str(args.output)
    if is_url(b) or (_GLOB.search(b) and not os.path.exists(b)):
        return True
    if os.path.isdir(b) and not is_rosbag_folder(b):
        return True
    if out.endswith(os.sep) or (os.path.isdir(out) and not is_rosbag_folder(out) and not out.endswith('.mcap')):
        return True
    return False


def run(args):
    """The command line's adapter: the parsed arguments -> `process` (one bag) or the fleet
    form (`process_fleet`)."""
    if is_fleet(args):
        if args.namespace is not None:
            import sys
            print('wavebias process: error: --namespace is for one bag; the fleet form reads each parameters '
                  "file's own namespace", file=sys.stderr)
            return 2
        return process_fleet(args.bag, args.output, params_file=args.params_file, params_for=args.params_for,
                             platform_from=args.platform_from, jobs=args.jobs, resume=args.resume,
                             dask=args.dask, scheduler=args.scheduler, overwrite=args.overwrite,
                             quiet=args.quiet)
    bag = args.bag[0] if isinstance(args.bag, (list, tuple)) else args.bag
    return process(bag, args.output, params_file=args.params_file, namespace=args.namespace,
                   overwrite=args.overwrite, quiet=args.quiet)


def process(bag: str, output: str, *, params_file: Optional[str] = None, namespace: Optional[str] = None,
            overwrite: bool = False, quiet: bool = False) -> int:
    """Run the suite over one bag into ``output`` (`suite.process_bag`) and print the counts;
    returns the exit status (0, or 2 for an unreadable bag or a bad parameters file)."""
    import sys
    import time

    from ..progress import Progress
    from ..ros.bag.bagfile import BagError
    from ..ros.nodes.processor import ParameterError
    from ..ros.nodes.suite import process_bag

    t0 = time.monotonic()
    try:
        counts = process_bag(bag, output, params_file,
                             progress=None if quiet else Progress('process'),
                             overwrite=overwrite, namespace=namespace)
    except (BagError, ParameterError) as exc:
        print(f'wavebias process: error: {exc}', file=sys.stderr)
        return 2
    dt = time.monotonic() - t0
    print(f"processed {counts['read']} messages in {dt:.1f} s, wrote {counts['written']} to {output}")
    for name in ('ahrs_node', 'spectrum_node', 'correction_node'):
        c = counts.get(name, {})
        print(f"  {name:16s} received {c.get('received', 0):7d}  published {c.get('published', 0):7d}  "
              f"flagged {c.get('flagged', 0):5d}  dropped {c.get('dropped', 0):5d}")
    if counts.get('truncated_input'):
        print('  warning: the input bag was truncated; everything readable was processed')
    return 0


# ------------------------------------------------------------------ fleet form

def _line(r, k, n):
    s = r.get('summary') or {}
    head = f'[{k}/{n}] {r["bag"]}'
    if r['status'] == 'error':
        return f'{head}: FAILED: {r["error"]}'
    parts = [f'{s.get("pings") or 0} pings']
    if s.get('hs_m') is not None and s.get('tp_s') is not None:
        parts.append(f'Hs {s["hs_m"]:.2f} m, Tp {s["tp_s"]:.1f} s')
    heads = s.get('heads') or []
    pb = [h['predicted_bias_rms_mps'] for h in heads if h.get('predicted_bias_rms_mps') is not None]
    if pb:
        parts.append('predicted bias ' + ', '.join(f'{100 * x:.2f}' for x in pb) + ' cm/s')
    if s.get('overall_rms_bias_mps') is not None and s.get('overall_rms_residual_mps') is not None:
        parts.append(f'against the truth {100 * s["overall_rms_bias_mps"]:.2f} -> '
                     f'{100 * s["overall_rms_residual_mps"]:.2f} cm/s')
    dropped = sum((s.get(f'{n_}_dropped') or 0) for n_ in ('ahrs', 'spectrum', 'correction'))
    if dropped:
        parts.append(f'{dropped} input messages dropped')
    text = f'{head}: {r["status"]} in {r["seconds"]:.1f} s: ' + '; '.join(parts)
    if r['status'] == 'truncated':
        text += f' (WARNING: {r["error"]})'
    return text


def process_fleet(bags: Sequence[str], output: str, *, params_file: Optional[str] = None,
                  params_for: Sequence[str] = (), platform_from: Optional[str] = None,
                  jobs: Optional[int] = None, resume: bool = False, dask: bool = False,
                  scheduler: Optional[str] = None, overwrite: bool = False, quiet: bool = False) -> int:
    """The fleet form: every bag of ``bags`` (files, folders, globs, URLs) into the folder
    ``output``, in parallel (``jobs`` local processes, or a dask cluster: ``dask``,
    ``scheduler``), with a manifest (``resume``) and the fleet summary; ``params_for`` holds
    ``PATTERN=YAML`` strings (``--params-for``). Returns the exit status (non-zero when a bag
    failed)."""
    import os
    import sys
    import time

    from .. import fleet_summary
    from ..progress import Progress
    from ..ros.tools import fleet

    prog = 'wavebias process'
    out = str(output)
    if out.endswith('.mcap') or (os.path.exists(out) and not os.path.isdir(out)):
        print(f'{prog}: error: -o {out}: the fleet form writes into a folder (OUTDIR), not a bag file',
              file=sys.stderr)
        return 2
    if jobs is not None and jobs < 1:
        print(f'{prog}: error: --jobs must be at least 1', file=sys.stderr)
        return 2
    patterns = []
    for spec in params_for:
        pattern, sep, path = spec.partition('=')
        if not sep or not pattern or not path:
            print(f'{prog}: error: --params-for {spec!r}: expected PATTERN=YAML', file=sys.stderr)
            return 2
        patterns.append((pattern, path))
    inputs, problems = fleet.expand_inputs(list(bags))
    for p in problems:
        print(f'{prog}: error: {p}', file=sys.stderr)
    if problems or not inputs:
        if not problems:
            print(f'{prog}: error: no bag to process', file=sys.stderr)
        return 2
    os.makedirs(out, exist_ok=True)
    tasks = fleet.make_tasks(inputs, out, params_file, patterns, platform_from or 'parent')
    try:
        manifest = fleet.load_manifest(out)
    except RuntimeError as exc:
        if not overwrite:
            print(f'{prog}: error: {exc}', file=sys.stderr)
            return 2
        manifest = {'format': fleet.MANIFEST_FORMAT, 'bags': {}}

    fps = {t['bag']: fleet.fingerprint(t['input']) for t in tasks}
    skipped, todo = [], []
    for t in tasks:
        entry = manifest['bags'].get(t['bag'])
        if resume and fleet.already_done(t, entry, fps[t['bag']]):
            skipped.append(t)
        else:
            todo.append(t)
    if not resume and not overwrite:
        clash = [t['bag'] for t in todo if os.path.exists(os.path.join(out, t['output']))
                 or t['bag'] in manifest['bags']]
        if clash:
            print(f'{prog}: error: {out} already holds the outputs of {len(clash)} of these bags '
                  f'({", ".join(clash[:5])}{", ..." if len(clash) > 5 else ""}): '
                  'use --resume to skip the finished ones or --overwrite to redo them', file=sys.stderr)
            return 2

    use_dask = bool(dask or scheduler)
    jobs = jobs or os.cpu_count() or 1
    where = (f'the dask scheduler {scheduler}' if scheduler else
             f'a local dask cluster of {jobs} workers' if dask else
             f'{min(jobs, max(len(todo), 1))} local process{"es" if min(jobs, len(todo)) > 1 else ""}')
    print(f'{prog}: {len(tasks)} bags into {out}: {len(todo)} to process on {where}'
          + (f', {len(skipped)} already done (--resume)' if skipped else ''), flush=True)

    bar = None if quiet else Progress('fleet')
    weights = {t['index']: t['weight'] for t in todo}
    total_w = float(sum(weights.values())) or 1.0
    frac = {i: 0.0 for i in weights}
    finished = []
    code = fleet.code_version()
    manifest['code'] = code
    t0 = time.monotonic()

    def on_progress(i, f):
        frac[i] = max(frac[i], f)
        if bar is not None:
            done_w = sum(weights[j] * frac[j] for j in frac)
            # 100% (and the bar's final newline) only once every bag has been reported
            f_all = 1.0 if len(finished) == len(todo) else min(done_w / total_w, 0.999)
            bar(f_all, f'{len(finished)}/{len(todo)} bags')

    by_index = {t['index']: t for t in todo}

    def on_done(r):
        t = by_index[r['index']]
        finished.append(r)
        summary_path = os.path.join(out, f'{t["bag"]}.summary.json')
        if r['status'] == 'error':
            for stale in (os.path.join(out, t['output']), summary_path):   # never beside a failure
                if os.path.exists(stale):
                    os.remove(stale)
        fleet_summary.write_json(summary_path, {**(r.get('summary') or {}), 'warnings': r.get('warnings') or [],
                                                'seconds': r.get('seconds')})
        manifest['bags'][t['bag']] = fleet.manifest_entry(t, r, fps[t['bag']])
        fleet.save_manifest(out, manifest)
        msg = _line(r, len(finished), len(todo))
        if bar is not None:
            bar.line(msg, sys.stdout)
        else:
            print(msg, flush=True)
        on_progress(r['index'], 1.0)

    client = cluster = None
    try:
        if use_dask:
            try:
                client, cluster = fleet.dask_client(scheduler, jobs)
            except Exception as exc:  # noqa: BLE001 - no dask, no scheduler
                print(f'{prog}: error: {exc}', file=sys.stderr)
                return 2
            results = fleet.run_dask(todo, client, on_progress, on_done)
        else:
            results = fleet.run_local(todo, jobs, on_progress, on_done)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    wall = time.monotonic() - t0

    summaries = []
    res = {r['index']: r for r in results}
    for t in tasks:
        r = res.get(t['index'])
        if r is not None:
            summaries.append(r.get('summary'))
            continue
        try:
            summaries.append(fleet_summary.read_json(os.path.join(out, manifest['bags'][t['bag']]['summary'])))
        except (OSError, ValueError, KeyError) as exc:
            summaries.append(fleet_summary.failed_summary(t, f'--resume: its summary cannot be read: {exc}'))
    try:
        paths = fleet_summary.write_tables(out, summaries)
    except ImportError as exc:
        print(f'{prog}: error: the fleet summary needs pyarrow ({exc})', file=sys.stderr)
        return 2
    failed = [s for s in summaries if s.get('status') == 'error']
    truncated = [s for s in summaries if s.get('status') == 'truncated']
    ok = len(summaries) - len(failed) - len(truncated)
    print(f'{prog}: {len(todo)} bag{"s" if len(todo) != 1 else ""} processed in {wall:.1f} s ({len(skipped)} skipped as done): '
          f'{ok} ok, {len(truncated)} truncated, {len(failed)} failed')
    print(f'  summary: {", ".join(os.path.relpath(p, out) for p in paths)} in {out}')
    for s in truncated:
        print(f'  truncated: {s["bag"]}: {s["error"]}')
    for s in failed:
        print(f'  FAILED: {s["bag"]}: {s["error"]}')
    if failed or truncated:
        print(f'{prog}: {len(failed)} bag{"s" if len(failed) != 1 else ""} not processed'
              + (f', {len(truncated)} only partly (truncated input)' if truncated else '')
              + ': ' + ', '.join(s['bag'] for s in failed + truncated), file=sys.stderr)
        return 1
    return 0
