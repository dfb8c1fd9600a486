"""Flow control of a bag player: never publish faster than the subscribers take.

A replay that outruns its subscribers loses messages: a keep-last queue overwrites what was
not yet taken, and a node that misses a third of its IMU samples prints nonsense. The
`Player` therefore asks a `FlowControl` before each message whether it may publish, and
waits until it may. What it waits for:

* **Subscribers in the same process** (the suite's nodes of ``replay --with-nodes``, the
  recorder of ``--record``) are counted exactly: a consumer registers the per-topic counts
  of the messages it has taken. The player keeps at most ``window`` messages per topic in
  flight (well below the queue depths, so nothing is overwritten) and, for the topics of
  an ``ordered`` consumer (the suite), publishes a message on another topic than the
  previous one only when the consumer has taken everything published before it and no
  worker thread of it is busy (a spectrum estimate, a bias prediction): the suite then
  sees the messages in the bag's order, as `wavebias process` does, and every ping meets
  the spectrum the offline run would give it.
* **Subscribers in other processes**: every ``ack_window`` messages on a topic the player
  waits until every reliable subscriber has acknowledged them
  (``Publisher.wait_for_all_acked``, at most ``ack_timeout`` s). Best-effort subscribers
  (the sensor-data QoS) acknowledge nothing: pace the player for them (``--rate``).

The rate the player reached is the bag's duration over the wall time it took
(`Player.achieved_rate`). A consumer that takes nothing for ``stall_s`` while the player
waits (a subscriber gone) ends the playing with that reason (`stalled`), not a hang.
"""
import time

__all__ = ['FlowControl']


class FlowControl:
    """What a `Player` may publish next; `wait` blocks until it may."""

    def __init__(self, window=100, ack_window=0, ack_timeout=5.0, stop=None, stall_s=60.0):
        if window < 1:
            raise ValueError('the flow-control window must be >= 1 message')
        self.window = int(window)
        self.stall_s = float(stall_s)
        self.stalled = None           # why the player gave up waiting, if it did
        self.ack_window = int(ack_window)
        self.ack_timeout = float(ack_timeout)
        self.stop = stop
        self._consumers = []          # (name, taken mapping, topics, ordered)
        self._outputs = []            # (published mapping, taken mapping, topics)
        self._busy = []
        self._ordered_topics = set()
        self._last_ordered = None
        self.sent = {}                # normalized topic -> messages published
        self._names = {}
        self.waits = 0                # times the player waited
        self.wait_s = 0.0             # and how long in all
        self.ack_timeouts = 0

    # -- who consumes what
    def _norm(self, topic):
        n = self._names.get(topic)
        if n is None:
            n = self._names[topic] = topic.lstrip('/')  # 'imu' and '/imu': one topic here
        return n

    def add_consumer(self, name, taken, topics, ordered=False, busy=None):
        """A subscriber in this process: ``taken[topic]`` counts the messages of ``topics``
        it has taken (processed, for an ``ordered`` one); ``busy()`` is true while it
        computes in a worker thread. Topic names are taken in the default namespace
        (``imu`` and ``/imu`` are one topic)."""
        topics = [(t, self._norm(t)) for t in topics]
        self._consumers.append((name, taken, topics, ordered))
        if ordered:
            self._ordered_topics |= {n for _, n in topics}
        if busy is not None:
            self._busy.append(busy)

    def add_relay(self, published, taken, topics):
        """Messages that another consumer publishes (``published[topic]``) and a subscriber
        here takes (``taken[topic]``): the player holds back while more than ``window`` of
        them are in flight, since it drives their producer."""
        self._outputs.append((published, taken, list(topics)))

    # -- the player's side
    def published(self, topic):
        """The player published one message on ``topic``."""
        n = self._norm(topic)
        self.sent[n] = self.sent.get(n, 0) + 1

    def wait(self, topic, publisher=None):
        """Block until ``topic``'s next message may be published (``publisher``: its
        publisher, for the acknowledgements of other processes' subscribers). False if
        stopped while waiting."""
        key = self._norm(topic)
        sent = self.sent
        if self.ack_window and publisher is not None:
            n = sent.get(key, 0)
            if n and n % self.ack_window == 0:
                self._wait_acked(publisher)
        ordered = key in self._ordered_topics
        switch = ordered and self._last_ordered is not None and key != self._last_ordered
        if ordered:
            self._last_ordered = key
        if self._clear(sent, switch):
            return True
        t0 = time.monotonic()
        self.waits += 1
        pause = 2e-5
        progress, since = self._progress(), t0
        while not self._clear(sent, switch):
            if self.stop is not None and self.stop.is_set():
                return False
            time.sleep(pause)             # lets the executor thread run
            pause = min(pause * 2, 2e-3)
            now = time.monotonic()
            if now - since > 1.0:
                p = self._progress()
                if p != progress:
                    progress, since = p, now
                elif now - since > self.stall_s:
                    self.stalled = (f'the subscribers took nothing for {self.stall_s:g} s while '
                                    f'{topic} waited: {self.missing()}')
                    return False
        self.wait_s += time.monotonic() - t0
        return True

    def _progress(self):
        return (tuple(sum(taken.get(t, 0) for t, _ in topics) for _, taken, topics, _ in self._consumers),
                tuple(sum(taken.get(t, 0) for t in topics) for _, taken, topics in self._outputs),
                any(busy() for busy in self._busy))

    def _clear(self, sent, switch):
        for busy in self._busy:
            if busy():
                return False
        window = self.window
        for _, taken, topics, ordered in self._consumers:
            for t, n in topics:
                behind = sent.get(n, 0) - taken.get(t, 0)
                if behind >= window or (switch and ordered and behind > 0):
                    return False
        for published, taken, topics in self._outputs:
            for t in topics:
                if published.get(t, 0) - taken.get(t, 0) >= self.window:
                    return False
        return True

    def _wait_acked(self, publisher):
        if publisher is None:
            return
        from rclpy.duration import Duration
        if not publisher.wait_for_all_acked(Duration(nanoseconds=int(self.ack_timeout * 1e9))):
            self.ack_timeouts += 1

    def missing(self):
        """``{consumer: {topic: messages not taken}}`` (empty when everything arrived)."""
        out = {}
        sent = self.sent
        for name, taken, topics, _ in self._consumers:
            lost = {t: sent.get(n, 0) - taken.get(t, 0) for t, n in topics
                    if sent.get(n, 0) > taken.get(t, 0)}
            if lost:
                out[name] = lost
        return out
