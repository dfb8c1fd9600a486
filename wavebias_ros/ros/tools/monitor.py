"""The model and the rendering of ``wavebias monitor`` (no rclpy here).

`MonitorModel` collects what the monitor's subscriptions receive -- per-topic statistics
(`TopicStats`), the latest health of every node (``wavebias/diagnostics``), the latest sea
state (``wavebias/sea_state``) and the latest raw, attitude-corrected and bias-corrected
profiles -- and `MonitorModel.snapshot` turns it into plain data (`Snapshot`). `render`
makes a ``rich`` renderable of a snapshot (tables and a compact text plot of the
profiles), `render_text` the same as plain text. The ROS side (subscriptions, clock) is in
`monitor_command`; everything here can be fed and tested with plain data.

Conventions followed
--------------------
* Times are integer nanoseconds of the monitor node's clock: wall time, or -- when
  ``use_sim_time`` is on -- the time of the last ``/clock`` message (the bag time during
  ``wavebias replay``). A receive time of 0 means "sim time, no /clock yet": such messages
  are counted but not timed.
* Rate: (n - 1) / (t_n - t_1) over the arrival times of the last ``window_s`` seconds (at
  least the last 3 arrivals, so that slow topics such as the spectrum have a rate). Under
  sim time it is a rate in bag time (the bag's own rates, whatever the replay speed).
* Latency: receive time minus header stamp, median and maximum over the same arrivals.
  Under sim time it is in bag time -- the wall latency times the replay rate -- and only
  as fine as the ``/clock`` steps: ``wavebias replay`` publishes /clock before a message
  whenever bag time advanced by >= 10 ms, and the monitor may take a message before the
  /clock that preceded it, so expect one step of error, often negative (-20 ms for a 50 Hz
  IMU). For outputs that carry their input's stamp (the profiles) it is the processing
  delay; for a replayed bag that already holds the outputs it is about zero.
* Drops, two counts: ``lost`` = gaps in the DDS publication sequence number of the
  topic's publisher (messages it wrote that the monitor did not get), counted only while
  the topic has exactly one publisher; ``gaps`` = messages missing from the stream of
  header stamps: a step between consecutive stamps longer than `GAP_FACTOR` (2.5) times
  the median step of the last `STAMP_HISTORY` steps counts round(step / median) - 1
  missing messages (at least 1). Stamps are followed per source stream (per ``frame_id``;
  per status name on a DiagnosticArray, so the three nodes' diagnostics on one topic are
  three streams). ``gaps`` includes what ``lost`` counts; the difference is what was
  missing at the source (a sensor, a bag, a node that did not publish).
* A topic is stale when nothing came for longer than max(``window_s``, 3 mean periods)
  (never before its second message: its period is not known).
* Velocities are shown in cm/s, heights z in m (positive up). The raw ping is shown as
  the instrument-frame velocity of the head (x, y of the head frame, FLU-parallel unless
  mounted otherwise: not ENU), from the least-squares beam -> instrument solution of
  `adcp_processing.beam_to_instrument`, against the cells' z relative to the head.
"""
import io
import math
import statistics
import struct
import threading
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime, timezone

import numpy as np

from ...adcp_processing import beam_to_instrument, head_geometry_from_cells
from ..wire.messages import stamp_to_ns
from ..wire.pointcloud import PointCloudError, read_cloud
from ..wire import topics

__all__ = ['ROLES', 'GAP_FACTOR', 'WINDOW_S', 'topic_role', 'stamp_from_cdr', 'TopicStats',
           'TopicRow', 'NodeHealth', 'SeaState', 'Profile', 'Snapshot', 'parse_diagnostics',
           'parse_sea_state', 'profile_from_cloud', 'raw_profile_from_ping', 'MonitorModel',
           'text_plot', 'fit_plots', 'render', 'render_text']

# The topics whose content is shown, by role (relative names; a namespaced topic such as
# /asv1/wavebias/sea_state takes the role too).
ROLES = {
    'diagnostics': topics.DIAGNOSTICS,
    'sea_state': topics.SEA_STATE,
    'raw': topics.ADCP_PINGS,
    'attitude_corrected': topics.PROFILE_ATTITUDE_CORRECTED,
    'bias_corrected': topics.PROFILE_BIAS_CORRECTED,
}
PROFILE_ROLES = ('raw', 'attitude_corrected', 'bias_corrected')
WINDOW_S = 5.0
GAP_FACTOR = 2.5
STAMP_HISTORY = 50
MIN_STEPS = 5            # stamp steps needed before gaps are judged
MIN_ARRIVALS = 3         # arrivals kept for the rate even when older than the window
MAX_ARRIVALS = 20000     # at most this many arrivals per topic in memory
NODE_STALE_S = 5.0       # a node whose last status is older than this is shown STALE
LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
SEA_STATE_NAME = 'wavebias: sea state'
_NS = 1_000_000_000


def topic_role(name):
    """The role (a key of `ROLES`) of topic ``name``, or None."""
    name = '/' + name.lstrip('/')
    for role, relative in ROLES.items():
        if name == '/' + relative or name.endswith('/' + relative):
            return role
    return None


# ------------------------------------------------------------------ raw CDR header

_ENCAPSULATION = struct.Struct('>H2x')
_STAMP_LE = struct.Struct('<iII')
_STAMP_BE = struct.Struct('>iII')
_PLAIN_CDR = {0x0000: _STAMP_BE, 0x0001: _STAMP_LE, 0x0006: _STAMP_BE, 0x0007: _STAMP_LE}


def stamp_from_cdr(raw):
    """``(stamp_ns, frame_id)`` of a serialized message that starts with a
    ``std_msgs/Header``, read from its CDR bytes (4-byte encapsulation header, int32 sec,
    uint32 nanosec, uint32 length of frame_id with its NUL, the characters); None when the
    bytes are not plain CDR or too short."""
    if len(raw) < 16:
        return None
    layout = _PLAIN_CDR.get(_ENCAPSULATION.unpack_from(raw, 0)[0])
    if layout is None:
        return None
    sec, nanosec, n = layout.unpack_from(raw, 4)
    if n > len(raw) - 16:
        return None
    frame_id = bytes(raw[16:16 + max(n - 1, 0)]).decode('utf-8', 'replace')
    return sec * _NS + nanosec, frame_id


# ------------------------------------------------------------------ per-topic statistics

@dataclass
class TopicRow:
    """One topic's statistics at a time (see the module docstring for the definitions)."""
    name: str
    type_name: str
    publishers: object          # int, or None when unknown
    count: int
    rate_hz: object             # float or None
    latency_median_ms: object   # float or None
    latency_max_ms: object
    lost: int
    gaps: int
    age_s: object               # float or None (nothing received)
    stale: bool


class _StampStream:
    """The header stamps of one source stream, for counting missing messages."""

    def __init__(self):
        self.last = None
        self.steps = deque(maxlen=STAMP_HISTORY)

    def add(self, stamp_ns):
        """Take the next stamp; return how many messages are missing before it."""
        last, self.last = self.last, stamp_ns
        if last is None or stamp_ns == last:
            return 0
        if stamp_ns < last:                 # the source restarted (or a replay looped)
            self.steps.clear()
            return 0
        step = stamp_ns - last
        missing = 0
        if len(self.steps) >= MIN_STEPS:
            median = statistics.median(self.steps)
            if step > GAP_FACTOR * median:
                missing = max(1, round(step / median) - 1)
        self.steps.append(step)
        return missing


class TopicStats:
    """Rate, latency and drops of one topic, from what `record` is given."""

    def __init__(self, name, type_name='', window_s=WINDOW_S):
        self.name = name
        self.type_name = type_name
        self.window_ns = int(window_s * _NS)
        self.publishers = None
        self.count = 0
        self.lost = 0
        self.gaps = 0
        self._arrivals = deque()            # (receive ns, latency ns or None)
        self._last_seq = None
        self._streams = {}

    def record(self, now_ns, stamp_ns=None, seq=None, stream=''):
        """One message received at ``now_ns`` (node clock), with its header stamp, DDS
        publication sequence number and source stream, each when known."""
        self.count += 1
        if now_ns > 0:
            self._add_arrival(now_ns, stamp_ns)
        self._count_lost(seq)
        if stamp_ns is not None:
            self.gaps += self._streams.setdefault(stream, _StampStream()).add(stamp_ns)

    def _add_arrival(self, now_ns, stamp_ns):
        arrivals = self._arrivals
        if arrivals and now_ns < arrivals[-1][0]:
            arrivals.clear()                # the clock jumped back (clock source changed)
        latency = None if stamp_ns is None else now_ns - stamp_ns
        arrivals.append((now_ns, latency))
        start = now_ns - self.window_ns
        while len(arrivals) > MIN_ARRIVALS and (arrivals[0][0] < start or
                                                len(arrivals) > MAX_ARRIVALS):
            arrivals.popleft()

    def _count_lost(self, seq):
        if seq is None or self.publishers != 1:
            self._last_seq = None
            return
        if self._last_seq is not None and seq > self._last_seq + 1:
            self.lost += seq - self._last_seq - 1
        self._last_seq = seq

    def _recent(self, now_ns):
        """The arrivals of the last window (at least the last `MIN_ARRIVALS`)."""
        start = now_ns - self.window_ns
        recent = [a for a in self._arrivals if a[0] >= start]
        if len(recent) < MIN_ARRIVALS:
            recent = list(self._arrivals)[-MIN_ARRIVALS:]
        return recent

    def row(self, now_ns):
        """This topic's `TopicRow` at ``now_ns``."""
        recent = self._recent(now_ns)
        rate = period = age = None
        if len(recent) >= 2 and recent[-1][0] > recent[0][0]:
            period = (recent[-1][0] - recent[0][0]) / (len(recent) - 1) / _NS
            rate = 1.0 / period
        if recent:
            age = (now_ns - recent[-1][0]) / _NS
        latencies = [a[1] for a in recent if a[1] is not None]
        median = max_ = None
        if latencies:
            median = statistics.median(latencies) / 1e6
            max_ = max(latencies) / 1e6
        stale = period is not None and age > max(self.window_ns / _NS, 3 * period)
        return TopicRow(self.name, self.type_name, self.publishers, self.count, rate, median,
                        max_, self.lost, self.gaps, age, stale)


# ------------------------------------------------------------------ message contents

@dataclass
class NodeHealth:
    """The latest status of one node from ``wavebias/diagnostics``."""
    name: str
    level: int
    message: str
    values: dict
    received_ns: int
    age_s: object = None


def level_number(level):
    """A DiagnosticStatus level (``bytes`` of length 1 in rclpy, or an int) as an int."""
    if isinstance(level, (bytes, bytearray)):
        return level[0] if level else 0
    return int(level)


def parse_diagnostics(msg, received_ns):
    """The `NodeHealth` of every status of a ``diagnostic_msgs/DiagnosticArray``."""
    return [NodeHealth(st.name, level_number(st.level), st.message,
                       {kv.key: kv.value for kv in st.values}, received_ns)
            for st in msg.status]


@dataclass
class SeaState:
    """The latest ``wavebias/sea_state``: its key/values (numbers as float), stamp and
    receive time."""
    values: dict
    stamp_ns: int
    received_ns: int

    def number(self, key):
        """The value of ``key`` as a float, or None when absent or not a number."""
        value = self.values.get(key)
        return value if isinstance(value, float) else None


def _number_or_text(text):
    try:
        return float(text)
    except ValueError:
        return text


def parse_sea_state(msg, received_ns):
    """A `SeaState` from a ``wavebias/sea_state`` DiagnosticArray (the status named
    ``wavebias: sea state``, else the first one with ``hs_m``), or None."""
    for st in msg.status:
        values = {kv.key: _number_or_text(kv.value) for kv in st.values}
        if st.name == SEA_STATE_NAME or 'hs_m' in values:
            return SeaState(values, stamp_to_ns(msg.header.stamp), received_ns)
    return None


@dataclass
class Profile:
    """One profile: z (m, positive up), u, v (m/s) per cell, which cells are valid, and a
    note (the frame, the reference, or why it could not be read)."""
    kind: str
    z: np.ndarray
    u: np.ndarray
    v: np.ndarray
    valid: np.ndarray
    stamp_ns: int
    received_ns: int
    note: str = ''


def _empty_profile(kind, stamp_ns, received_ns, note):
    empty = np.zeros(0)
    return Profile(kind, empty, empty, empty, np.zeros(0, bool), stamp_ns, received_ns, note)


def profile_from_cloud(msg, kind, received_ns):
    """A `Profile` from a ``wavebias/profile/*`` PointCloud2 (fields ``z``, ``u``, ``v``,
    ``valid``, ``reference``; docs/interfaces.md)."""
    stamp = stamp_to_ns(msg.header.stamp)
    try:
        f = read_cloud(msg, required=('z', 'u', 'v'))
    except PointCloudError as exc:
        return _empty_profile(kind, stamp, received_ns, f'unreadable: {exc}')
    z, u, v = (f[k].ravel().astype(float) for k in ('z', 'u', 'v'))
    valid = np.isfinite(z) & np.isfinite(u) & np.isfinite(v)
    if 'valid' in f:
        valid &= f['valid'].ravel() != 0
    note = ''
    if 'reference' in f and f['reference'].size:
        note = 'absolute (GPS)' if np.any(f['reference'] == 1) else 'relative'
    return Profile(kind, z, u, v, valid, stamp, received_ns, note)


def raw_profile_from_ping(msg, received_ns):
    """A `Profile` of an ``adcp/pings`` PointCloud2: the instrument-frame velocity (head x,
    y) of every cell from the beam velocities, against the cells' z relative to the head."""
    stamp = stamp_to_ns(msg.header.stamp)
    try:
        f = read_cloud(msg, required=('x', 'y', 'z', 'velocity'))
        geometry = head_geometry_from_cells(f['x'], f['y'], f['z'])
        velocity, _, valid = beam_to_instrument(f['velocity'], geometry.beam_vectors)
    except ValueError as exc:             # PointCloudError is a ValueError
        return _empty_profile('raw', stamp, received_ns, f'unreadable: {exc}')
    z = geometry.vertical_offsets.mean(axis=0)
    return Profile('raw', z, velocity[:, 0], velocity[:, 1], valid, stamp, received_ns,
                   'head frame')


# ------------------------------------------------------------------ the model

@dataclass
class Snapshot:
    """Everything the monitor shows, at one time (plain data)."""
    now_ns: int
    clock: str
    elapsed_s: float
    topics: list
    nodes: list
    sea_state: object = None
    profiles: dict = field(default_factory=dict)
    errors: list = field(default_factory=list)


class MonitorModel:
    """What the monitor has received; thread-safe (callbacks feed it from the spin thread,
    the display reads `snapshot` from the main thread)."""

    def __init__(self, topics, window_s=WINDOW_S):
        self.window_s = float(window_s)
        self.topics = {name: TopicStats(name, window_s=self.window_s) for name in topics}
        self.clock = 'wall'
        self.nodes = {}
        self.sea_state = None
        self.errors = deque(maxlen=3)
        self._messages = {}           # profile role -> (latest message, receive ns)
        self._profiles = {}           # profile role -> (the message it came from, Profile)
        self._lock = threading.Lock()

    def set_type(self, topic, type_name):
        """The topic's message type (as discovered on the graph)."""
        with self._lock:
            self.topics[topic].type_name = type_name

    def set_publishers(self, topic, count):
        """How many publishers the topic has now."""
        with self._lock:
            self.topics[topic].publishers = int(count)

    def receive(self, topic, now_ns, stamp_ns=None, frame_id='', seq=None, msg=None):
        """One message on ``topic``: its receive time, header stamp and frame, DDS
        publication sequence number and, for the topics of `ROLES`, the message itself."""
        role = topic_role(topic)
        stream = frame_id
        if role == 'diagnostics' and msg is not None:
            stream = ','.join(st.name for st in msg.status)
        with self._lock:
            self.topics[topic].record(now_ns, stamp_ns, seq, stream)
            if msg is not None:
                self._keep(role, msg, now_ns)

    def _keep(self, role, msg, now_ns):
        if role == 'diagnostics':
            for health in parse_diagnostics(msg, now_ns):
                self.nodes[health.name] = health
        elif role == 'sea_state':
            self.sea_state = parse_sea_state(msg, now_ns) or self.sea_state
        elif role in PROFILE_ROLES:
            self._messages[role] = (msg, now_ns)

    def error(self, text):
        """Remember a problem to show (e.g. a callback that failed); the last 3 kept."""
        with self._lock:
            if not self.errors or self.errors[-1] != text:
                self.errors.append(text)

    def snapshot(self, now_ns, elapsed_s=0.0):
        """A `Snapshot` at ``now_ns`` (node clock). Call it from one thread (the display):
        it decodes the latest profiles outside the lock."""
        with self._lock:
            rows = [stats.row(now_ns) for stats in self.topics.values()]
            nodes = [self._node_at(h, now_ns) for _, h in sorted(self.nodes.items())]
            messages = dict(self._messages)
            sea_state = self.sea_state
            errors = list(self.errors)
        profiles = {role: self._profile(role, msg, t) for role, (msg, t) in messages.items()}
        return Snapshot(now_ns, self.clock, elapsed_s, rows, nodes, sea_state, profiles, errors)

    @staticmethod
    def _node_at(health, now_ns):
        age = None
        if health.received_ns > 0 and now_ns > 0:
            age = (now_ns - health.received_ns) / _NS
        return NodeHealth(health.name, health.level, health.message, dict(health.values),
                          health.received_ns, age)

    def _profile(self, role, msg, received_ns):
        """The decoded profile of the latest message of ``role`` (decoded once)."""
        cached = self._profiles.get(role)
        if cached is not None and cached[0] is msg:
            return cached[1]
        if role == 'raw':
            profile = raw_profile_from_ping(msg, received_ns)
        else:
            profile = profile_from_cloud(msg, role, received_ns)
        self._profiles[role] = (msg, profile)
        return profile


# ------------------------------------------------------------------ text plot

PLOT_WIDTH = 26
PLOT_HEIGHT = 12
_LABEL = 8                      # width of the z labels left of the plot
MARKER_STYLES = {'a': 'cyan', 'b': 'bold green', 'x': 'yellow', 'y': 'magenta',
                 '*': 'bold red', ':': 'dim'}


def _bin_means(z, values, zmax, zspan, height):
    """Mean of ``values`` per plot row (row 0 at ``zmax``); NaN for empty rows."""
    rows = np.rint((zmax - z) / zspan * (height - 1)).astype(int)
    sums = np.bincount(rows, weights=values, minlength=height)
    counts = np.bincount(rows, minlength=height)
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _finite_points(series, scale):
    """``[(marker, z, value * scale)]`` keeping only the finite points of each series."""
    out = []
    for marker, z, values in series:
        z = np.asarray(z, float)
        values = np.asarray(values, float) * scale
        ok = np.isfinite(z) & np.isfinite(values)
        if ok.any():
            out.append((marker, z[ok], values[ok]))
    return out


def _value_range(points):
    """The plotted value range: all values and zero, never empty."""
    lo = min(0.0, min(float(v.min()) for _, _, v in points))
    hi = max(0.0, max(float(v.max()) for _, _, v in points))
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    return lo, hi


def text_plot(series, width=PLOT_WIDTH, height=PLOT_HEIGHT, scale=100.0, unit='cm/s'):
    """A compact character plot of profiles: value across, z down the side.

    ``series``: ``[(marker, z, values)]`` (one character per series, z in m positive up,
    values in m/s, multiplied by ``scale`` for the axis). Each row of the grid is one z bin
    (the top row at the highest z) and shows each series' mean over the cells in that bin;
    ``*`` marks where two series fall on the same character, ``:`` the zero line. Returns
    the lines (str): the z labels and grid, then the value axis with its limits.
    """
    points = _finite_points(series, scale)
    if not points:
        return ['(no data)']
    zmin = min(float(z.min()) for _, z, _ in points)
    zmax = max(float(z.max()) for _, z, _ in points)
    zspan = (zmax - zmin) or 1.0
    lo, hi = _value_range(points)
    grid = [[' '] * width for _ in range(height)]
    zero = int(round(-lo / (hi - lo) * (width - 1)))
    for row in grid:
        row[zero] = ':'
    for marker, z, values in points:
        means = _bin_means(z, values, zmax, zspan, height)
        for r in np.flatnonzero(np.isfinite(means)):
            c = int(round((means[r] - lo) / (hi - lo) * (width - 1)))
            grid[r][c] = marker if grid[r][c] in (' ', ':', marker) else '*'
    return _plot_lines(grid, zmin, zmax, lo, hi, unit)


def _plot_lines(grid, zmin, zmax, lo, hi, unit):
    """The grid framed by z labels (top, middle, bottom rows) and the value axis."""
    height, width = len(grid), len(grid[0])
    labels = {0: zmax, height // 2: zmax - (zmax - zmin) * (height // 2) / max(height - 1, 1),
              height - 1: zmin}
    lines = []
    for r, row in enumerate(grid):
        label = f'{labels[r]:7.1f} ' if r in labels else ' ' * _LABEL
        lines.append(label + '|' + ''.join(row))
    lines.append(' ' * _LABEL + '+' + '-' * width)
    left, right = f'{lo:.1f}', f'{hi:.1f}'
    middle = unit.center(max(width - len(left) - len(right), 0))
    lines.append(' ' * (_LABEL + 1) + left + middle + right)
    return lines


# ------------------------------------------------------------------ rendering

def _fmt(value, spec, missing='-'):
    """``format(value, spec)``, or ``missing`` for None / NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return missing
    return format(value, spec)


def _clock_text(snapshot):
    if snapshot.now_ns <= 0:
        return f'{snapshot.clock} time (waiting for /clock)'
    t = datetime.fromtimestamp(snapshot.now_ns / _NS, tz=timezone.utc)
    return f'{snapshot.clock} time {t:%Y-%m-%d %H:%M:%S} UTC'


def _header(snapshot):
    from rich.text import Text
    seen = sum(1 for r in snapshot.topics if r.count)
    text = Text(f'wavebias monitor  {_clock_text(snapshot)}  {snapshot.elapsed_s:.1f} s  '
                f'{seen}/{len(snapshot.topics)} topics with data', style='bold')
    for error in snapshot.errors:
        text.append(f'\nerror: {error}', style='red')
    return text


def _rate_text(row):
    if row.count == 0:
        return 'waiting'
    if row.stale:
        return 'stale'
    return _fmt(row.rate_hz, '.3g')


def topics_table(rows):
    """The topic statistics as a rich Table."""
    from rich import box
    from rich.table import Table
    table = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False)
    table.add_column('topic', no_wrap=True)
    for name in ('pubs', 'msgs', 'rate Hz', 'lat ms', 'max ms', 'lost', 'gaps', 'age s'):
        table.add_column(name, justify='right', no_wrap=True)
    for r in rows:
        style = 'dim' if r.count == 0 or r.stale else ('yellow' if r.lost or r.gaps else None)
        table.add_row(r.name, _fmt(r.publishers, 'd'), str(r.count), _rate_text(r),
                      _fmt(r.latency_median_ms, '.1f'), _fmt(r.latency_max_ms, '.1f'),
                      str(r.lost), str(r.gaps), _fmt(r.age_s, '.1f'), style=style)
    return table


def _level_text(health):
    if health.age_s is not None and health.age_s > NODE_STALE_S:
        return 'STALE'
    return LEVEL_NAMES.get(health.level, str(health.level))


_LEVEL_STYLES = {'OK': 'green', 'WARN': 'yellow', 'ERROR': 'bold red', 'STALE': 'dim'}


def nodes_table(nodes):
    """Node health (``wavebias/diagnostics``) as a rich Table."""
    from rich import box
    from rich.table import Table
    from rich.text import Text
    table = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False)
    for name in ('node', 'level', 'message', 'received', 'published', 'flagged', 'dropped',
                 'age s'):
        table.add_column(name, justify='left' if name in ('node', 'level', 'message')
                         else 'right', no_wrap=name != 'message')
    if not nodes:
        table.add_row('(no diagnostics yet)', '', '', '', '', '', '', '')
    for h in nodes:
        level = _level_text(h)
        table.add_row(h.name, Text(level, style=_LEVEL_STYLES.get(level, '')), Text(h.message),
                      h.values.get('received', '-'), h.values.get('published', '-'),
                      h.values.get('flagged', '-'), h.values.get('dropped', '-'),
                      _fmt(h.age_s, '.1f'))
    return table


def _stokes_text(sea):
    east = sea.number('stokes_surface_east_mps')
    north = sea.number('stokes_surface_north_mps')
    if east is None or north is None:
        return '-'
    speed = math.hypot(east, north) * 100.0
    toward = math.degrees(math.atan2(east, north)) % 360.0
    return (f'{speed:.2f} cm/s towards {toward:.0f} deg '
            f'(east {east * 100:.2f}, north {north * 100:.2f})')


def sea_state_text(sea, now_ns):
    """The latest sea state in two lines: Hs, Tp, directions (coming from), quality, age;
    the surface Stokes drift (speed, direction it flows towards, components) and gamma."""
    from rich.text import Text
    if sea is None:
        return Text('(no estimate yet)')
    age = (now_ns - sea.received_ns) / _NS if now_ns > 0 and sea.received_ns > 0 else None
    waves = (f"Hs {_fmt(sea.number('hs_m'), '.2f')} m   Tp {_fmt(sea.number('tp_s'), '.1f')} s   "
             f"from {_fmt(sea.number('peak_direction_deg'), '.0f')} deg (peak), "
             f"{_fmt(sea.number('mean_direction_deg'), '.0f')} deg (mean), "
             f"spread {_fmt(sea.number('spread_deg'), '.0f')} deg   "
             f"quality {_fmt(sea.number('quality'), '.2f')}   age {_fmt(age, '.1f')} s")
    drift = f"Stokes drift {_stokes_text(sea)}   gamma {sea.values.get('gamma', '-')}"
    return Text(waves + '\n' + drift)


def _profile_title(profile, now_ns, what):
    if profile is None:
        return f'{what}: no data'
    age = (now_ns - profile.received_ns) / _NS if now_ns > 0 and profile.received_ns > 0 \
        else None
    note = f', {profile.note}' if profile.note else ''
    return f'{what}{note}, {int(profile.valid.sum())}/{profile.z.size} cells, ' \
           f'age {_fmt(age, ".1f")} s'


def _plot_text(lines):
    """The plot lines as rich Text, markers coloured."""
    from rich.text import Text
    text = Text(no_wrap=True)
    for i, line in enumerate(lines):
        if i:
            text.append('\n')
        for ch in line:
            text.append(ch, style=MARKER_STYLES.get(ch))
    return text


def _series(profile, component, marker):
    if profile is None:
        return []
    values = getattr(profile, component)
    return [(marker, profile.z[profile.valid], values[profile.valid])]


def profile_plots(profiles, now_ns, width=PLOT_WIDTH, height=PLOT_HEIGHT):
    """The three profile plots side by side: the raw ping (head frame x, y), u east and
    v north of the attitude-corrected (a) and bias-corrected (b) profiles."""
    from rich.table import Table
    from rich.text import Text
    raw = profiles.get('raw')
    att = profiles.get('attitude_corrected')
    bias = profiles.get('bias_corrected')
    plots = (
        ('raw: head x (x), y (y)', _series(raw, 'u', 'x') + _series(raw, 'v', 'y')),
        ('u east (a, b)', _series(att, 'u', 'a') + _series(bias, 'u', 'b')),
        ('v north (a, b)', _series(att, 'v', 'a') + _series(bias, 'v', 'b')),
    )
    grid = Table.grid(padding=(0, 2))
    for _ in plots:
        grid.add_column(no_wrap=True)
    grid.add_row(*(Text(title, style='bold') for title, _ in plots))
    grid.add_row(*(_plot_text(text_plot(series, width, height)) for _, series in plots))
    notes = Text('\n'.join((
        _profile_title(raw, now_ns, 'raw = adcp/pings (x forward, y left; z relative to the head)'),
        _profile_title(att, now_ns, 'a = wavebias/profile/attitude_corrected'),
        _profile_title(bias, now_ns, 'b = wavebias/profile/bias_corrected'))), style='dim')
    return grid, notes


def render(snapshot, plot_width=PLOT_WIDTH, plot_height=PLOT_HEIGHT):
    """A rich renderable of ``snapshot``: header, topics, nodes, sea state, profiles."""
    from rich.console import Group
    plots, notes = profile_plots(snapshot.profiles, snapshot.now_ns, plot_width, plot_height)
    return Group(_header(snapshot),
                 _title('topics'), topics_table(snapshot.topics),
                 _title('nodes (wavebias/diagnostics)'), nodes_table(snapshot.nodes),
                 _title('sea state (wavebias/sea_state)'),
                 sea_state_text(snapshot.sea_state, snapshot.now_ns),
                 _title('profiles (velocity in cm/s across, z in m up)'), plots, notes)


def fit_plots(width, height, n_topics):
    """``(plot_width, plot_height)`` so that `render` fits a ``width`` x ``height`` screen
    with ``n_topics`` topic rows (between 4 x 16 and `PLOT_HEIGHT` x 40 characters)."""
    other_lines = n_topics + 26         # header, tables, sea state, titles, axes, notes
    plot_height = max(4, min(PLOT_HEIGHT, height - other_lines))
    plot_width = max(16, min(40, (width - 3 * (_LABEL + 3)) // 3))
    return plot_width, plot_height


def _title(text):
    from rich.text import Text
    return Text('\n' + text, style='bold underline')


def render_text(snapshot, width=120, plot_width=PLOT_WIDTH, plot_height=PLOT_HEIGHT):
    """``render(snapshot)`` as plain text (no colours, no control codes), ``width`` wide."""
    from rich.console import Console
    out = io.StringIO()
    console = Console(file=out, width=width, color_system=None, force_terminal=False,
                      highlight=False, emoji=False, markup=True)
    console.print(render(snapshot, plot_width, plot_height))
    return ''.join(line.rstrip() + '\n' for line in out.getvalue().splitlines())
