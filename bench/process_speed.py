"""Speed of ``wavebias process`` (offline processing of a bag) as a multiple of real time.

For each bag (default: bags/asv_down.mcap, float_up.mcap, auv_propelled.mcap, 1500 s of
data each) with its parameters file config/<name>.yaml, runs
``suite.process_bag(bag, <tmp>/out.mcap, params_file)`` -- the code behind ``wavebias
process`` -- and prints the bag duration, the wall time, the multiple of real time
(duration / wall) against the target of 200x, and their ratio (>= 1 meets the target).

Then a second, instrumented run of the same bag gives the breakdown of where the time
goes: the time inside each processor's ``handle`` per input topic (and ``tick``), the
bag read (MCAP chunk decompression and record iteration), the decoding of the inputs
the processors subscribe to (the fast decoders of ``wavebias_ros.ros.wire.cdr`` for Imu and
MagneticField where process_bag uses them, rclpy's CDR deserialization for the rest),
CDR serialization of their outputs (``cdr.serialize``, the fast encoders, falling back to
rclpy), the bag write
(MCAP chunking and zstd compression, including the final ``close``), the diagnostics
statuses, and the rest (process_bag's own routing and timer loop). Rows ``a > b`` are
parts of the handle ``a`` timed separately (the estimator update, the output messages,
the correction node's ping processing, which runs inside whichever input's handle
releases the ping -- usually the attitude that covers its stamp -- and its bias
prediction); they are wrapped only if those internals exist. Times are exclusive: a
timed call made inside another timed call is subtracted from the outer one. The
instrumented run is slower than the plain one by the timers' cost (printed); the
headline figure is the plain run's.

No DDS graph is involved (process_bag never touches the middleware); the discovery range
is still set to LOCALHOST in case an imported module starts one.

Run: .venv/bin/python bench/process_speed.py [--bags asv_down float_up ...]
     [--no-breakdown | --breakdown-only]
"""
import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench_common import machine_line  # noqa: E402

TARGET_MULTIPLE = 200.0
DEFAULT_BAGS = ('asv_down', 'float_up', 'auv_propelled')




# ------------------------------------------------------------------ exclusive timers

class Timers:
    """Exclusive wall time per key: a timed call inside a timed call is charged to the inner key."""

    def __init__(self):
        self.total = {}      # key -> exclusive seconds
        self.calls = {}
        self._stack = []     # [key, start, child_seconds]
        self._undo = []

    def enter(self, key):
        self._stack.append([key, time.perf_counter(), 0.0])

    def leave(self):
        key, start, child = self._stack.pop()
        elapsed = time.perf_counter() - start
        self.total[key] = self.total.get(key, 0.0) + elapsed - child
        self.calls[key] = self.calls.get(key, 0) + 1
        if self._stack:
            self._stack[-1][2] += elapsed

    def wrap_function(self, owner, name, key):
        """Time ``owner.name``; ``key`` is a string or a function of the call's arguments."""
        orig = getattr(owner, name)
        timers = self
        key_of = key if callable(key) else (lambda *a, **k: key)

        def timed(*args, **kwargs):
            timers.enter(key_of(*args, **kwargs))
            try:
                return orig(*args, **kwargs)
            finally:
                timers.leave()
        timed.__wrapped__ = orig
        self._undo.append((owner, name, owner.__dict__.get(name, _MISSING)))
        setattr(owner, name, timed)

    def wrap_generator(self, owner, name, key):
        """Time every step of the generator a method returns (the work happens in next())."""
        orig = getattr(owner, name)
        timers = self

        def timed(*args, **kwargs):
            it = orig(*args, **kwargs)
            while True:
                timers.enter(key)
                try:
                    item = next(it)
                except StopIteration:
                    return
                finally:
                    timers.leave()
                yield item
        self._undo.append((owner, name, owner.__dict__.get(name, _MISSING)))
        setattr(owner, name, timed)

    def wrap_mapping(self, mapping, key):
        """Time every function stored in the dict ``mapping`` (e.g. a table of decoders)."""
        saved = dict(mapping)
        timers = self
        for name, fn in saved.items():
            def timed(*args, _fn=fn, **kwargs):
                timers.enter(key)
                try:
                    return _fn(*args, **kwargs)
                finally:
                    timers.leave()
            mapping[name] = timed
        self._undo.append((mapping, None, saved))

    def restore(self):
        for owner, name, old in reversed(self._undo):
            if name is None:
                owner.clear()
                owner.update(old)
            elif old is _MISSING:
                delattr(owner, name)
            else:
                setattr(owner, name, old)
        self._undo.clear()

    def overhead_per_call(self, n=20000):
        """Cost (s) that one timed call adds, measured on a no-op."""
        class Probe:
            def noop(self):
                return None
        p = Probe()
        t0 = time.perf_counter()
        for _ in range(n):
            p.noop()
        bare = time.perf_counter() - t0
        t = Timers()
        t.wrap_function(Probe, 'noop', 'x')
        t0 = time.perf_counter()
        for _ in range(n):
            p.noop()
        timed = time.perf_counter() - t0
        t.restore()
        return max(timed - bare, 0.0) / n


_MISSING = object()


# ------------------------------------------------------------------ runs

def resolve_bag(name):
    p = Path(name)
    if p.suffix == '.mcap' or p.exists():
        bag = p if p.is_absolute() else (Path.cwd() / p)
        stem = p.stem
    else:
        bag, stem = ROOT / 'bags' / f'{name}.mcap', name
    params = ROOT / 'config' / f'{stem}.yaml'
    if not bag.exists():
        raise SystemExit(f'process_speed: no bag {bag}')
    return bag, (params if params.exists() else None), stem


def bag_duration(bag):
    from wavebias_ros.ros.bag.bagfile import BagReader
    r = BagReader(bag)
    t0, t1 = r.time_range()
    return (t1 - t0) * 1e-9 if t0 is not None else 0.0, r.message_count()


def run_once(bag, params, timers=None):
    from wavebias_ros.ros.nodes import suite
    with tempfile.TemporaryDirectory(prefix='wavebias_bench_') as tmp:
        out = os.path.join(tmp, 'out.mcap')
        t0 = time.perf_counter()
        counts = suite.process_bag(str(bag), out, str(params) if params else None)
        wall = time.perf_counter() - t0
        size = os.path.getsize(out)
    return wall, counts, size


def instrument(timers):
    import rclpy.serialization as ser

    from wavebias_ros.ros.bag import bagfile as bagmod
    from wavebias_ros.ros.nodes.suite import processor_classes
    for cls in processor_classes():
        short = cls.NAME
        # handle(self, topic, msg, now_ns): one key per input topic
        timers.wrap_function(cls, 'handle', lambda self, topic, *a, _n=short, **k: f'{_n}.handle {topic}')
        timers.wrap_function(cls, 'tick', f'{short}.tick')
        timers.wrap_function(cls, 'status', 'diagnostics (status)')
    # finer keys inside the handles (internals the processors' authors may rename: only if present)
    from wavebias_ros import bias_correction, wave_ahrs
    from wavebias_ros.ros.nodes import ahrs_processor
    from wavebias_ros.ros.nodes import correction_processor
    optional = [
        (wave_ahrs.WaveAHRS, 'update', 'ahrs_node.handle imu/data_raw > WaveAHRS.update'),
        (ahrs_processor.AhrsProcessor, '_attitude_msg', 'ahrs_node.handle imu/data_raw > output messages'),
        (ahrs_processor.AhrsProcessor, '_motion_msg', 'ahrs_node.handle imu/data_raw > output messages'),
        (correction_processor.CorrectionProcessor, '_emit',
         'correction_node.handle * > ping processing (_emit)'),
        (correction_processor.CorrectionProcessor, '_messages',
         'correction_node.handle * > ping processing > output clouds'),
        (bias_correction.BiasPredictor, '_compute',
         'correction_node.handle * > ping processing > bias prediction'),
        (bias_correction.BiasPredictor, 'set_directional',
         'correction_node.handle wavebias/spectrum > set_directional'),
    ]
    for owner, name, key in optional:
        if callable(getattr(owner, name, None)):
            timers.wrap_function(owner, name, key)
    timers.wrap_function(bagmod.BagReader, '__init__', 'bag read')
    timers.wrap_generator(bagmod.BagReader, 'messages', 'bag read')
    timers.wrap_function(bagmod.BagWriter, '__init__', 'bag write')
    timers.wrap_function(bagmod.BagWriter, 'write', 'bag write')
    timers.wrap_function(bagmod.BagWriter, 'close', 'bag write')
    # process_bag imports these from rclpy.serialization at call time: it gets the wrappers
    timers.wrap_function(ser, 'deserialize_message', 'deserialize inputs (rclpy CDR)')
    try:  # the fast decoders of the high-rate sensor messages, where process_bag has them
        from wavebias_ros.ros.wire import cdr
        timers.wrap_mapping(cdr.DECODERS, 'decode inputs (fast CDR, ros/wire/cdr.py)')
        # process_bag imports cdr.serialize at call time; its rclpy fallback is timed inside it
        if callable(getattr(cdr, 'serialize', None)):
            timers.wrap_function(cdr, 'serialize', 'serialize outputs (CDR)')
    except (ImportError, AttributeError):
        pass
    timers.wrap_function(ser, 'serialize_message', 'serialize outputs (CDR)')


ORDER = ('bag read', 'decode inputs', 'deserialize inputs', 'ahrs_node.', 'spectrum_node.', 'correction_node.handle a',
         'correction_node.handle w', 'correction_node.handle *', 'correction_node.',
         'diagnostics (status)', 'serialize outputs (CDR)', 'bag write')


def ordered(keys):
    out = []
    for prefix in ORDER:
        out += sorted(k for k in keys if k.startswith(prefix) and k not in out)
    return out + sorted(set(keys) - set(out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--bags', nargs='+', default=list(DEFAULT_BAGS),
                    help='bag names under bags/ (with config/<name>.yaml) or .mcap paths')
    g = ap.add_mutually_exclusive_group()
    g.add_argument('--no-breakdown', action='store_true', help='plain timing run only')
    g.add_argument('--breakdown-only', action='store_true',
                   help='instrumented run only (its wall time includes the timers)')
    args = ap.parse_args(argv)

    sys.stdout.reconfigure(line_buffering=True)
    logging.getLogger('wavebias').addHandler(logging.NullHandler())  # processors' warnings: counted, not printed
    logging.getLogger('wavebias').propagate = False
    print(machine_line('wavebias process speed (suite.process_bag)'))
    print(f'# target: {TARGET_MULTIPLE:g}x real time per bag; ratio = achieved / target (>= 1 meets it)')
    print()

    rows, breakdowns = [], []
    for name in args.bags:
        bag, params, stem = resolve_bag(name)
        duration, n_msgs = bag_duration(bag)
        plain = None
        if not args.breakdown_only:
            wall, counts, size = run_once(bag, params)
            plain = wall
        inst = None
        if not args.no_breakdown:
            timers = Timers()
            per_call = timers.overhead_per_call()
            instrument(timers)
            try:
                wall_i, counts, size = run_once(bag, params, timers)
            finally:
                timers.restore()
            inst = (wall_i, timers, per_call)
        wall = plain if plain is not None else inst[0]
        rows.append((stem, duration, n_msgs, wall, counts, size, plain is None))
        if inst is not None:
            breakdowns.append((stem, *inst))
        multiple = duration / wall
        print(f'  done {stem}: {multiple:.1f}x real time ({wall:.2f} s)', file=sys.stderr, flush=True)

    print(f'{"bag":16s} {"duration":>9s} {"messages":>9s} {"wall":>8s} {"x real time":>12s} '
          f'{"target":>7s} {"ratio":>6s}')
    for stem, duration, n_msgs, wall, counts, size, instrumented in rows:
        multiple = duration / wall
        note = '  (instrumented run)' if instrumented else ''
        print(f'{stem:16s} {duration:8.1f}s {n_msgs:9d} {wall:7.2f}s {multiple:11.1f}x '
              f'{TARGET_MULTIPLE:6.0f}x {multiple / TARGET_MULTIPLE:6.2f}{note}')
    total_d = sum(r[1] for r in rows)
    total_w = sum(r[3] for r in rows)
    print(f'{"all":16s} {total_d:8.1f}s {sum(r[2] for r in rows):9d} {total_w:7.2f}s '
          f'{total_d / total_w:11.1f}x {TARGET_MULTIPLE:6.0f}x {total_d / total_w / TARGET_MULTIPLE:6.2f}')
    print()
    print('counts per processor (received / published / flagged / dropped), messages read / written, '
          'output bag size:')
    for stem, duration, n_msgs, wall, counts, size, _ in rows:
        per = '; '.join(f"{k} {c['received']}/{c['published']}/{c['flagged']}/{c['dropped']}"
                        for k, c in counts.items() if isinstance(c, dict))
        print(f'  {stem}: {per}; read {counts["read"]}, written {counts["written"]}, '
              f'{size / 1e6:.1f} MB')

    for stem, wall_i, timers, per_call in breakdowns:
        duration = next(r[1] for r in rows if r[0] == stem)
        ncalls = sum(timers.calls.values())
        overhead = ncalls * per_call
        print()
        print(f'breakdown {stem}: instrumented run {wall_i:.2f} s ({duration / wall_i:.1f}x real time); '
              f'{ncalls} timed calls, timer overhead ~{overhead:.2f} s ({per_call * 1e6:.2f} us/call, '
              'charged to the calls)')
        print('  (exclusive times; "a > b": part b of handle a timed on its own; "handle *": inside whichever '
              'handle released the ping)')
        print(f'  {"component":60s} {"calls":>8s} {"seconds":>8s} {"share":>6s} {"us/call":>9s}')
        keys = ordered(timers.total)
        accounted = 0.0
        for k in keys:
            s, n = timers.total[k], timers.calls[k]
            accounted += s
            print(f'  {k:60s} {n:8d} {s:8.2f} {100 * s / wall_i:5.1f}% {1e6 * s / max(n, 1):9.1f}')
        rest = wall_i - accounted
        print(f'  {"rest (process_bag loop: routing, timers)":60s} {"":8s} {rest:8.2f} {100 * rest / wall_i:5.1f}%')
        bag_io = sum(v for k, v in timers.total.items()
                     if k in ('bag read', 'bag write', 'serialize outputs (CDR)') or k.startswith(('decode inputs',
                                                                                                 'deserialize inputs')))
        procs = sum(v for k, v in timers.total.items() if '.handle' in k or k.endswith('.tick'))
        print(f'  => processors {100 * procs / wall_i:.0f}%, bag read/write incl. (de)serialization '
              f'{100 * bag_io / wall_i:.0f}%, rest {100 * (wall_i - procs - bag_io) / wall_i:.0f}%')


if __name__ == '__main__':
    main()
