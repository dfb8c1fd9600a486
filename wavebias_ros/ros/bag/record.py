"""`Recorder`: record topics of a ROS 2 graph into a rosbag2 MCAP bag, like
``ros2 bag record``.

Conventions followed
--------------------
* Subscriptions are ``raw=True``: the serialized CDR bytes received are written as they
  are (no deserialization), so a replay -> record round trip is byte-identical.
* Log time = receive time: the ``received_timestamp`` the middleware reports in the
  message info (system clock, ns) -- or ``node.get_clock().now()`` with
  ``use_node_clock=True`` (sim time when the node uses it, as ``ros2 bag record
  --use-sim-time``). Publish time = the ``source_timestamp`` (send time) when the
  middleware gives one, else the log time; MCAP ``sequence`` = the publication sequence
  number.
* ``topics``: a mapping ``{topic: type}`` subscribes at once; a list of names subscribes
  each as soon as discovery shows its type; None records every topic discovered (except
  ``exclude``). Discovery polls the graph every ``discovery_period`` s with a timer on
  ``node``, so the node must be spun for it (and for the callbacks) -- by any executor.
* Requested QoS (as rosbag2 adapts requests to offers): reliable if every publisher
  offers reliable (or none is known yet), else best-effort; transient-local if every
  publisher offers it, else volatile; keep-last ``depth`` (default 1000).
  ``qos_overrides={topic: QoSProfile}`` wins.
* A topic enters the bag on its first message, with the publishers' offered QoS
  (``offered_qos_profiles``) and type hash from the graph; subscribed topics that got no
  message are added at `stop`, so the bag lists them.
* `stop` destroys the subscriptions and timer and closes the bag (unless a `BagWriter`
  was passed in, which then stays open and is only flushed). Thread-safe with
  multi-threaded executors; messages arriving after `stop` are dropped.
"""
import logging
import threading
import time
from collections import defaultdict

from .bagfile import BagWriter, default_qos_profiles, qos_profile_to_dict
from ..wire.messages import canonical_type, get_message, type_hash

__all__ = ['Recorder']

log = logging.getLogger(__name__)


class Recorder:
    """Record ``topics`` seen by ``node`` into ``out_path`` (``.mcap`` file or folder)."""

    def __init__(self, node, out_path, topics=None, *, compression='zstd', chunk_size=None,
                 depth=1000, exclude=(), discovery_period=0.1, use_node_clock=False,
                 qos_overrides=None, overwrite=False):
        self.node = node
        if isinstance(out_path, BagWriter):
            self.writer = out_path
            self._owns_writer = False
        else:
            kw = {} if chunk_size is None else {'chunk_size': chunk_size}
            self.writer = BagWriter(out_path, compression=compression, overwrite=overwrite, **kw)
            self._owns_writer = True
        self.path = self.writer.path
        self.depth = int(depth)
        self.exclude = set(exclude)
        self.use_node_clock = bool(use_node_clock)
        self.qos_overrides = dict(qos_overrides or {})
        self.counts = defaultdict(int)
        self.stopped = False
        self._lock = threading.Lock()
        self._subs = {}
        self._types = {}
        self._added = set()
        self._timer = None
        self._pending = None           # names waiting for a type; None = record everything
        self._all = topics is None
        if topics is not None and hasattr(topics, 'items'):
            for topic, type_name in topics.items():
                self._subscribe(topic, canonical_type(type_name))
        elif topics is not None:
            self._pending = set(topics) - self.exclude
        if self._all or self._pending:
            self._discover()
            self._timer = node.create_timer(float(discovery_period), self._discover)

    # -- information
    @property
    def topics(self):
        """``{topic: type}`` subscribed so far."""
        return dict(self._types)

    @property
    def message_count(self):
        return sum(self.counts.values())

    @property
    def subscriptions(self):
        return dict(self._subs)

    def publisher_counts(self):
        return {t: s.get_publisher_count() for t, s in self._subs.items()}

    def wait_for_publishers(self, count=1, timeout=5.0, topics=None):
        """Block until each subscription (of ``topics``) has >= ``count`` matched
        publishers; False on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            names = list(self._subs) if topics is None else list(topics)
            if all(t in self._subs and self._subs[t].get_publisher_count() >= count
                   for t in names):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    # -- subscribing
    def _request_qos(self, topic):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        if topic in self.qos_overrides:
            return self.qos_overrides[topic]
        infos = self._publisher_infos(topic)
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        transient = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        if infos and not reliable and any(
                i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos):
            log.warning('some, not all, publishers on %s offer reliable; recording best-effort',
                        topic)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)

    def _publisher_infos(self, topic):
        try:
            return [i for i in self.node.get_publishers_info_by_topic(topic)
                    if i.node_name != self.node.get_name() or
                    i.node_namespace != self.node.get_namespace()]
        except Exception:  # noqa: BLE001 - node being destroyed
            return []

    def _subscribe(self, topic, type_name):
        with self._lock:
            if self.stopped or topic in self._subs or topic in self.exclude:
                return
            msg_cls = get_message(type_name)
            qos = self._request_qos(topic)
            sub = self.node.create_subscription(msg_cls, topic, self._callback_for(topic), qos,
                                                raw=True)
            self._subs[topic] = sub
            self._types[topic] = type_name
            if self._pending is not None:
                self._pending.discard(topic)
        log.debug('recording %s [%s]', topic, type_name)

    def _discover(self):
        if self.stopped:
            return
        if not self._all and not self._pending:
            if self._timer is not None:
                self._timer.cancel()
            return
        try:
            names_types = self.node.get_topic_names_and_types()
        except Exception:  # noqa: BLE001 - node/context going away
            return
        for name, types in names_types:
            if name in self._subs or name in self.exclude:
                continue
            if not self._all and name not in self._pending:
                continue
            if not types:
                continue
            if len(types) > 1:
                log.warning('topic %s has several types %s; recording %s', name, types, types[0])
            try:
                self._subscribe(name, canonical_type(types[0]))
            except Exception as exc:  # noqa: BLE001 - unknown type package
                log.warning('cannot record %s [%s]: %s', name, types[0], exc)
                self.exclude.add(name)

    def _add_topic_locked(self, topic):
        infos = self._publisher_infos(topic)
        profiles = [qos_profile_to_dict(i.qos_profile) for i in infos] or default_qos_profiles()
        hash_ = ''
        for i in infos:
            hash_ = str(getattr(i, 'topic_type_hash', '') or '')
            if hash_:
                break
        if not hash_.startswith('RIHS'):
            hash_ = type_hash(self._types[topic])
        self.writer.add_topic(topic, self._types[topic], profiles, type_description_hash=hash_)
        self._added.add(topic)

    def _callback_for(self, topic):
        def callback(data, info=None):
            if self.use_node_clock:
                recv = self.node.get_clock().now().nanoseconds
            else:
                recv = (info or {}).get('received_timestamp') or time.time_ns()
            sent = (info or {}).get('source_timestamp') or recv
            seq = (info or {}).get('publication_sequence_number') or 0
            with self._lock:
                if self.stopped:
                    return
                if topic not in self._added:
                    self._add_topic_locked(topic)
                self.writer.write(topic, data, recv, publish_time_ns=sent, sequence=seq)
                self.counts[topic] += 1
        return callback

    # -- stopping
    def stop(self):
        """Stop recording: destroy subscriptions and timer, add topics without messages,
        close the bag (or flush a writer passed in). Returns the bag path."""
        with self._lock:
            if self.stopped:
                return self.path
            self.stopped = True
            subs = dict(self._subs)
            for topic in self._types:
                if topic not in self._added:
                    try:
                        self._add_topic_locked(topic)
                    except Exception as exc:  # noqa: BLE001
                        log.warning('cannot add topic %s to the bag: %s', topic, exc)
        if self._timer is not None:
            try:
                self.node.destroy_timer(self._timer)
            except Exception:  # noqa: BLE001
                pass
            self._timer = None
        for sub in subs.values():
            try:
                self.node.destroy_subscription(sub)
            except Exception:  # noqa: BLE001
                pass
        with self._lock:
            if self._owns_writer:
                self.writer.close()
            elif not self.writer.closed:
                self.writer.flush()
        return self.path

    close = stop

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False
