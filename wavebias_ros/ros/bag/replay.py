"""`Player`: publish a bag's messages onto a ROS 2 graph, like ``ros2 bag play``.

Conventions followed
--------------------
* One publisher per bag topic, of the topic's recorded type; the recorded CDR bytes are
  published as they are (``Publisher.publish(bytes)`` -> ``publish_raw``: no
  deserialization, byte-identical on the wire).
* QoS of each publisher: **reliable** (a reliable offer matches both reliable and
  best-effort subscriptions, and drops nothing while subscribers keep up), durability as
  recorded (``transient_local`` only if every recorded offer was, e.g. ``/tf_static``;
  else ``volatile``), history keep-last with ``depth`` (default 1000: a subscriber may lag
  up to 1000 messages on one topic before the oldest is overwritten; raise it for
  bursty bags replayed as fast as possible). ``qos_overrides={topic: QoSProfile}`` wins.
  This differs from ``ros2 bag play``, which re-offers best-effort topics best-effort.
* Pacing: message ``i`` is published at wall time ``start + (t_i - t_0) / rate``
  (monotonic clock); ``rate`` 0 or ``inf`` = as fast as possible, still in log-time order.
* ``/clock`` (``rosgraph_msgs/Clock``, same QoS) carries the bag time when
  ``publish_clock`` and the bag has no ``/clock`` of its own (else the recorded one is
  replayed): before a message whenever bag time advanced by >= 1/``clock_rate_hz``
  since the last clock, and at ``clock_rate_hz`` (wall) while waiting between messages,
  interpolated, never beyond the next message's time.
* Progress: ``progress(fraction, messages_sent)`` from the playing thread, at most every
  ``progress_period`` s and once at the end; ``fraction`` = sent / total of the loop.
* Flow control (``flow``, a `flow_control.FlowControl`): before each message the player
  waits until the subscribers may take it, so it never outruns them; the rate it reached
  is `achieved_rate`.
* Playing runs in a daemon thread (`start`, `wait`, `done`, `stop`); it needs no executor
  (publishing does not spin). Errors in the thread end playing and are kept in ``error``.
"""
import logging
import math
import threading
import time

from .bagfile import BagReader, qos_profile_from_dict
from ..wire.messages import get_message, ns_to_stamp
from ..wire import topics

__all__ = ['Player']

log = logging.getLogger(__name__)


class Player:
    """Replay ``bag_path`` (file, folder or an open `BagReader`) through ``node``."""

    def __init__(self, node, bag_path, rate=1.0, topics=None, publish_clock=True, loop=False,
                 progress=None, *, depth=1000, clock_topic=topics.CLOCK, clock_rate_hz=100.0,
                 qos_overrides=None, progress_period=0.1, flow=None):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        rate = float(rate)
        if rate < 0 or math.isnan(rate):
            raise ValueError(f'playback rate must be >= 0 (0 or inf: as fast as possible), '
                             f'got {rate}')
        self.node = node
        self.reader = bag_path if isinstance(bag_path, BagReader) else BagReader(bag_path)
        self.rate = rate
        self.paced = 0 < rate < math.inf
        self.loop = bool(loop)
        self.progress = progress
        self.progress_period = float(progress_period)
        self.depth = int(depth)
        bag_topics = self.reader.topics()
        if topics is None:
            selected = list(bag_topics)
        else:
            selected = list(dict.fromkeys(topics))
            missing = [t for t in selected if t not in bag_topics]
            if missing:
                raise ValueError(f'topic(s) {missing} not in bag {self.reader.path}; it has '
                                 f'{sorted(bag_topics)}')
        self.topics = {t: bag_topics[t] for t in selected}
        self.total = self.reader.message_count(selected) if selected else 0
        self.sent = 0
        self.sent_by_topic = {t: 0 for t in self.topics}
        self.flow = flow
        self.first_ns = self.last_ns = None    # bag time of the first and last message sent
        self.started = self.finished = None    # monotonic wall time
        self.loops = 0
        self.clock_published = 0
        self.bag_time_ns = None
        self.error = None
        overrides = dict(qos_overrides or {})

        self._publishers = {}
        for topic, type_name in self.topics.items():
            qos = overrides.get(topic) or self._qos_for(topic)
            self._publishers[topic] = node.create_publisher(get_message(type_name), topic, qos)
        self._clock_pub = None
        self._clock_cls = Clock
        self._clock_period_ns = int(1e9 / clock_rate_hz) if clock_rate_hz > 0 else 0
        self._clock_wall_period = 1.0 / clock_rate_hz if clock_rate_hz > 0 else math.inf
        if publish_clock and clock_topic not in self.topics:
            qos = overrides.get(clock_topic) or QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
            self._clock_pub = node.create_publisher(Clock, clock_topic, qos)
        self._stop = threading.Event()
        if flow is not None and flow.stop is None:
            flow.stop = self._stop
        self._done = threading.Event()
        self._thread = None
        self._last_clock_ns = None
        self._last_clock_wall = -math.inf
        self._last_progress = -math.inf

    # -- setup helpers
    def _qos_for(self, topic):
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
        recorded = self.reader.qos_profiles(topic)
        base = dict(recorded[0]) if recorded else {}
        base['history'] = 'keep_last'
        qos = qos_profile_from_dict(base, depth=self.depth)
        qos.reliability = ReliabilityPolicy.RELIABLE
        all_tl = bool(recorded) and all(p['durability'] == 'transient_local' for p in recorded)
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL if all_tl else DurabilityPolicy.VOLATILE
        return qos

    @property
    def publishers(self):
        """``{topic: publisher}`` (``'/clock'`` included when published)."""
        pubs = dict(self._publishers)
        if self._clock_pub is not None:
            pubs[self._clock_pub.topic_name] = self._clock_pub
        return pubs

    def subscription_counts(self):
        return {t: p.get_subscription_count() for t, p in self.publishers.items()}

    def wait_for_subscribers(self, count=1, timeout=5.0, include_clock=True):
        """Block until every publisher has >= ``count`` matched subscriptions; False on
        timeout."""
        pubs = list(self._publishers.values())
        if include_clock and self._clock_pub is not None:
            pubs.append(self._clock_pub)
        deadline = time.monotonic() + timeout
        while True:
            if all(p.get_subscription_count() >= count for p in pubs):
                return True
            if time.monotonic() >= deadline or self._stop.is_set():
                return False
            time.sleep(0.005)

    # -- control
    def start(self):
        """Start playing in a background thread (no-op if already started)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name='wavebias-player',
                                            daemon=True)
            self._thread.start()
        return self

    def play(self, timeout=None):
        """Start and block until done; True if finished within ``timeout``."""
        self.start()
        return self.wait(timeout)

    def wait(self, timeout=None):
        """Block until playing ends (or ``timeout`` s); True if it ended."""
        return self._done.wait(timeout)

    @property
    def done(self):
        return self._done.is_set()

    @property
    def fraction(self):
        if not self.total:
            return 1.0 if self.done else 0.0
        return min(1.0, (self.sent - self.loops * self.total) / self.total) if self.loop \
            else min(1.0, self.sent / self.total)

    def stop(self, timeout=5.0):
        """Stop playing and wait for the thread."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._done.set()

    def close(self):
        """Stop and destroy the publishers."""
        self.stop()
        for pub in self.publishers.values():
            try:
                self.node.destroy_publisher(pub)
            except Exception:  # noqa: BLE001
                pass
        self._publishers.clear()
        self._clock_pub = None

    # -- playing
    def _publish_clock(self, t_ns):
        if self._clock_pub is None:
            return
        if self._last_clock_ns is not None and t_ns < self._last_clock_ns:
            return                              # the clock never runs backwards in a loop
        msg = self._clock_cls()
        msg.clock = ns_to_stamp(t_ns)
        self._clock_pub.publish(msg)
        self._last_clock_ns = t_ns
        self._last_clock_wall = time.monotonic()
        self.clock_published += 1
        if self.flow is not None:
            self.flow.published(self._clock_pub.topic_name)

    def _wait_until(self, target, t0, wall0):
        """Sleep until monotonic ``target``, publishing interpolated clock; False if stopped."""
        while True:
            now = time.monotonic()
            if now >= target:
                return True
            if self._clock_pub is not None and now - self._last_clock_wall >= \
                    self._clock_wall_period:
                t = t0 + int((now - wall0) * self.rate * 1e9)
                if self._last_clock_ns is None or t > self._last_clock_ns:
                    self._publish_clock(t)
            step = min(target - now, self._clock_wall_period) if self._clock_pub is not None \
                else target - now
            if self._stop.wait(max(step, 0.0)):
                return False

    def _report(self, final=False):
        if self.progress is None:
            return
        now = time.monotonic()
        if final or now - self._last_progress >= self.progress_period:
            self._last_progress = now
            try:
                self.progress(self.fraction, self.sent)
            except Exception:  # noqa: BLE001 - a broken callback must not stop playing
                log.exception('progress callback failed')

    def _run(self):
        try:
            while not self._stop.is_set():
                wall0 = None
                t0 = None
                sent_this_loop = 0
                self._last_clock_ns = None
                for rec in self.reader.records(list(self.topics)):
                    if self._stop.is_set():
                        break
                    if t0 is None:
                        t0, wall0 = rec.log_time_ns, time.monotonic()
                    if self.paced:
                        target = wall0 + (rec.log_time_ns - t0) / 1e9 / self.rate
                        if not self._wait_until(target, t0, wall0):
                            break
                    t = rec.log_time_ns
                    if self._clock_pub is not None and (
                            self._last_clock_ns is None or
                            t - self._last_clock_ns >= self._clock_period_ns):
                        self._publish_clock(t)
                    pub = self._publishers[rec.topic]
                    if self.flow is not None:
                        if not self.flow.wait(rec.topic, pub):
                            if self.flow.stalled:
                                self.error = RuntimeError(self.flow.stalled)
                            break
                        pub.publish(rec.data)
                        self.flow.published(rec.topic)
                    else:
                        pub.publish(rec.data)
                    if self.first_ns is None:
                        self.first_ns, self.started = t, time.monotonic()
                    self.last_ns = t
                    self.bag_time_ns = t
                    self.sent += 1
                    self.sent_by_topic[rec.topic] += 1
                    sent_this_loop += 1
                    self._report()
                if not self.loop or sent_this_loop == 0 or self._stop.is_set():
                    break
                self.loops += 1
        except Exception as exc:  # noqa: BLE001
            if not self._stop.is_set():
                self.error = exc
                log.error('playing %s failed: %s', self.reader.path, exc)
        finally:
            self.finished = time.monotonic()
            self._report(final=True)
            self._done.set()

    @property
    def achieved_rate(self):
        """Bag time played over the wall time it took (x real time), or None."""
        if self.first_ns is None or self.started is None:
            return None
        wall = (self.finished or time.monotonic()) - self.started
        span = (self.last_ns - self.first_ns) / 1e9
        return span / wall if wall > 0 and span > 0 else None
