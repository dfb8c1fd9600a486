"""The suite's processors wired together in one process (`Router`) and serialized bytes
back into messages (`MessageDecoder`): what `suite.process_bag` (offline) and the composed
`node.Container` (live) both move messages through, so that both hand every processor the
same messages in the same order. No rclpy at module level, no DDS.
"""
from collections import deque
from struct import error as StructError
from time import perf_counter_ns


class Router:
    """The suite's processors wired together in one process, with no serialization and no DDS
    hop: each message goes to the processors subscribed to its topic, in the suite's order,
    and what they publish goes on, breadth first, to the processors subscribed to that
    (AHRS -> spectrum -> correction). `wavebias process` and the live composed suite
    (`wavebias run`, `replay --with-nodes`) both move messages through this class, so they
    hand every processor the same messages in the same order.

    ``sink(topic, msg, t_ns)`` receives every output, in the order it was produced (the bag
    writer offline, the DDS publishers live).
    """

    def __init__(self, processors, sink, account=False):
        self.processors = list(processors)
        self.sink = sink
        self._call = _accounted if account else _guarded
        self.routes = {}
        for p in self.processors:
            for topic in p.INPUTS:
                self.routes.setdefault(topic, []).append(p)
        self.internal = {t for p in self.processors for t in p.OUTPUTS}
        #: the topics the processors take from outside (sensors, pings), not from each other
        self.external_inputs = [t for t in self.routes if t not in self.internal]

    def deliver(self, topic, msg, t_ns):
        """Hand an input message to its subscribers; route everything they publish."""
        for p in self.routes.get(topic, ()):
            p.counts['received'] += 1
            out = self._call(p, p.handle, topic, msg, t_ns)
            if out:
                self.emit(out, t_ns)

    def tick(self, p, t_ns):
        """Run one processor's timer work and route what it publishes."""
        out = self._call(p, p.tick, t_ns)
        if out:
            self.emit(out, t_ns)

    def emit(self, outputs, t_ns):
        queue = deque(outputs)
        while queue:
            topic, msg = queue.popleft()
            self.sink(topic, msg, t_ns)
            for q in self.routes.get(topic, ()):
                q.counts['received'] += 1
                queue.extend(self._call(q, q.handle, topic, msg, t_ns))

    def busy(self):
        """True while a processor computes in a worker thread (a spectrum estimate, a bias
        prediction) whose result is not yet out."""
        return any(p.busy() for p in self.processors)


class MessageDecoder:
    """Serialized CDR bytes -> a message: the fast read-only decoders of `cdr` for the
    high-rate sensor types (Imu, MagneticField, PointCloud2), rclpy for the rest and for
    anything those decoders do not recognise. Raises on bytes neither can read."""

    def __init__(self):
        from ..wire.cdr import DECODERS
        self._fast = DECODERS
        self._classes = {}

    def __call__(self, type_name, raw):
        fast = self._fast.get(type_name)
        if fast is not None:
            try:
                return fast(raw)
            except (ValueError, StructError):
                pass  # not the plain layout: let rclpy read it
        from rclpy.serialization import deserialize_message

        from ..wire.messages import get_message
        cls = self._classes.get(type_name) or self._classes.setdefault(type_name, get_message(type_name))
        return deserialize_message(raw, cls)


def _guarded(p, fn, *args):
    """Call a processor's handle/tick; count what it publishes; never let it raise."""
    try:
        out = list(fn(*args) or ())
        p.counts['published'] += len(out)
        return out
    except Exception as exc:  # a processor never takes the run down
        p.counts['dropped'] += 1
        p.warn(f'{type(exc).__name__}: {exc}')
        return []


def _accounted(p, fn, *args):
    """`_guarded`, adding the time the call took to ``p.cpu_ns`` (its outputs' own routing
    is not counted: it is the next processor's). Wall-clock time: the thread CPU clock is a
    system call on some virtual machines; on a core that is not shared the two agree."""
    t0 = perf_counter_ns()
    try:
        return _guarded(p, fn, *args)
    finally:
        p.cpu_ns += perf_counter_ns() - t0
