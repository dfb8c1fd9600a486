"""The three nodes together: parameters files, offline processing of a bag, a live run.

`process_bag` runs the suite's processors over a bag in log-time order without DDS, as
fast as the processors go: each input message is handed to the processors subscribed to
its topic, their outputs to the processors subscribed to those (AHRS -> spectrum ->
correction), timers are driven by bag time, and everything (inputs and outputs) is
written to the output bag at the input's log time. The result is deterministic.

`run_live` starts the same processors as rclpy nodes in one process.
"""
import importlib
import logging
import yaml

from .processor import ParameterError
from .router import MessageDecoder, Router
from ..wire import topics

SUITE = (
    ('ahrs_node', 'wavebias_ros.ros.nodes.ahrs_processor', 'AhrsProcessor'),
    ('spectrum_node', 'wavebias_ros.ros.nodes.spectrum_processor', 'SpectrumProcessor'),
    ('correction_node', 'wavebias_ros.ros.nodes.correction_processor', 'CorrectionProcessor'),
)
DIAGNOSTICS_TOPIC = topics.DIAGNOSTICS
DIAGNOSTICS_PERIOD_NS = 1_000_000_000

log = logging.getLogger('wavebias')


def processor_classes():
    return [getattr(importlib.import_module(mod), cls) for _, mod, cls in SUITE]


def load_params_file(path, namespace=None):
    """Parameters per node from a ROS 2 parameters YAML, as a live node of the suite gets them
    from ``--params-file`` (``{node name: {parameter: value}}``).

    The sections that apply to a node are those rcl applies to it by its fully qualified name
    ``namespace/node``: ``/**`` first (every node), then, in the file's order, every key that
    matches it (``ahrs_node`` and ``/ahrs_node`` in the root namespace, ``/vehicle/ahrs_node``,
    and the wildcards ``*`` (one name) and ``**`` (any names)); a later section's value wins.
    Nested mappings become dotted names (``qos_overrides./adcp/pings.subscription.depth``), as
    rcl and `rclpy.parameter.parameter_dict_from_yaml_file` name them. Values keep their YAML
    types, quoted strings included (``gamma: '-0.5'`` is the string a live node gets; rclpy's
    Python loader, which re-reads every value from its text, would make it a float):
    test/test_params_file.py checks both against a live node given the same file.

    ``namespace`` None: the one namespace the file's sections for the suite's nodes are under
    (the root namespace if they name none); a file with sections for the suite's nodes under
    two namespaces needs ``namespace``. Raises ParameterError for a malformed file.
    """
    if path is None:
        return {}
    try:
        with open(path) as fh:
            doc = yaml.safe_load(fh) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError('wavebias', 'params_file', f'cannot be read: {exc}')
    if not isinstance(doc, dict):
        raise ParameterError('wavebias', 'params_file', 'must map node names to ros__parameters')
    for key, section in doc.items():
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'), dict):
            raise ParameterError('wavebias', 'params_file', f'{key!r}: not a ROS parameter section '
                                 '(node name: ros__parameters: {...})')
    names = [name for name, _, _ in SUITE]
    if namespace is None:
        namespace = _namespace_of(doc, names)
    namespace = '/' + namespace.strip('/') if namespace.strip('/') else ''
    out = {}
    for name in names:
        fqn = f'{namespace}/{name}'
        keys = ['/**'] if '/**' in doc else []
        keys += [k for k in doc if k != '/**' and _node_key_matches(str(k), fqn)]
        params = {}
        for k in keys:
            params.update(_flatten(doc[k]['ros__parameters']))
        out[name] = params
    return out


def _flatten(mapping, prefix=''):
    """``{'a': {'b': 1}}`` -> ``{'a.b': 1}`` (rcl's names of nested parameters)."""
    out = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def _node_key_matches(key, fqn):
    """Whether a parameters file's node key (``/vehicle/ahrs_node``, ``ahrs_node``, ``/**/ahrs_node``,
    ``/*/ahrs_node``) names the node ``fqn``, as rcl matches them."""
    import re
    parts = [p for p in key.strip('/').split('/') if p]
    pattern = ''
    for p in parts:
        pattern += '(/[^/]+)*' if p == '**' else '/[^/]+' if p == '*' else '/' + re.escape(p)
    return re.fullmatch(pattern, fqn) is not None


def _namespace_of(doc, names):
    """The namespace of the file's sections for the suite's nodes ('' for the root)."""
    spaces = set()
    for key in doc:
        key = str(key)
        if '*' in key:
            continue
        ns, _, node = ('/' + key.strip('/')).rpartition('/')
        if node in names:
            spaces.add(ns)
    if len(spaces) > 1:
        raise ParameterError('wavebias', 'params_file', 'has sections for the nodes under several '
                             f'namespaces ({", ".join(sorted(s or "/" for s in spaces))}): give the namespace '
                             '(wavebias process --namespace NS)')
    return spaces.pop() if spaces else ''


def make_processors(params_by_node, offline):
    """Instantiate the suite's processors (offline: the spectrum estimate runs synchronously)."""
    procs = []
    for cls in processor_classes():
        p = dict(params_by_node.get(cls.NAME, {}))
        p.pop('use_sim_time', None)
        p.pop('input_reliability', None)
        for name in [k for k in p if k.startswith('qos_overrides.')]:
            del p[name]   # DDS settings of the live node shell (node.py), not the processor's
        if offline and 'asynchronous' in cls.PARAMETERS:
            p['asynchronous'] = False
        procs.append(cls(p, logger=log))
    return procs


def process_bag(bag_path, out_path, params_file=None, progress=None, overwrite=False, namespace=None):
    """Run the suite over ``bag_path`` and write inputs and outputs to ``out_path``.

    The high-rate sensor messages (Imu, MagneticField) are decoded by `cdr` into light
    read-only objects, everything else by rclpy; outputs are serialized by `cdr.serialize`
    (the same bytes as rclpy's, with zeroed padding).
    ``namespace``: the nodes' namespace for the parameters file's sections (`load_params_file`;
    None: the file's own). Returns a dict of counts (messages read, written, per-processor counts).
    """
    from diagnostic_msgs.msg import DiagnosticArray

    from ..bag.bagfile import BagReader, BagWriter
    from ..wire.cdr import serialize
    from ..wire.messages import ns_to_stamp

    procs = make_processors(load_params_file(params_file, namespace), offline=True)
    out_types = {t: ty for p in procs for t, ty in p.OUTPUTS.items()}
    out_types.setdefault(DIAGNOSTICS_TOPIC, 'diagnostic_msgs/msg/DiagnosticArray')
    next_tick = {id(p): None for p in procs}
    counts = {'read': 0, 'written': 0}

    reader = BagReader(bag_path)
    in_topics = reader.topics()
    total = max(reader.message_count(), 1)
    with BagWriter(out_path, overwrite=overwrite) as writer:
        for topic, type_name in in_topics.items():
            writer.add_topic(topic, type_name)
        for topic, type_name in out_types.items():
            if topic not in in_topics:
                writer.add_topic(topic, type_name)
        decode = MessageDecoder()
        next_diag = None
        last_ns = 0

        def write(topic, msg, t_ns):
            writer.write(topic, serialize(msg), t_ns)
            counts['written'] += 1

        router = Router(procs, write)
        timed = [(p, int(p.TICK_PERIOD * 1e9)) for p in procs if p.TICK_PERIOD]
        next_due = None  # the earliest tick or diagnostics record due

        def run_timers(t_ns):
            nonlocal next_diag, next_due
            if next_due is not None and t_ns < next_due:
                return
            for p, period in timed:
                if next_tick[id(p)] is None:
                    next_tick[id(p)] = t_ns + period
                while next_tick[id(p)] <= t_ns:
                    router.tick(p, next_tick[id(p)])
                    next_tick[id(p)] += period
            if next_diag is None:
                next_diag = t_ns + DIAGNOSTICS_PERIOD_NS
            while next_diag <= t_ns:
                arr = DiagnosticArray()
                arr.header.stamp = ns_to_stamp(next_diag)
                arr.status = [p.status(next_diag) for p in procs]
                writer.write(DIAGNOSTICS_TOPIC, serialize(arr), next_diag)
                counts['written'] += 1
                next_diag += DIAGNOSTICS_PERIOD_NS
            next_due = min([next_diag] + [next_tick[id(p)] for p, _ in timed])

        routes = router.routes
        for record in reader.messages():
            topic, type_name, t_ns, raw = record[0], record[1], record[2], record[3]
            counts['read'] += 1
            last_ns = t_ns
            run_timers(t_ns)
            writer.write(topic, raw, t_ns)
            counts['written'] += 1
            subscribers = routes.get(topic)
            if subscribers:
                try:
                    msg = decode(type_name, raw)
                except Exception as exc:  # a corrupt record: count it, carry on
                    for p in subscribers:
                        p.counts['dropped'] += 1
                        p.warn(f'{topic}: cannot deserialize a message: {exc}')
                    continue
                router.deliver(topic, msg, t_ns)
            if progress is not None and counts['read'] % 5000 == 0:
                progress(counts['read'] / total, f"{counts['read']} messages")
        # let pending work (pings waiting for attitude) time out, then a last diagnostics record
        run_timers(last_ns + 5_000_000_000)
        if reader.truncated:
            log.warning('%s: the input bag is truncated; processed what could be read', bag_path)
        counts['truncated_input'] = bool(reader.truncated)
    counts.update({p.NAME: dict(p.counts) for p in procs})
    if progress is not None:
        progress(1.0, f"{counts['read']} messages")
    return counts


def start_suite(context=None, params_by_node=None, composed=True, use_sim_time=None,
                input_reliability=None):
    """The three nodes on ``context``: composed (one `node.Container`, messages between the
    nodes handed over in-process) or each a container of its own (their messages go through
    DDS). Parameters come from ``--ros-args`` (the context's arguments) and, as overrides,
    from ``params_by_node`` (``{node name: {name: value}}``); ``use_sim_time`` and
    ``input_reliability``, when given, are set on every node. Returns the nodes."""
    from rclpy.parameter import Parameter

    from .node import Container, ProcessorNode

    nodes = []
    try:
        for cls in processor_classes():
            params = dict((params_by_node or {}).get(cls.NAME, {}))
            if use_sim_time is not None:
                params['use_sim_time'] = bool(use_sim_time)
            if input_reliability is not None:
                params['input_reliability'] = input_reliability
            overrides = [Parameter(k, value=v) for k, v in params.items()]
            nodes.append(ProcessorNode(cls, context=context, subscribe=not composed,
                                       parameter_overrides=overrides))
        if composed:
            Container(nodes)
    except Exception:
        for n in nodes:
            n.destroy_node()
        raise
    return nodes


def run_live(params_file=None, ros_args=(), context=None, executor='events', composed=True):
    """Start the three nodes in this process and spin until shutdown (Ctrl-C)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from .node import make_executor, spin

    args = ['wavebias', '--ros-args', *ros_args]
    if params_file:
        args += ['--params-file', str(params_file)]
    own_context = context is None
    if own_context:
        rclpy.init(args=args)
    nodes = []
    # one thread: the heavy work (spectrum estimates, bias predictions) runs in the
    # processors' worker threads
    ex = make_executor(executor, context=context) if isinstance(executor, str) else executor
    try:
        nodes = start_suite(context, composed=composed)
        for n in nodes:
            ex.add_node(n)
        spin(ex, context=context)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # Ctrl-C shuts the context down under the executor; a take on a dead context then
        # fails with a RuntimeError: that is a stop, not an error
        if rclpy.ok(context=context):
            raise
    finally:
        ex.shutdown()
        for n in nodes:
            close = getattr(n.processor, 'close', None)
            if close is not None:
                close()
            n.destroy_node()
        if own_context and rclpy.ok():
            rclpy.shutdown()


def run_processes(params_file=None, ros_args=(), executor='events'):
    """The three nodes, each in a process of its own (``python -m wavebias_ros.ros.nodes.entry_points
    NAME --ros-args ...``), until Ctrl-C or SIGTERM, which is passed on to them. Returns
    the worst exit status of the three."""
    import signal
    import subprocess
    import sys
    import time

    procs = []
    for name, _, _ in SUITE:
        cmd = [sys.executable, '-m', 'wavebias_ros.ros.nodes.entry_points', name, '--executor', executor,
               '--ros-args', *ros_args]
        if params_file:
            cmd += ['--params-file', str(params_file)]
        procs.append(subprocess.Popen(cmd))

    def forward(signum, frame):
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)

    saved = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while True:
            codes = [p.poll() for p in procs]
            if all(c is not None for c in codes):
                break
            if any(c not in (None, 0) for c in codes):
                forward(signal.SIGINT, None)  # one failed (a bad parameter): stop the others
            time.sleep(0.1)
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
        for p in procs:
            if p.poll() is None:
                p.kill()
    return max(p.returncode for p in procs)
