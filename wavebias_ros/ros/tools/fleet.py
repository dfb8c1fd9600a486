"""Many bags at once: ``wavebias process BAG... -o OUTDIR`` on a local process pool or a Dask cluster.

Every bag is one task, `run_task`: the suite over the bag (`suite.process_bag`, exactly as
for one bag, so the output messages are the same bytes), then the output read back
(`wavebias_ros.ros.bag.processed.collect`) and condensed into its summary (`wavebias_ros.fleet_summary`).
A task never raises: a bag that cannot be processed (unreadable or not a bag, no ADCP
topic, an unreadable or bad parameters file, an exception in processing) comes back with
``status: error`` and the reason, and the other bags go on; a truncated input is processed
up to the damage and comes back with ``status: truncated``.

Runners:

* `run_local`: in this process for one job, else a `concurrent.futures.ProcessPoolExecutor`
  on a ``forkserver`` context (the server imports the suite once; workers fork from it, so
  they neither pay the imports again nor inherit the caller's threads; BLAS and OpenMP are
  kept to one thread per worker, as dask's nanny does), the biggest bags first. Workers report
  their progress through a queue, so the parent draws one bar over the whole set. A worker
  that dies (killed, out of memory) breaks the pool: the bags it was running are reported
  failed with that reason, the others are submitted again to a new pool.
* `run_dask`: the same tasks submitted to a ``dask.distributed`` cluster (``--scheduler
  tcp://HOST:PORT``, or ``--dask``: a LocalCluster of ``--jobs`` single-threaded worker
  processes). Workers read the inputs from the paths or URLs given (a URL through fsspec,
  copied to a local temporary file first) and send each output bag back to the client,
  which writes it into OUTDIR: the workers need not see OUTDIR. Dask is the optional extra
  ``pip install .[cluster]``.

OUTDIR holds ``<bag>.mcap`` (the output bags), ``<bag>.summary.json`` (each bag's summary),
``manifest.json`` (per bag: input and its size and modification time, parameters file and
its SHA-256, the code version -- git describe and a SHA-256 of the package's sources --,
output and its size, status, error, wall and CPU time) and the fleet tables (`fleet_summary`).
``--resume`` skips a bag whose manifest entry finished (ok or truncated) with the same
input, parameters, platform and code, and whose output and summary are still there.
"""
import fnmatch
import glob
import hashlib
import json
import logging
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

from ..wire import topics

MANIFEST = 'manifest.json'
MANIFEST_FORMAT = 'wavebias-fleet-manifest/1'
ADCP_TOPIC = topics.ADCP_PINGS
_URL = re.compile(r'^[A-Za-z][A-Za-z0-9+.-]*://')
_GLOB = re.compile(r'[*?\[]')
_PRELOAD = ['wavebias_ros.ros.tools.fleet', 'wavebias_ros.ros.nodes.suite', 'wavebias_ros.ros.nodes.ahrs_processor',
            'wavebias_ros.ros.nodes.spectrum_processor', 'wavebias_ros.ros.nodes.correction_processor',
            'wavebias_ros.ros.bag.processed', 'wavebias_ros.fleet_summary', 'wavebias_ros.report']


class TaskError(RuntimeError):
    """A bag that cannot be processed, with the reason."""


def is_url(s):
    return bool(_URL.match(str(s)))


def is_rosbag_folder(p):
    return Path(p).is_dir() and (Path(p) / 'metadata.yaml').is_file()


# ------------------------------------------------------------------ inputs

def expand_inputs(args):
    """Bag files, rosbag2 folders, folders to search and globs -> (list of inputs, problems).

    A folder with ``metadata.yaml`` is one bag; any other folder is searched (recursively)
    for ``.mcap`` files and rosbag2 folders. A path that does not exist is kept (it fails as
    its own bag); a glob or folder that matches no bag is a problem."""
    out, problems = [], []

    def add(x):
        if x not in out:
            out.append(x)

    def scan(folder):
        found = []
        for root, dirs, files in os.walk(folder):
            dirs.sort()
            if 'metadata.yaml' in files:
                found.append(root)
                dirs[:] = []
                continue
            found += [os.path.join(root, f) for f in sorted(files) if f.endswith('.mcap')]
        return found

    for a in args:
        a = str(a)
        if is_url(a):
            if _GLOB.search(a.split('://', 1)[1]):
                import fsspec
                fs, _, paths = fsspec.get_fs_token_paths(a)
                proto = a.split('://', 1)[0]
                matches = sorted(paths)
                if not matches:
                    problems.append(f'{a}: matches no bag')
                for p in matches:
                    add(p if is_url(p) else f'{proto}://{p}')
            else:
                add(a)
        elif _GLOB.search(a) and not os.path.exists(a):
            matches = sorted(glob.glob(a, recursive=True))
            bags = []
            for m in matches:
                if os.path.isdir(m) and not is_rosbag_folder(m):
                    bags += scan(m)
                elif os.path.isdir(m) or m.endswith('.mcap') or os.path.isfile(m):
                    bags.append(m)
            if not bags:
                problems.append(f'{a}: matches no bag')
            for b in bags:
                add(os.path.abspath(b))
        elif os.path.isdir(a) and not is_rosbag_folder(a):
            bags = scan(a)
            if not bags:
                problems.append(f'{a}: folder holds no bag (.mcap file or rosbag2 folder)')
            for b in bags:
                add(os.path.abspath(b))
        else:
            add(os.path.abspath(a))
    return out, problems


def _base_name(inp):
    s = str(inp).rstrip('/')
    name = s.rsplit('/', 1)[-1]
    return name[:-5] if name.endswith('.mcap') else name


def _parent_name(inp):
    s = str(inp).rstrip('/')
    if is_url(s):
        s = s.split('://', 1)[1]
    parts = s.split('/')
    return parts[-2] if len(parts) >= 2 and parts[-2] else ''


def output_names(inputs):
    """A unique output name per input: the bag's name, prefixed by its folder's name where
    two share a name, numbered if that is not enough."""
    names = [_base_name(i) for i in inputs]
    dup = {n for n in names if names.count(n) > 1}
    names = [f'{_parent_name(i)}__{n}' if n in dup and _parent_name(i) else n for i, n in zip(inputs, names)]
    seen, out = {}, []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f'{n}-{k + 1}')
    return out


def platform_of(inp, how):
    if how == 'stem':
        return _base_name(inp)
    return _parent_name(inp) or _base_name(inp)


def params_for(bag_input, default, patterns):
    """The parameters file of a bag: the first ``PATTERN=YAML`` whose pattern matches the
    bag's name or path (fnmatch), else ``default``."""
    name = str(bag_input).rstrip('/').rsplit('/', 1)[-1]
    for pattern, path in patterns:
        if fnmatch.fnmatch(name, pattern) or fnmatch.fnmatch(str(bag_input), pattern):
            return path
    return default


def fingerprint(inp):
    """Size and modification time of an input (a folder: of each of its files); None when
    it cannot be had (then --resume never skips it)."""
    try:
        if is_url(inp):
            import fsspec
            fs, path = fsspec.core.url_to_fs(inp)
            info = fs.info(path)
            return {k: str(info[k]) for k in sorted(info) if k in ('size', 'mtime', 'ETag', 'LastModified',
                                                                    'last_modified', 'etag', 'created')}
        p = Path(inp)
        if p.is_dir():
            return {'files': [[f.name, f.stat().st_size, f.stat().st_mtime_ns]
                              for f in sorted(p.iterdir()) if f.is_file()]}
        st = p.stat()
        return {'size': st.st_size, 'mtime_ns': st.st_mtime_ns}
    except Exception:  # noqa: BLE001 - no fingerprint: never skipped
        return None


_CODE = None


def code_version():
    """{'git': git describe --always --dirty (or None), 'sha256': of the package's .py files}."""
    global _CODE
    if _CODE is None:
        pkg = Path(__file__).resolve().parents[2]  # wavebias_ros/
        h = hashlib.sha256()
        for f in sorted(pkg.rglob('*.py')):
            h.update(str(f.relative_to(pkg)).encode() + b'\0' + f.read_bytes() + b'\0')
        try:
            git = subprocess.run(['git', '-C', str(pkg), 'describe', '--always', '--dirty'], capture_output=True,
                                 text=True, timeout=10).stdout.strip() or None
        except (OSError, subprocess.SubprocessError):
            git = None
        _CODE = {'git': git, 'sha256': h.hexdigest()}
    return _CODE


def make_tasks(inputs, outdir, params_file=None, params_patterns=(), platform_from='parent'):
    """One task (a plain dict) per input. The parameters file is read here, once: its text
    travels with the task (cluster workers need not see it); a file that cannot be read
    becomes that bag's error."""
    texts = {}
    tasks = []
    for i, (inp, name) in enumerate(zip(inputs, output_names(inputs))):
        pf = params_for(inp, params_file, params_patterns)
        text, err = None, None
        if pf is not None:
            if pf not in texts:
                try:
                    with open(pf, encoding='utf-8') as fh:
                        texts[pf] = (fh.read(), None)
                except (OSError, UnicodeDecodeError) as exc:
                    texts[pf] = (None, f'parameters file {pf} cannot be read: {exc}')
            text, err = texts[pf]
        tasks.append({'index': i, 'bag': name, 'input': str(inp), 'output': f'{name}.mcap',
                      'outdir': str(outdir), 'platform': platform_of(inp, platform_from),
                      'params_file': None if pf is None else str(pf), 'params_text': text, 'params_error': err,
                      'params_sha256': None if text is None else hashlib.sha256(text.encode()).hexdigest(),
                      'weight': _size(inp)})
    known = sorted(t['weight'] for t in tasks if t['weight'] > 1)
    for t in tasks:                     # a URL (size unknown here): weighed as the median bag
        if t['weight'] <= 1 and known:
            t['weight'] = known[len(known) // 2]
    return tasks


def _size(inp):
    try:
        p = Path(inp)
        if p.is_dir():
            return sum(f.stat().st_size for f in p.iterdir() if f.is_file()) or 1
        return p.stat().st_size or 1
    except OSError:
        return 1


# ------------------------------------------------------------------ one bag

class _Collect(logging.Handler):
    """Keeps the warnings logged during a task (they go into its result, not onto the terminal)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        if len(self.messages) < 50:
            try:
                self.messages.append(record.getMessage())
            except Exception:  # noqa: BLE001
                self.messages.append(str(record.msg))


def run_task(task, progress=None, transfer=False):
    """Process one bag; never raises. Returns a dict: the task's bag, input, output,
    platform, status ('ok', 'truncated', 'error'), error, seconds, warnings, counts,
    summary (the bag's `fleet_summary` dict), and with ``transfer`` the output bag's bytes
    (``output_bytes``) instead of writing it into ``task['outdir']``."""
    from ... import fleet_summary
    t0, c0 = time.monotonic(), time.process_time()
    handler = _Collect()
    root = logging.getLogger()
    root.addHandler(handler)
    meta = {k: task[k] for k in ('bag', 'platform', 'input', 'output')}
    result = {**meta, 'index': task['index'], 'status': 'error', 'error': '', 'counts': None, 'summary': None}
    try:
        with tempfile.TemporaryDirectory(prefix='wavebias_fleet_') as tmp:
            counts, summary, out_path = _process(task, tmp, progress, transfer)
            result.update(status=summary['status'], error=summary['error'], counts=counts, summary=summary)
            if transfer:
                with open(out_path, 'rb') as fh:
                    result['output_bytes'] = fh.read()
    except Exception as exc:  # noqa: BLE001 - a task never raises: the bag is reported failed
        result['error'] = _reason(exc)
        result['summary'] = fleet_summary.failed_summary(meta, result['error'])
    finally:
        root.removeHandler(handler)
    result['warnings'] = handler.messages
    result['seconds'] = time.monotonic() - t0
    result['cpu_seconds'] = time.process_time() - c0      # the worker process's CPU time (all its threads)
    return result


def _reason(exc):
    from ..bag.bagfile import BagError
    from ..nodes.processor import ParameterError
    if isinstance(exc, (TaskError, BagError, ParameterError)):
        return str(exc)
    return f'{type(exc).__name__}: {exc}'


def _process(task, tmp, progress, transfer):
    from ... import fleet_summary
    from ..bag.bagfile import BagError, BagReader
    from ..bag.processed import collect
    from ..nodes.suite import load_params_file, process_bag

    if task.get('params_error'):
        raise TaskError(task['params_error'])
    inp = task['input']
    if is_url(inp):
        inp = _fetch(inp, tmp)
    try:
        topics = BagReader(inp).topics()
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise TaskError(f'{task["input"]}: cannot be read as a bag: {type(exc).__name__}: {exc}') from None
    if ADCP_TOPIC not in topics:
        raise TaskError(f'{task["input"]}: no ADCP topic ({ADCP_TOPIC}) in the bag; its topics: '
                        + (', '.join(sorted(topics)) or 'none'))
    params = None
    if task.get('params_text') is not None:
        params = os.path.join(tmp, 'params.yaml')
        with open(params, 'w', encoding='utf-8') as fh:
            fh.write(task['params_text'])
        try:
            load_params_file(params)
        except Exception as exc:  # noqa: BLE001 - name the file the user gave
            raise TaskError(f'parameters file {task["params_file"]}: {exc}') from None
    outdir = tmp if transfer else task['outdir']
    final = os.path.join(outdir, task['output'])
    part = os.path.join(outdir, f'{task["bag"]}.partial.mcap')   # never mistaken for a finished output
    if progress is not None:
        progress(0.0)
    try:
        counts = process_bag(inp, part, params, progress=None if progress is None else (lambda f, s: progress(0.9 * f)),
                             overwrite=True)
        data = collect(part)
        summary = fleet_summary.bag_summary(data, {k: task[k] for k in ('bag', 'platform', 'input', 'output')},
                                            counts)
        os.replace(part, final)
    finally:
        if os.path.exists(part):
            os.remove(part)
    if progress is not None:
        progress(1.0)
    return _plain(counts), summary, final


def _plain(counts):
    return json.loads(json.dumps(counts, default=str))


def _fetch(url, tmp):
    """A URL's bag copied to a local file through fsspec (a folder URL: its files)."""
    import fsspec
    fs, path = fsspec.core.url_to_fs(url)
    name = path.rstrip('/').rsplit('/', 1)[-1] or 'bag'
    local = os.path.join(tmp, 'input', name)
    os.makedirs(os.path.dirname(local), exist_ok=True)
    try:
        if fs.isdir(path):
            fs.get(path.rstrip('/') + '/', local + '/', recursive=True)
        else:
            fs.get(path, local)
    except FileNotFoundError:
        raise TaskError(f'{url}: no such bag file or folder') from None
    except Exception as exc:  # noqa: BLE001
        raise TaskError(f'{url}: cannot be fetched: {type(exc).__name__}: {exc}') from None
    return local


# ------------------------------------------------------------------ local pool

_QUEUE = None


def _init_worker(queue):
    global _QUEUE
    _QUEUE = queue
    logging.getLogger('wavebias').propagate = True


def _pool_task(task):
    q = _QUEUE
    last = [0.0]

    def progress(f):
        now = time.monotonic()
        if f in (0.0, 1.0) or now - last[0] > 0.2:
            last[0] = now
            q.put((task['index'], f))
    return run_task(task, progress=progress if q is not None else None)


def run_local(tasks, jobs, on_progress=None, on_done=None):
    """Run the tasks on ``jobs`` processes (one: in this process); ``on_progress(index,
    fraction)`` as they go, ``on_done(result)`` as each finishes. Returns the results in
    the order of the tasks."""
    results = {}

    def done(r):
        results[r['index']] = r
        if on_done is not None:
            on_done(r)

    jobs = max(1, min(int(jobs), len(tasks)))
    if jobs == 1:
        for t in tasks:
            done(run_task(t, progress=None if on_progress is None else (lambda f, i=t['index']: on_progress(i, f))))
        return [results[t['index']] for t in tasks]

    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context('forkserver')
    ctx.set_forkserver_preload(_PRELOAD)
    _start_forkserver()
    pending = sorted(tasks, key=lambda t: -t['weight'])      # the biggest bags first: a shorter tail
    tries = {t['index']: 0 for t in tasks}
    while pending:
        q = ctx.Queue()
        started = set()
        with ProcessPoolExecutor(max_workers=min(jobs, len(pending)), mp_context=ctx,
                                 initializer=_init_worker, initargs=(q,)) as pool:
            futures = {pool.submit(_pool_task, t): t for t in pending}
            pending = []
            broken = False
            while futures:
                finished, _ = wait(list(futures), timeout=0.25, return_when=FIRST_COMPLETED)
                _drain(q, started, on_progress, queue_mod)
                for f in finished:
                    t = futures.pop(f)
                    try:
                        done(f.result())
                    except BrokenProcessPool:
                        broken = True
                        tries[t['index']] += 1
                        if t['index'] in started or tries[t['index']] > 1:
                            done(_died(t))
                        else:
                            pending.append(t)
                    except Exception as exc:  # noqa: BLE001 - run_task does not raise; pickling might
                        done(_died(t, f'{type(exc).__name__}: {exc}'))
            _drain(q, started, on_progress, queue_mod)
            if broken:
                pool.shutdown(wait=True, cancel_futures=True)
        q.close()
    return [results[t['index']] for t in tasks]


# one BLAS / OpenMP thread per worker (the pool has a worker per core), as dask's nanny sets them
_THREAD_VARS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


def _start_forkserver():
    """Start the forkserver (if it is not running) with single-threaded BLAS in its
    environment, which its workers inherit; the caller's environment is left as it was."""
    from multiprocessing import forkserver
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    try:
        for k in _THREAD_VARS:
            os.environ.setdefault(k, '1')
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _drain(q, started, on_progress, queue_mod):
    while True:
        try:
            i, f = q.get_nowait()
        except (queue_mod.Empty, OSError, EOFError, ValueError):
            return
        started.add(i)
        if on_progress is not None:
            on_progress(i, f)


def _died(task, why='the worker process died while processing this bag (killed, or out of memory?)'):
    from ... import fleet_summary
    meta = {k: task[k] for k in ('bag', 'platform', 'input', 'output')}
    return {**meta, 'index': task['index'], 'status': 'error', 'error': why, 'counts': None,
            'summary': fleet_summary.failed_summary(meta, why), 'warnings': [], 'seconds': float('nan')}


# ------------------------------------------------------------------ dask

def dask_client(scheduler=None, jobs=None):
    """(client, cluster or None): a client of ``scheduler`` (tcp://HOST:PORT), or of a new
    LocalCluster of ``jobs`` single-threaded worker processes."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise RuntimeError("dask.distributed is not installed: pip install '.[cluster]' "
                           "(or dask[distributed])") from None
    if scheduler:
        return Client(scheduler, timeout='30s'), None
    cluster = LocalCluster(n_workers=max(1, int(jobs or os.cpu_count() or 1)), threads_per_worker=1,
                           processes=True, dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_dask(tasks, client, on_progress=None, on_done=None):
    """Submit the tasks to a dask.distributed ``client``; each output bag comes back as
    bytes and is written into its task's outdir here. Returns the results in task order."""
    from distributed import as_completed
    token = hashlib.sha256(f'{time.time_ns()}-{os.getpid()}'.encode()).hexdigest()[:12]
    futures = {client.submit(run_task, t, transfer=True, pure=False, key=f'wavebias-process-{t["bag"]}-{token}'): t
               for t in sorted(tasks, key=lambda t: -t['weight'])}     # the biggest bags first
    results = {}
    for fut in as_completed(list(futures)):
        t = futures[fut]
        try:
            r = fut.result()
        except Exception as exc:  # noqa: BLE001 - a killed worker, a lost connection
            r = _died(t, f'the cluster could not run this bag: {type(exc).__name__}: {exc}')
        data = r.pop('output_bytes', None)
        if data is not None:
            final = os.path.join(t['outdir'], t['output'])
            tmp = final + '.partial'
            with open(tmp, 'wb') as fh:
                fh.write(data)
            os.replace(tmp, final)
        fut.release()
        results[t['index']] = r
        if on_progress is not None:
            on_progress(t['index'], 1.0)
        if on_done is not None:
            on_done(r)
    return [results[t['index']] for t in tasks]


# ------------------------------------------------------------------ manifest

def load_manifest(outdir):
    path = os.path.join(outdir, MANIFEST)
    try:
        with open(path, encoding='utf-8') as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        return {'format': MANIFEST_FORMAT, 'bags': {}}
    except (OSError, ValueError) as exc:
        raise RuntimeError(f'{path}: cannot be read ({exc}); remove it or use --overwrite') from None
    if not isinstance(doc, dict) or doc.get('format') != MANIFEST_FORMAT:
        raise RuntimeError(f'{path}: not a wavebias fleet manifest')
    doc.setdefault('bags', {})
    return doc


def save_manifest(outdir, manifest):
    manifest['updated_utc'] = time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())
    path = os.path.join(outdir, MANIFEST)
    tmp = path + '.tmp'
    with open(tmp, 'w', encoding='utf-8') as fh:
        json.dump(manifest, fh, indent=1, sort_keys=True)
    os.replace(tmp, path)


def manifest_entry(task, result, fp):
    out = os.path.join(task['outdir'], task['output'])
    code = code_version()
    return {'input': task['input'], 'input_fingerprint': fp, 'params_file': task['params_file'],
            'params_sha256': task['params_sha256'], 'platform': task['platform'],
            'git': code['git'], 'code_sha256': code['sha256'],
            'output': task['output'] if result['status'] != 'error' else None,
            'output_size': os.path.getsize(out) if result['status'] != 'error' and os.path.exists(out) else None,
            'summary': f'{task["bag"]}.summary.json',
            'status': result['status'], 'error': result['error'],
            'seconds': result.get('seconds'), 'cpu_seconds': result.get('cpu_seconds'),
            'finished_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}


def already_done(task, entry, fp):
    """True when ``entry`` (the manifest's) says this task finished with the same input,
    parameters, platform and code, and its output and summary are still in OUTDIR."""
    if not entry or entry.get('status') not in ('ok', 'truncated') or fp is None:
        return False
    code = code_version()
    same = (entry.get('input') == task['input'] and entry.get('input_fingerprint') == json.loads(json.dumps(fp))
            and entry.get('params_sha256') == task['params_sha256'] and entry.get('platform') == task['platform']
            and entry.get('code_sha256') == code['sha256'])
    if not same:
        return False
    out = os.path.join(task['outdir'], task['output'])
    summ = os.path.join(task['outdir'], entry.get('summary') or '')
    return (os.path.isfile(out) and os.path.getsize(out) == entry.get('output_size')
            and os.path.isfile(summ))
