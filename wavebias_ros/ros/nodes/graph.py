"""Isolated ROS 2 (DDS) graphs for tests and tools, and small waiting helpers.

Conventions followed
--------------------
* Isolation = a fresh ``rclpy.context.Context`` initialised on its own domain id with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the Jazzy replacement of
  ``ROS_LOCALHOST_ONLY``): nothing leaves the machine, and graphs on different domain ids
  do not discover each other. Domain ids come from `unique_domain_id`: 1..100 (0, the
  default domain, is never used), starting at an offset derived from the process id and
  stepping with a per-process counter, skipping ids held by a live context of this
  process or -- via advisory lock files ``$TMPDIR/wavebias_ros_domain_<id>.lock`` -- of
  another process (parallel test runs). Fast DDS ports stay in range for these ids. Set
  ``WAVEBIAS_ROS_DOMAIN_ID`` to force one id (e.g. when running tests alongside
  another suite).
* rclpy signal handlers are *not* installed for these contexts (``SignalHandlerOptions.NO``),
  so Ctrl-C reaches Python as ``KeyboardInterrupt`` and pytest behaves normally.
* `GraphContext` is a ``Context`` that also tracks the nodes, executors and spin threads
  made through it; `GraphContext.close` (run by `ros_context` on exit) shuts the
  executors down, joins the spin threads, destroys the nodes, then shuts the context down,
  so no DDS thread is left behind to hang the interpreter at exit.
"""
import contextlib
import itertools
import os
import tempfile
import threading
import time

from rclpy.context import Context

__all__ = ['DISCOVERY_RANGE_ENV', 'unique_domain_id', 'release_domain_id', 'GraphContext',
           'ros_context',
           'spin_until', 'wait_for', 'wait_for_matched']

DISCOVERY_RANGE_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
DOMAIN_ENV = 'WAVEBIAS_ROS_DOMAIN_ID'
_counter = itertools.count()
_lock = threading.Lock()
_in_use = set()
_lock_fds = {}


def _try_lock(d):
    """Claim domain ``d`` across processes with an advisory lock file (released by the OS
    if the process dies); True if claimed or if locking is unavailable here."""
    try:
        import fcntl
        path = os.path.join(tempfile.gettempdir(), f'wavebias_ros_domain_{d}.lock')
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except (ImportError, OSError):
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _lock_fds[d] = fd
    return True


def unique_domain_id():
    """A domain id in 1..100 held by no other live context made here, nor -- through a
    lock file in the temp directory -- by another process using this module (e.g. test
    runs in parallel). Release it with `release_domain_id` (`ros_context` does)."""
    forced = os.environ.get(DOMAIN_ENV)
    if forced:
        return int(forced)
    base = (os.getpid() * 37) % 100
    with _lock:
        for _ in range(100):
            d = 1 + (base + next(_counter)) % 100
            if d not in _in_use and _try_lock(d):
                _in_use.add(d)
                return d
    raise RuntimeError('all ROS domain ids 1..100 are in use')


def release_domain_id(d):
    """Give back an id from `unique_domain_id`."""
    with _lock:
        _in_use.discard(d)
        fd = _lock_fds.pop(d, None)
    if fd is not None:
        os.close(fd)                       # closing drops the flock


_release_domain_id = release_domain_id


class GraphContext(Context):
    """An rclpy ``Context`` on a known domain that cleans up what was made through it."""

    def __init__(self, domain_id, allocated=False):
        super().__init__()
        self.domain_id = int(domain_id)
        self._allocated = allocated          # from unique_domain_id: release at close
        self._nodes = []
        self._executors = []
        self._threads = []
        self._closed = False

    def create_node(self, name, **kwargs):
        """``rclpy.create_node(name, context=self, ...)``, destroyed at `close`."""
        import rclpy
        node = rclpy.create_node(name, context=self, **kwargs)
        self._nodes.append(node)
        return node

    def track(self, obj):
        """Have `close` destroy a node / shut down an executor made elsewhere."""
        from rclpy.executors import Executor
        if isinstance(obj, Executor):
            self._executors.append(obj)
        else:
            self._nodes.append(obj)
        return obj

    def create_executor(self, multi_threaded=False, num_threads=None, nodes=()):
        """A Single- or MultiThreadedExecutor on this context, with ``nodes`` added."""
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
        if multi_threaded:
            ex = MultiThreadedExecutor(num_threads=num_threads, context=self)
        else:
            ex = SingleThreadedExecutor(context=self)
        for n in nodes:
            ex.add_node(n)
        self._executors.append(ex)
        return ex

    def spin_in_background(self, executor, name='spin'):
        """Spin ``executor`` in a daemon thread until `close` (or executor shutdown)."""
        def run():
            try:
                executor.spin()
            except Exception:  # noqa: BLE001 - context shut down under the spin
                if self.ok():
                    raise
        th = threading.Thread(target=run, name=f'{name}-domain{self.domain_id}', daemon=True)
        self._threads.append(th)
        if executor not in self._executors:
            self._executors.append(executor)
        th.start()
        return th

    def close(self, timeout=5.0):
        """Shut down executors, join spin threads, destroy nodes, shut the context down."""
        if self._closed:
            return
        self._closed = True
        try:
            for ex in self._executors:
                try:
                    ex.shutdown(timeout_sec=timeout)
                except Exception:  # noqa: BLE001
                    pass
            for th in self._threads:
                th.join(timeout)
            for node in reversed(self._nodes):
                try:
                    node.destroy_node()
                except Exception:  # noqa: BLE001 - already destroyed
                    pass
            self.try_shutdown()
        finally:
            self._nodes.clear()
            self._executors.clear()
            self._threads.clear()
            if self._allocated:
                release_domain_id(self.domain_id)


@contextlib.contextmanager
def ros_context(domain_id=None, *, discovery_range='LOCALHOST', args=None):
    """An initialised `GraphContext` on a fresh domain id, cleaned up on exit.

    Sets ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (restored on exit) before ``rclpy.init``.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    allocated = domain_id is None and not os.environ.get(DOMAIN_ENV)
    did = unique_domain_id() if domain_id is None else int(domain_id)
    if not 0 <= did <= 232:
        raise ValueError(f'ROS domain id {did} outside 0..232')
    saved = os.environ.get(DISCOVERY_RANGE_ENV)
    if discovery_range:
        os.environ[DISCOVERY_RANGE_ENV] = discovery_range
    ctx = GraphContext(did, allocated=allocated)
    try:
        rclpy.init(args=list(args or []), context=ctx, domain_id=did,
                   signal_handler_options=SignalHandlerOptions.NO)
        yield ctx
    finally:
        ctx.close()
        if discovery_range:
            if saved is None:
                os.environ.pop(DISCOVERY_RANGE_ENV, None)
            else:
                os.environ[DISCOVERY_RANGE_ENV] = saved


def spin_until(executor, predicate, timeout=5.0, step=0.01):
    """Spin ``executor`` until ``predicate()`` is true; True on success, False on timeout.

    ``executor=None`` just polls (when another thread spins)."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return bool(predicate())
        if executor is None:
            time.sleep(min(step, remaining))
        else:
            executor.spin_once(timeout_sec=min(step, remaining))


def wait_for(predicate, timeout=5.0, step=0.005):
    """Poll ``predicate()`` (no spinning) until true or ``timeout``; returns the result."""
    return spin_until(None, predicate, timeout, step)


def wait_for_matched(publishers=(), subscriptions=(), timeout=5.0, executor=None, count=1):
    """Wait until every publisher has >= ``count`` matched subscriptions and every
    subscription >= ``count`` matched publishers (discovery runs in DDS threads, so no
    spinning is needed; pass ``executor`` to keep callbacks flowing meanwhile)."""
    pubs, subs = list(publishers), list(subscriptions)

    def matched():
        return all(p.get_subscription_count() >= count for p in pubs) and \
            all(s.get_publisher_count() >= count for s in subs)
    return spin_until(executor, matched, timeout)
