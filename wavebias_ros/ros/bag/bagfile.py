"""rosbag2-compatible MCAP bags: `BagWriter` and a truncation-tolerant `BagReader`.

The MCAP records are encoded and decoded here, written from the specification
(https://mcap.dev/spec), with ``zstandard`` / ``lz4.frame`` for chunk compression and
``rclpy.serialization`` (CDR) for message objects. No ``rosbag2_py`` needed.

Why not the ``mcap`` library: measured with ``bench/bag_io_speed.py`` on the output of
``wavebias process bags/asv_down.mcap`` (182987 records; 2026-12-19, the shared 2-core
machine, git 090d546, two runs), this reader takes 1.9-4.6 us a record and this writer
2.3-2.6 us, the library's reader 8.2-10.9 us and its writer 4.5-5.8 us: reading the input and
writing the output of ``process`` would take 14-16% of its time with the library, 6% with
these. The library is kept as the tests' independent reader (requirements-test.txt). This
reader also reads a truncated file (a cut copy), on which the library's reader raises
(``RecordLengthLimitExceeded``, mcap 1.6).

Conventions followed (those of ``rosbag2_storage_mcap`` in ROS 2 Jazzy)
-----------------------------------------------------------------------
* MCAP header profile ``ros2``; one Schema per message type, named ``pkg/msg/Type``, with
  encoding ``ros2msg`` and the full definition text of `messages.message_definition`;
  one Channel per topic with message encoding ``cdr`` and channel metadata
  ``offered_qos_profiles`` (a YAML list of QoS profiles, string enum names as rosbag2
  metadata version 9 writes them) and ``topic_type_hash`` (``RIHS01_...``).
* Message records: ``log_time`` = receive time in ns (rosbag2's ``recv_timestamp``),
  ``publish_time`` = send time (defaults to the log time), ``sequence`` as given.
* At close a Metadata record ``rosbag2`` with ``serialized_metadata`` (the YAML of
  rosbag2's ``BagMetadata``: version 9, storage_identifier mcap, duration, starting_time,
  message_count, topics_with_message_count, compression_format/mode, relative_file_paths,
  files, custom_data, ros_distro) and ``ROS_DISTRO`` (``$ROS_DISTRO`` or ``jazzy``).
* A path ending in ``.mcap`` is a single file; any other path is a rosbag2 *folder*: the
  writer creates ``<folder>/<folder name>_0.mcap`` and, at close, ``metadata.yaml``
  (``rosbag2_bagfile_information: <BagMetadata>``), as ``ros2 bag record -o`` does.
* Chunks are zstd-compressed by default (``compression='lz4'`` or ``'none'`` also work);
  the rosbag2 metadata then says ``compression_format: ''`` as rosbag2 does for MCAP
  storage-level compression. Chunk CRCs are written and checked.
* File layout written: magic, Header; Schema and Channel records in the data section as
  the topics are added (before any chunk using them); Chunks, each followed by one
  MessageIndex per channel; the ``rosbag2`` Metadata record; DataEnd (data section CRC);
  a summary section (Schemas, Channels, Statistics, ChunkIndexes, MetadataIndex), its
  SummaryOffsets, and the Footer (summary CRC). Every finished chunk is written (and
  flushed) whole, so an interrupted recording keeps each finished chunk.
* Reading: messages come out in log-time order (ties in file order), merged over chunks
  and over the files of a folder. An intact file is read through its summary section
  (chunk indexes); a damaged one (no footer: an interrupted recording, a cut copy) is
  scanned record by record, including the complete messages of a partially written last
  chunk; the reader then logs a warning and sets ``truncated = True`` instead of raising.
  A missing, empty or non-MCAP file raises `BagError` naming the path.
"""
import heapq
import logging
import os
import re
import struct
import sys
import threading
import zlib
from array import array
from bisect import bisect_left, bisect_right
from operator import itemgetter
from pathlib import Path, PurePath
from typing import NamedTuple

import yaml

from ..wire.messages import canonical_type, get_message, schema_for, type_hash, type_name_of

__all__ = [
    'BagError', 'BagWriter', 'BagReader', 'BagMessage', 'BagRecord',
    'default_qos_profiles', 'qos_profiles_yaml', 'parse_qos_profiles',
    'qos_profile_to_dict', 'qos_profile_from_dict',
]

log = logging.getLogger(__name__)

MAGIC = b'\x89MCAP0\r\n'
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS, _OP_METADATA = 7, 8, 11, 12
_OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 13, 14, 15
_FOOTER_LEN = 9 + 20 + len(MAGIC)
METADATA_VERSION = 9
DEFAULT_CHUNK_SIZE = 768 * 1024   # libmcap's / rosbag2's default chunk size
ZSTD_LEVEL = 3                    # zstandard's default level (as the mcap package used)

# Record framing and fixed-size record parts (all little endian).
_REC = struct.Struct('<BQ')                  # opcode, record length
_MSG_HEAD = struct.Struct('<BQHIQQ')         # + channel_id, sequence, log_time, publish_time
_MSG_BODY = struct.Struct('<HIQQ')           # Message body: channel_id ... publish_time
_MSG_FIXED = 2 + 4 + 8 + 8                   # Message body before its data
_MSG_DATA = _REC.size + _MSG_FIXED           # offset of a message's data in its record
_CHUNK_START = struct.Struct('<BQQQQI')      # opcode, length, start, end, usize, crc
_CHUNK_FIXED = struct.Struct('<QQQII')       # Chunk body: start, end, usize, crc, len(name)
_MSG_INDEX_HEAD = struct.Struct('<BQHI')     # opcode, length, channel_id, len(records)
_STATS_FIXED = struct.Struct('<QHIIIIQQ')
_CHUNK_INDEX_FIXED = struct.Struct('<QQQQ')  # start, end, chunk_start_offset, chunk_length
_SUMMARY_OFFSET = struct.Struct('<BQBQQ')    # opcode, length, group opcode, start, length
_FOOTER = struct.Struct('<QQI')
_U16_U64 = struct.Struct('<HQ')
_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_QQ = struct.Struct('<QQ')
_BIG_ENDIAN = sys.byteorder == 'big'


class BagError(RuntimeError):
    """A bag cannot be opened, read or written; the message names the path."""


# ============================================================== QoS profiles (YAML)

# rmw enum values (rosbag2 metadata <= 8 wrote them as ints) -> rmw string names (v9).
_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
               4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
               4: 'unknown', 5: 'best_available'}
_INFINITE_NS = 2**63 - 1          # RMW_DURATION_INFINITE = {9223372036 s, 854775807 ns}


def _duration_dict(ns):
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def default_qos_profiles(depth=10, reliability='reliable', durability='volatile'):
    """One offered profile, as a list of dicts: keep_last(depth), reliable, volatile,
    infinite deadline/lifespan/lease, automatic liveliness."""
    return [{
        'history': 'keep_last', 'depth': int(depth),
        'reliability': reliability, 'durability': durability,
        'deadline': _duration_dict(_INFINITE_NS), 'lifespan': _duration_dict(_INFINITE_NS),
        'liveliness': 'automatic',
        'liveliness_lease_duration': _duration_dict(_INFINITE_NS),
        'avoid_ros_namespace_conventions': False,
    }]


def qos_profile_to_dict(profile):
    """rclpy ``QoSProfile`` -> rosbag2 v9 dict."""
    def name(policy, table):
        v = int(policy)
        return table.get(v, 'unknown')

    def dur(d):
        return _duration_dict(getattr(d, 'nanoseconds', d))
    return {
        'history': name(profile.history, _HISTORY), 'depth': int(profile.depth),
        'reliability': name(profile.reliability, _RELIABILITY),
        'durability': name(profile.durability, _DURABILITY),
        'deadline': dur(profile.deadline), 'lifespan': dur(profile.lifespan),
        'liveliness': name(profile.liveliness, _LIVELINESS),
        'liveliness_lease_duration': dur(profile.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(profile.avoid_ros_namespace_conventions),
    }


def _normalize_profile(d):
    def enum(value, table):
        if isinstance(value, bool):
            value = int(value)
        if isinstance(value, int):
            return table.get(value, 'unknown')
        s = str(value).strip().lower()
        return s if s in table.values() else 'unknown'

    def dur(v):
        v = v or {}
        return {'sec': int(v.get('sec', 0)), 'nsec': int(v.get('nsec', 0))}
    return {
        'history': enum(d.get('history', 'unknown'), _HISTORY),
        'depth': int(d.get('depth', 0)),
        'reliability': enum(d.get('reliability', 'unknown'), _RELIABILITY),
        'durability': enum(d.get('durability', 'unknown'), _DURABILITY),
        'deadline': dur(d.get('deadline')), 'lifespan': dur(d.get('lifespan')),
        'liveliness': enum(d.get('liveliness', 'unknown'), _LIVELINESS),
        'liveliness_lease_duration': dur(d.get('liveliness_lease_duration')),
        'avoid_ros_namespace_conventions': bool(d.get('avoid_ros_namespace_conventions', False)),
    }


def parse_qos_profiles(text):
    """YAML (string, v8 int enums or v9 names) or a list -> list of normalized v9 dicts."""
    if text is None or text == '':
        return []
    items = yaml.safe_load(text) if isinstance(text, str) else text
    if items is None:
        return []
    if isinstance(items, dict):
        items = [items]
    if not isinstance(items, list):
        raise BagError(f'offered_qos_profiles is not a list: {text!r}')
    return [_normalize_profile(x) for x in items]


def qos_profiles_yaml(profiles):
    """A YAML string (passed through), a list of dicts or rclpy ``QoSProfile`` objects ->
    the YAML text rosbag2 stores in the ``offered_qos_profiles`` channel metadata."""
    if isinstance(profiles, str):
        parse_qos_profiles(profiles)          # validate
        return profiles
    if not isinstance(profiles, (list, tuple)):
        profiles = [profiles]
    items = [_normalize_profile(p) if isinstance(p, dict) else qos_profile_to_dict(p)
             for p in profiles]
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False)


def qos_profile_from_dict(d, depth=None):
    """rosbag2 QoS dict -> rclpy ``QoSProfile`` (unknown / system-default policies become
    reliable, volatile, automatic; ``depth`` overrides a keep-last depth)."""
    from rclpy.duration import Duration
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)
    d = _normalize_profile(d)
    rel = {'reliable': ReliabilityPolicy.RELIABLE, 'best_effort': ReliabilityPolicy.BEST_EFFORT,
           'best_available': ReliabilityPolicy.BEST_AVAILABLE}.get(
        d['reliability'], ReliabilityPolicy.RELIABLE)
    dur = {'transient_local': DurabilityPolicy.TRANSIENT_LOCAL,
           'volatile': DurabilityPolicy.VOLATILE,
           'best_available': DurabilityPolicy.BEST_AVAILABLE}.get(
        d['durability'], DurabilityPolicy.VOLATILE)
    live = {'automatic': LivelinessPolicy.AUTOMATIC,
            'manual_by_topic': LivelinessPolicy.MANUAL_BY_TOPIC}.get(
        d['liveliness'], LivelinessPolicy.AUTOMATIC)

    def duration(v):
        ns = v['sec'] * 1_000_000_000 + v['nsec']
        return Duration(nanoseconds=min(ns, _INFINITE_NS))
    if d['history'] == 'keep_all':
        kw = {'history': HistoryPolicy.KEEP_ALL}
    else:
        kw = {'history': HistoryPolicy.KEEP_LAST,
              'depth': int(depth) if depth is not None else max(d['depth'], 1)}
    return QoSProfile(reliability=rel, durability=dur, liveliness=live,
                      deadline=duration(d['deadline']), lifespan=duration(d['lifespan']),
                      liveliness_lease_duration=duration(d['liveliness_lease_duration']),
                      avoid_ros_namespace_conventions=d['avoid_ros_namespace_conventions'],
                      **kw)


# ============================================================== MCAP encoding

def _string(text):
    b = text.encode('utf-8')
    return _U32.pack(len(b)) + b


def _string_map(mapping):
    body = b''.join(_string(k) + _string(v) for k, v in mapping.items())
    return _U32.pack(len(body)) + body


def _record(opcode, body):
    return _REC.pack(opcode, len(body)) + body


class _McapWriter:
    """A minimal MCAP writer (https://mcap.dev/spec): chunked, indexed, with CRCs.

    Schemas and channels are written to the data section when registered; messages go
    into an in-memory chunk, ``buf`` (one bytearray), that is compressed and written,
    followed by its MessageIndex records, when it grows past ``chunk_size`` or on
    `finish_chunk`. `finish` writes DataEnd, the summary section and the footer. Not
    thread-safe (the `BagWriter` lock serialises the calls).

    Adding a message is done by `BagWriter.write` (the hot path, kept inline there):
    append its log time and its offset in ``buf`` to the channel's `index_list`, append
    the Message record to ``buf``, then call `finish_chunk` if ``len(buf) >
    chunk_size``. The chunk's time range and the message counts are taken from the
    index lists when it is finished."""

    def __init__(self, stream, chunk_size, compression, profile, library):
        self._f = stream
        self._pos = 0                 # bytes written
        self._crc = 0                 # CRC-32 of the data section written so far
        self.chunk_size = int(chunk_size)
        self.compression = compression
        if compression == 'zstd':
            import zstandard
            self._compress = zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
        elif compression == 'lz4':
            try:
                import lz4.frame
            except ImportError:
                raise BagError('lz4 compression needs the lz4 package') from None
            self._compress = lz4.frame.compress
        else:
            self.compression = ''
            self._compress = None
        self._compression_field = _string(self.compression)
        self._schemas = []            # encoded records, repeated in the summary
        self._channels = []
        self._chunk_indexes = []
        self._metadata_indexes = []
        self._next_schema_id = 1      # 0 means "no schema"
        self._next_channel_id = 1
        self.buf = bytearray()        # records of the chunk in progress
        self._index = {}              # channel id -> [log_time, offset, log_time, ...]
        self.channel_counts = {}      # channel id -> messages in finished chunks
        self.messages_done = 0
        self.start = None             # log time range of the finished chunks
        self.end = None
        self._chunk_count = 0
        self._write(MAGIC + _record(_OP_HEADER, _string(profile) + _string(library)))

    def _write(self, data):
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)
        self._f.write(data)

    # -- definitions
    def add_schema(self, name, encoding, data):
        schema_id = self._next_schema_id
        self._next_schema_id += 1
        rec = _record(_OP_SCHEMA, _U16.pack(schema_id) + _string(name) + _string(encoding)
                      + _U32.pack(len(data)) + bytes(data))
        self._schemas.append(rec)
        self._write(rec)
        return schema_id

    def add_channel(self, topic, message_encoding, schema_id, metadata):
        channel_id = self._next_channel_id
        self._next_channel_id += 1
        rec = _record(_OP_CHANNEL, _U16.pack(channel_id) + _U16.pack(schema_id)
                      + _string(topic) + _string(message_encoding) + _string_map(metadata))
        self._channels.append(rec)
        self._write(rec)
        self._index[channel_id] = []
        return channel_id

    def index_list(self, channel_id):
        """The channel's message index of the chunk in progress (the same list for the
        writer's lifetime: ``[log_time, offset_in_buf, ...]``)."""
        return self._index[channel_id]

    # -- messages (the hot path)
    def _pending_range(self):
        times = [min(pairs[0::2]) for pairs in self._index.values() if pairs]
        if not times:
            return None, None
        return min(times), max(max(pairs[0::2]) for pairs in self._index.values() if pairs)

    def time_range(self):
        """``(first, last)`` log time of all messages so far, ``(None, None)`` if none."""
        start, end = self._pending_range()
        if start is None:
            return self.start, self.end
        if self.start is None:
            return start, end
        return min(self.start, start), max(self.end, end)

    def finish_chunk(self):
        """Compress and write the chunk in progress and its message indexes."""
        buf = self.buf
        if not buf:
            return
        start, end = self._pending_range()
        size = len(buf)
        crc = zlib.crc32(buf)
        data = self._compress(buf) if self._compress is not None else buf
        name = self._compression_field
        body_len = _CHUNK_START.size - _REC.size + len(name) + 8 + len(data)
        head = _CHUNK_START.pack(_OP_CHUNK, body_len, start, end, size, crc) + name \
            + _U64.pack(len(data))
        chunk_offset = self._pos
        chunk_length = len(head) + len(data)
        parts = [head, data]
        pos = chunk_offset + chunk_length
        offsets = []
        counts = self.channel_counts
        n_messages = 0
        for channel_id, pairs in self._index.items():
            if not pairs:
                continue
            values = array('Q', pairs)
            if _BIG_ENDIAN:
                values.byteswap()
            raw = values.tobytes()
            rec = _MSG_INDEX_HEAD.pack(_OP_MESSAGE_INDEX, 6 + len(raw), channel_id, len(raw))
            offsets.append(_U16_U64.pack(channel_id, pos))
            parts.append(rec)
            parts.append(raw)
            pos += len(rec) + len(raw)
            n = len(pairs) // 2
            counts[channel_id] = counts.get(channel_id, 0) + n
            n_messages += n
        self._write(b''.join(parts))
        offsets = b''.join(offsets)
        self._chunk_indexes.append(_record(
            _OP_CHUNK_INDEX,
            _CHUNK_INDEX_FIXED.pack(start, end, chunk_offset, chunk_length)
            + _U32.pack(len(offsets)) + offsets
            + _U64.pack(pos - chunk_offset - chunk_length) + name
            + _QQ.pack(len(data), size)))
        self.messages_done += n_messages
        self._chunk_count += 1
        self.start = start if self.start is None else min(self.start, start)
        self.end = end if self.end is None else max(self.end, end)
        buf.clear()
        for pairs in self._index.values():
            pairs.clear()

    # -- metadata / end
    def add_metadata(self, name, mapping):
        rec = _record(_OP_METADATA, _string(name) + _string_map(mapping))
        offset = self._pos
        self._write(rec)
        self._metadata_indexes.append(_record(
            _OP_METADATA_INDEX, _QQ.pack(offset, len(rec)) + _string(name)))

    def finish(self):
        """Write the chunk in progress, DataEnd, the summary section and the footer."""
        self.finish_chunk()
        self._write(_record(_OP_DATA_END, _U32.pack(self._crc)))
        counts = b''.join(_U16_U64.pack(c, n) for c, n in self.channel_counts.items())
        stats = _record(_OP_STATISTICS, _STATS_FIXED.pack(
            self.messages_done, len(self._schemas), len(self._channels), 0,
            len(self._metadata_indexes), self._chunk_count,
            self.start or 0, self.end or 0) + _U32.pack(len(counts)) + counts)
        summary_start = self._pos
        summary = bytearray()
        offsets = bytearray()
        for opcode, records in ((_OP_SCHEMA, self._schemas), (_OP_CHANNEL, self._channels),
                                (_OP_STATISTICS, [stats]),
                                (_OP_CHUNK_INDEX, self._chunk_indexes),
                                (_OP_METADATA_INDEX, self._metadata_indexes)):
            if not records:
                continue
            group_start = summary_start + len(summary)
            for rec in records:
                summary += rec
            offsets += _SUMMARY_OFFSET.pack(_OP_SUMMARY_OFFSET, 17, opcode, group_start,
                                            summary_start + len(summary) - group_start)
        footer = _REC.pack(_OP_FOOTER, _FOOTER.size) + \
            _QQ.pack(summary_start, summary_start + len(summary))
        crc = zlib.crc32(footer, zlib.crc32(offsets, zlib.crc32(summary)))
        self._write(bytes(summary + offsets) + footer + _U32.pack(crc) + MAGIC)


# ============================================================== writer

class _TopicInfo:
    __slots__ = ('name', 'type', 'channel_id', 'qos_yaml', 'hash', 'count', 'index')

    def __init__(self, name, type_, channel_id, qos_yaml, hash_, index=None):
        self.name, self.type, self.channel_id = name, type_, channel_id
        self.qos_yaml, self.hash, self.count = qos_yaml, hash_, 0
        self.index = index            # the writer's message index list of the channel


def _have_lz4():
    try:
        import lz4.frame  # noqa: F401
    except ImportError:
        return False
    return True


_pack_message_head = _MSG_HEAD.pack


def _library_string():
    from ... import __version__
    return f'wavebias_ros {__version__}'


class _WriteThrough:
    """File wrapper that flushes every write: the writer writes whole records (a finished
    chunk with its message indexes, the header, a schema, metadata) at once, so each lands
    on disk when complete and an interrupted recording keeps every finished chunk."""

    def __init__(self, f):
        self._f = f

    def write(self, data):
        n = self._f.write(data)
        self._f.flush()
        return n

    def tell(self):
        return self._f.tell()

    def flush(self):
        self._f.flush()

    def close(self):
        self._f.close()


class BagWriter:
    """Write a rosbag2-compatible MCAP bag.

    ``BagWriter(path, compression='zstd', chunk_size=768 KiB)``; ``path`` ending in
    ``.mcap`` -> one file, else a rosbag2 folder. ``add_topic(topic, type_name,
    qos_profiles_yaml=None)``, then ``write(topic, msg_or_bytes, log_time_ns)``; ``close()``
    (or use as a context manager). Thread-safe.
    """

    def __init__(self, path, compression='zstd', chunk_size=DEFAULT_CHUNK_SIZE, *,
                 overwrite=False, ros_distro=None, custom_data=None):
        path = Path(path)
        comp = (compression or 'none').lower()
        if comp not in ('zstd', 'lz4', 'none', ''):
            raise BagError(f'{path}: unknown compression {compression!r} (zstd, lz4 or none)')
        if comp == 'lz4' and not _have_lz4():
            raise BagError(f'{path}: lz4 compression needs the lz4 package')
        if path.suffix == '.mcap':
            self.folder = None
            self.file_path = path
            if path.exists() and not overwrite:
                raise BagError(f'{path}: bag file already exists')
            path.parent.mkdir(parents=True, exist_ok=True)
        else:
            self.folder = path
            if path.exists() and not path.is_dir():
                raise BagError(f'{path}: exists and is not a folder')
            if path.is_dir() and any(path.iterdir()) and not overwrite:
                raise BagError(f'{path}: bag folder already exists and is not empty')
            path.mkdir(parents=True, exist_ok=True)
            self.file_path = path / f'{path.name}_0.mcap'
        self.path = path
        self.compression = 'none' if comp == '' else comp
        self.ros_distro = ros_distro or os.environ.get('ROS_DISTRO') or 'jazzy'
        self.custom_data = dict(custom_data) if custom_data else None
        self._lock = threading.RLock()
        self._topics = {}
        self._schemas = {}
        self._count = 0
        self.closed = False
        try:
            self._stream = _WriteThrough(open(self.file_path, 'wb'))
        except OSError as exc:
            raise BagError(f'{self.file_path}: cannot create bag file: {exc}') from None
        try:
            self._writer = _McapWriter(self._stream, chunk_size, self.compression,
                                       profile='ros2', library=_library_string())
        except BaseException:
            self._stream.close()
            raise
        self._buf = self._writer.buf              # for the inlined add_message of write
        self._chunk_size = self._writer.chunk_size

    # -- topics
    def add_topic(self, topic, type_name, qos_profiles_yaml=None, type_description_hash=None):
        """Register a topic (idempotent for the same type). ``qos_profiles_yaml``: YAML
        text, a list of dicts / rclpy QoSProfiles, or None for `default_qos_profiles`."""
        type_name = type_name_of(type_name) if isinstance(type_name, type) else \
            canonical_type(type_name)
        with self._lock:
            self._check_open()
            info = self._topics.get(topic)
            if info is not None:
                if info.type != type_name:
                    raise BagError(f'{self.path}: topic {topic} already added with type '
                                   f'{info.type}, not {type_name}')
                return info
            if not isinstance(topic, str) or not topic:
                raise BagError(f'{self.path}: bad topic name {topic!r}')
            qos_yaml = _qos_yaml_or_default(qos_profiles_yaml)
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                try:
                    encoding, text = schema_for(type_name)
                except LookupError as exc:
                    log.warning('%s: %s; writing an empty schema for %s',
                                self.path, exc, type_name)
                    encoding, text = 'ros2msg', ''
                schema_id = self._writer.add_schema(type_name, encoding, text.encode('utf-8'))
                self._schemas[type_name] = schema_id
            hash_ = type_hash(type_name) if type_description_hash is None else \
                str(type_description_hash)
            channel_id = self._writer.add_channel(
                topic, 'cdr', schema_id,
                {'offered_qos_profiles': qos_yaml, 'topic_type_hash': hash_})
            info = _TopicInfo(topic, type_name, channel_id, qos_yaml, hash_,
                              self._writer.index_list(channel_id))
            self._topics[topic] = info
            return info

    def topics(self):
        """``{topic: type}`` of the topics added so far."""
        with self._lock:
            return {t: i.type for t, i in self._topics.items()}

    # -- messages
    def write(self, topic, msg, log_time_ns, publish_time_ns=None, sequence=0):
        """Write one message (a message object, serialized with ``rclpy.serialization``,
        or its CDR bytes). A message object on an unknown topic adds the topic."""
        if type(msg) is bytes:
            data = msg
            msg_type = None
        elif isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
            msg_type = None
        else:
            from rclpy.serialization import serialize_message
            msg_type = type_name_of(msg)
            data = serialize_message(msg)
        if type(log_time_ns) is not int:
            log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f'{self.path}: negative log time {log_time_ns} on {topic}')
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        else:
            publish_time_ns = int(publish_time_ns)
            if publish_time_ns < 0:
                publish_time_ns = 0
        if sequence:
            sequence = int(sequence) & 0xFFFFFFFF
        lock = self._lock
        lock.acquire()                    # (cheaper than `with` on the hot path)
        try:
            if self.closed:
                self._check_open()
            info = self._topics.get(topic)
            if info is None or msg_type is not None:
                if info is None:
                    if msg_type is None:
                        raise BagError(f'{self.path}: topic {topic} was not added '
                                       '(add_topic before writing serialized bytes)')
                    info = self.add_topic(topic, msg_type)
                elif msg_type != info.type:
                    raise BagError(f'{self.path}: topic {topic} has type {info.type}, '
                                   f'got a {msg_type}')
            # the message into the writer's chunk in progress (see _McapWriter)
            head = _pack_message_head(_OP_MESSAGE, _MSG_FIXED + len(data), info.channel_id,
                                      sequence, log_time_ns, publish_time_ns)
            buf = self._buf
            index = info.index
            index.append(log_time_ns)
            index.append(len(buf))
            buf += head
            buf += data
            info.count += 1
            self._count += 1
            if len(buf) > self._chunk_size:
                self._writer.finish_chunk()
        finally:
            lock.release()

    @property
    def message_count(self):
        return self._count

    def flush(self):
        """Write out the chunk in progress (a crash then loses nothing written so far)."""
        with self._lock:
            self._check_open()
            self._writer.finish_chunk()
            self._stream.flush()

    # -- metadata / close
    def bag_metadata(self):
        """The rosbag2 ``BagMetadata`` (version 9) of what was written so far, as a dict."""
        with self._lock:
            first, last = self._writer.time_range()
            start = first if first is not None else 0
            duration = (last - first) if first is not None else 0
            rel = self.file_path.name
            topics = [{
                'topic_metadata': {
                    'name': i.name, 'type': i.type, 'serialization_format': 'cdr',
                    'offered_qos_profiles': parse_qos_profiles(i.qos_yaml),
                    'type_description_hash': i.hash,
                },
                'message_count': i.count,
            } for i in self._topics.values()]
            return {
                'version': METADATA_VERSION,
                'storage_identifier': 'mcap',
                'duration': {'nanoseconds': duration},
                'starting_time': {'nanoseconds_since_epoch': start},
                'message_count': self._count,
                'topics_with_message_count': topics,
                'compression_format': '',
                'compression_mode': '',
                'relative_file_paths': [rel],
                'files': [{'path': rel,
                           'starting_time': {'nanoseconds_since_epoch': start},
                           'duration': {'nanoseconds': duration},
                           'message_count': self._count}],
                'custom_data': self.custom_data,
                'ros_distro': self.ros_distro,
            }

    def close(self):
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._writer.finish_chunk()
                meta = self.bag_metadata()
                text = yaml.safe_dump(meta, sort_keys=False, default_flow_style=False)
                self._writer.add_metadata('rosbag2', {'serialized_metadata': text,
                                                      'ROS_DISTRO': self.ros_distro})
                self._writer.finish()
            finally:
                self._stream.close()
            if self.folder is not None:
                with open(self.folder / 'metadata.yaml', 'w', encoding='utf-8') as f:
                    yaml.safe_dump({'rosbag2_bagfile_information': meta}, f,
                                   sort_keys=False, default_flow_style=False)

    def _check_open(self):
        if self.closed:
            raise BagError(f'{self.path}: bag writer is closed')

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _qos_yaml_or_default(profiles):
    return qos_profiles_yaml(default_qos_profiles() if profiles is None else profiles)


# ============================================================== reader

class BagMessage(NamedTuple):
    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


class BagRecord(NamedTuple):
    topic: str
    type_name: str
    log_time_ns: int
    data: bytes
    publish_time_ns: int
    sequence: int


# Decoded MCAP records the reader keeps (field names as in the MCAP specification).
class _Schema(NamedTuple):
    id: int
    name: str
    encoding: str
    data: bytes


class _Channel(NamedTuple):
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict


class _Statistics(NamedTuple):
    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: dict


class _ChunkIndex(NamedTuple):
    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int
    message_index_offsets: dict
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int


class _Fields:
    """Sequential decoding of the fields of one record body (bounds-checked)."""
    __slots__ = ('buf', 'pos')

    def __init__(self, buf):
        self.buf, self.pos = buf, 0

    def fixed(self, st):
        values = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return values

    def uint(self, st):
        return self.fixed(st)[0]

    def raw(self, n):
        start, end = self.pos, self.pos + n
        if end > len(self.buf):
            raise BagError(f'record too short ({len(self.buf)} bytes, a field ends at {end})')
        self.pos = end
        return bytes(self.buf[start:end])

    def string(self):
        return self.raw(self.uint(_U32)).decode('utf-8')

    def string_map(self):
        n = self.uint(_U32)
        end = self.pos + n
        out = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        if self.pos != end:
            raise BagError('map overruns its length')
        return out

    def id_map(self):
        """``Map<uint16, uint64>``."""
        n = self.uint(_U32)
        if n % _U16_U64.size:
            raise BagError('bad map length')
        raw = self.raw(n)
        return dict(_U16_U64.iter_unpack(raw))


def _parse_schema(body):
    f = _Fields(body)
    return _Schema(f.uint(_U16), f.string(), f.string(), f.raw(f.uint(_U32)))


def _parse_channel(body):
    f = _Fields(body)
    return _Channel(f.uint(_U16), f.uint(_U16), f.string(), f.string(), f.string_map())


def _parse_metadata(body):
    f = _Fields(body)
    return f.string(), f.string_map()


def _parse_statistics(body):
    f = _Fields(body)
    return _Statistics(*f.fixed(_STATS_FIXED), f.id_map())


def _parse_chunk_index(body):
    f = _Fields(body)
    start, end, offset, length = f.fixed(_CHUNK_INDEX_FIXED)
    return _ChunkIndex(start, end, offset, length, f.id_map(), f.uint(_U64), f.string(),
                       f.uint(_U64), f.uint(_U64))


class _Ref:
    """A unit of messages to load: a chunk, a top-level message or recovered messages
    (``payload``: their records, uncompressed)."""
    __slots__ = ('start', 'end', 'file', 'offset', 'kind', 'channels', 'payload')

    def __init__(self, start, end, file, offset, kind, channels=None, payload=None):
        self.start, self.end, self.file, self.offset = start, end, file, offset
        self.kind, self.channels, self.payload = kind, channels, payload


def _split_records(buf):
    """Yield ``(opcode, body)`` of the complete records in ``buf``; returns (as the
    generator's value) True if the buffer ended exactly on a record boundary."""
    pos, n = 0, len(buf)
    unpack = _REC.unpack_from
    while pos < n:
        if pos + 9 > n:
            return False
        opcode, length = unpack(buf, pos)
        end = pos + 9 + length
        if end > n:
            return False
        yield opcode, buf[pos + 9:end]
        pos = end
    return True


def _decompress(compression, data, uncompressed_size, partial=False):
    if compression in ('', 'none'):
        return bytes(data)
    if compression == 'zstd':
        import zstandard
        if partial:
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
    if compression == 'lz4':
        import lz4.frame
        if partial:
            return lz4.frame.LZ4FrameDecompressor().decompress(data)
        return lz4.frame.decompress(data)
    raise BagError(f'unsupported chunk compression {compression!r}')


def _chunk_head(body):
    """``(start, end, uncompressed_size, crc, compression, records offset, records
    length)`` of a Chunk record body."""
    start, end, size, crc, n = _CHUNK_FIXED.unpack_from(body, 0)
    off = _CHUNK_FIXED.size + n
    if off + 8 > len(body):
        raise BagError('chunk record too short')
    compression = bytes(body[_CHUNK_FIXED.size:off]).decode('utf-8')
    length = _U64.unpack_from(body, off)[0]
    return start, end, size, crc, compression, off + 8, length


_log_time = itemgetter(2)          # BagMessage / BagRecord .log_time_ns
_new_tuple = tuple.__new__


class _McapFile:
    """Index of one MCAP file: schemas, channels, message units, metadata records."""

    def __init__(self, path, index):
        self.path = Path(path)
        self.index = index
        self.schemas = {}
        self.channels = {}
        self.refs = []
        self.metadata = {}
        self.statistics = None
        self.profile = None
        self.library = None
        self.truncated = False
        self.problem = None
        self._open()

    # -- helpers
    def _fail(self, why):
        raise BagError(f'{self.path}: {why}')

    def _add_schema(self, body):
        s = _parse_schema(body)
        self.schemas[s.id] = s

    def _add_channel(self, body):
        c = _parse_channel(body)
        self.channels[c.id] = c

    def _add_metadata(self, body):
        name, mapping = _parse_metadata(body)
        self.metadata[name] = mapping

    def _open(self):
        try:
            size = self.path.stat().st_size
        except OSError as exc:
            self._fail(f'cannot open bag file: {exc.strerror or exc}')
        self.size = size
        if size == 0:
            self._fail('empty file, not an MCAP bag')
        try:
            f = open(self.path, 'rb')
        except OSError as exc:
            self._fail(f'cannot open bag file: {exc.strerror or exc}')
        with f:
            head = f.read(8)
            if head != MAGIC:
                if len(head) < 8 and MAGIC.startswith(head):
                    self._fail(f'truncated to {size} bytes, before the end of the MCAP magic')
                self._fail(f'not an MCAP file (starts with {head!r})')
            self._read_header(f)
            self.footer_ok = False
            if not self._read_summary(f):
                self._scan(f)

    def _read_header(self, f):
        hdr = f.read(9)
        if len(hdr) == 9 and hdr[0] == _OP_HEADER:
            length = _U64.unpack_from(hdr, 1)[0]
            body = f.read(length) if length <= self.size else b''
            if len(body) == length:
                try:
                    fields = _Fields(body)
                    self.profile, self.library = fields.string(), fields.string()
                except Exception:  # noqa: BLE001
                    pass

    def _read_summary(self, f):
        """Index from the summary section; False if there is no usable one."""
        if self.size < 8 + _FOOTER_LEN + 9:
            return False
        f.seek(self.size - _FOOTER_LEN)
        tail = f.read(_FOOTER_LEN)
        if tail[-8:] != MAGIC or tail[0] != _OP_FOOTER or \
                _U64.unpack_from(tail, 1)[0] != _FOOTER.size:
            return False
        summary_start, _offsets_start, summary_crc = _FOOTER.unpack_from(tail, 9)
        footer_start = self.size - _FOOTER_LEN
        self.footer_ok = True                 # the file is complete, summary or not
        if not 8 < summary_start <= footer_start:
            return False
        f.seek(summary_start)
        summary = f.read(footer_start - summary_start)
        if summary_crc and zlib.crc32(tail[:9 + 16], zlib.crc32(summary)) != summary_crc:
            log.debug('%s: summary CRC mismatch', self.path)
            return False
        chunk_indexes, meta_offsets, stats = [], [], None
        try:
            for opcode, body in _split_records(summary):
                if opcode == _OP_SCHEMA:
                    self._add_schema(body)
                elif opcode == _OP_CHANNEL:
                    self._add_channel(body)
                elif opcode == _OP_CHUNK_INDEX:
                    chunk_indexes.append(_parse_chunk_index(body))
                elif opcode == _OP_STATISTICS:
                    stats = _parse_statistics(body)
                elif opcode == _OP_METADATA_INDEX:
                    fields = _Fields(body)
                    offset, _length = fields.fixed(_QQ)
                    meta_offsets.append((offset, fields.string()))
        except Exception as exc:  # noqa: BLE001 - damaged summary: scan instead
            log.debug('%s: unusable summary section (%s)', self.path, exc)
            self.schemas.clear()
            self.channels.clear()
            return False
        if stats is not None and stats.message_count > 0 and not chunk_indexes:
            # unchunked messages: only a scan finds them
            self.schemas.clear()
            self.channels.clear()
            return False
        self.statistics = stats
        for ci in chunk_indexes:
            self.refs.append(_Ref(ci.message_start_time, ci.message_end_time, self.index,
                                  ci.chunk_start_offset, 'chunk',
                                  channels=set(ci.message_index_offsets) or None))
        for offset, name in meta_offsets:
            try:
                f.seek(offset)
                opcode, length = _REC.unpack(f.read(9))
                if opcode == _OP_METADATA:
                    self._add_metadata(f.read(length))
            except Exception as exc:  # noqa: BLE001
                log.warning('%s: unreadable metadata record %r: %s', self.path, name, exc)
        return True

    def _scan(self, f):
        """No usable summary: walk the records from the start, recovering what is there."""
        pos = 8
        size = self.size
        reason = None
        while True:
            if pos == size:
                reason = f'ends after {size} bytes without a footer'
                break
            if pos + 9 > size:
                reason = f'cut inside a record header at byte {pos}'
                break
            f.seek(pos)
            opcode, length = _REC.unpack(f.read(9))
            end = pos + 9 + length
            if end > size:
                if opcode == _OP_CHUNK:
                    self._recover_partial_chunk(f, pos, size)
                reason = f'cut inside a record (opcode 0x{opcode:02x}) at byte {pos}'
                break
            if opcode in (_OP_FOOTER,):
                reason = 'has no usable summary section'
                break
            if opcode == _OP_DATA_END:
                if self.footer_ok:            # complete file without a usable index
                    return
                reason = 'has a damaged or missing summary section (all messages present)'
                break
            try:
                if opcode == _OP_CHUNK:
                    start, end_t, data = self._chunk_data(f.read(length))
                    chans = set()
                    for op, body in _split_records(data):
                        if op == _OP_SCHEMA:
                            self._add_schema(body)
                        elif op == _OP_CHANNEL:
                            self._add_channel(body)
                        elif op == _OP_MESSAGE:
                            chans.add(_U16.unpack_from(body, 0)[0])
                    if chans:
                        self.refs.append(_Ref(start, end_t, self.index, pos, 'chunk',
                                              channels=chans))
                elif opcode == _OP_MESSAGE:
                    body = f.read(length)
                    if length < _MSG_FIXED:
                        raise BagError('message record too short')
                    channel_id, _seq, log_time, _pub = _MSG_BODY.unpack_from(body, 0)
                    self.refs.append(_Ref(log_time, log_time, self.index, pos, 'message',
                                          channels={channel_id}))
                elif opcode == _OP_SCHEMA:
                    self._add_schema(f.read(length))
                elif opcode == _OP_CHANNEL:
                    self._add_channel(f.read(length))
                elif opcode == _OP_METADATA:
                    self._add_metadata(f.read(length))
            except BagError as exc:
                reason = f'damaged record at byte {pos}: {exc}'
                break
            except Exception as exc:  # noqa: BLE001
                reason = f'damaged record (opcode 0x{opcode:02x}) at byte {pos}: {exc}'
                break
            pos = end
        self.truncated = True
        self.problem = reason

    def _chunk_data(self, body):
        """``(message_start_time, message_end_time, records)`` of a Chunk record body,
        decompressed and CRC-checked."""
        start, end, size, crc, compression, off, length = _chunk_head(body)
        if off + length > len(body):
            raise BagError('chunk record too short')
        data = _decompress(compression, memoryview(body)[off:off + length], size)
        if crc and zlib.crc32(data) != crc:
            raise BagError('chunk CRC mismatch')
        return start, end, data

    def _recover_partial_chunk(self, f, pos, size):
        """Complete messages at the start of a chunk whose end is missing."""
        f.seek(pos + 9)
        body = f.read(size - pos - 9)
        try:
            _start, _end, usize, _crc, compression, off, _length = _chunk_head(body)
            data = _decompress(compression, memoryview(body)[off:], usize, partial=True)
        except Exception as exc:  # noqa: BLE001
            log.debug('%s: partial chunk at %d not recoverable: %s', self.path, pos, exc)
            return
        chans, first, last = set(), None, None
        good = p = 0
        n = len(data)
        while p + 9 <= n:                 # stop at the first incomplete / unparsable record
            op, length = _REC.unpack_from(data, p)
            end = p + 9 + length
            if end > n:
                break
            try:
                if op == _OP_SCHEMA:
                    self._add_schema(data[p + 9:end])
                elif op == _OP_CHANNEL:
                    self._add_channel(data[p + 9:end])
                elif op == _OP_MESSAGE:
                    if length < _MSG_FIXED:
                        break
                    _op, _len, channel_id, _seq, t, _pub = _MSG_HEAD.unpack_from(data, p)
                    chans.add(channel_id)
                    first = t if first is None or t < first else first
                    last = t if last is None or t > last else last
            except Exception:  # noqa: BLE001
                break
            p = good = end
        if chans:
            self.refs.append(_Ref(first, last, self.index, pos, 'memory', channels=chans,
                                  payload=bytes(data[:good])))

    def _chunk_definition(self, op, body):
        """A Schema / Channel record met inside a chunk: keep it if new."""
        if _U16.unpack_from(body, 0)[0] not in (self.schemas if op == _OP_SCHEMA
                                                  else self.channels):
            if op == _OP_SCHEMA:
                self._add_schema(body)
            else:
                self._add_channel(body)

    def load(self, f, ref, channel_keys, resolve, full):
        """Messages of a unit, sorted by log time (stable: ties in file order), as
        `BagRecord` (``full``) or `BagMessage`. ``channel_keys``: ``{channel_id: (topic,
        type_name) or None to skip}``; ``resolve(channel_id)`` is called for a channel
        not in it (and must add it)."""
        if ref.kind == 'memory':
            buf = ref.payload
        else:
            f.seek(ref.offset)
            hdr = f.read(9)
            if len(hdr) != 9:
                raise BagError(f'{self.path}: record at byte {ref.offset} is cut')
            opcode, length = _REC.unpack(hdr)
            body = f.read(length)
            if len(body) != length:
                raise BagError(f'{self.path}: record at byte {ref.offset} is cut')
            if ref.kind == 'message':
                buf = hdr + body
            elif opcode != _OP_CHUNK:
                raise BagError(f'{self.path}: no chunk at byte {ref.offset}')
            else:
                buf = self._chunk_data(body)[2]
        return self._messages(buf, channel_keys, resolve, full)

    def _messages(self, buf, channel_keys, resolve, full):
        """The per-message loop: decode the Message records of ``buf`` in place."""
        out = []
        append = out.append
        unpack_message = _MSG_HEAD.unpack_from
        unpack_record = _REC.unpack_from
        cls = BagRecord if full else BagMessage
        new = _new_tuple
        n = len(buf)
        pos = 0
        last = -1
        ordered = True
        while pos < n:
            if pos + _MSG_DATA <= n:
                op, length, cid, seq, t, pub = unpack_message(buf, pos)
            elif pos + 9 <= n:
                op, length = unpack_record(buf, pos)
            else:
                break
            end = pos + 9 + length
            if end > n:
                break
            if op == _OP_MESSAGE:
                if length < _MSG_FIXED:
                    raise BagError(f'{self.path}: message record too short')
                try:
                    key = channel_keys[cid]
                except KeyError:
                    key = resolve(cid)
                if key is not None:
                    if t < last:
                        ordered = False
                    last = t
                    if full:
                        append(new(cls, (key[0], key[1], t, buf[pos + _MSG_DATA:end], pub, seq)))
                    else:
                        append(new(cls, (key[0], key[1], t, buf[pos + _MSG_DATA:end])))
            elif op == _OP_CHANNEL or op == _OP_SCHEMA:
                self._chunk_definition(op, buf[pos + 9:end])
            pos = end
        if not ordered:
            out.sort(key=_log_time)
        return out


def _natural_key(p):
    return [int(t) if t.isdigit() else t for t in re.split(r'(\d+)', p.name)]


class BagReader:
    """Read a rosbag2 MCAP bag: an ``.mcap`` file or a rosbag2 folder (``metadata.yaml``
    + ``.mcap`` files; a folder without ``metadata.yaml`` -- an interrupted recording --
    is read from its ``.mcap`` files with a warning).

    ``topics()`` -> ``{topic: type}``; ``messages(topics=None)`` yields ``BagMessage(topic,
    type_name, log_time_ns, data)`` in log-time order; ``records()`` adds publish time and
    sequence; ``deserialize(type_name, raw)``. ``truncated`` is True when a file was cut
    or damaged (everything complete before the damage is still read).
    """

    def __init__(self, path):
        self.path = Path(path)
        self.folder_metadata = None
        self._files = []
        self.truncated = False
        for i, p in enumerate(self._resolve(self.path)):
            self._files.append(_McapFile(p, i))
        for mf in self._files:
            if mf.truncated:
                where = '' if mf.path == self.path else f'{mf.path.name} '
                self._mark_truncated(f'{where}{mf.problem}; reading the complete messages '
                                     'before the damage')
            if mf.profile not in (None, 'ros2'):
                log.warning('%s: MCAP profile is %r, not ros2', mf.path, mf.profile)
        self._types = {}
        self._topic_channels = {}
        self._build_topics()

    # -- opening
    def _resolve(self, path):
        if not path.exists():
            raise BagError(f'{path}: no such bag file or folder')
        if path.is_file():
            return [path]
        meta_path = path / 'metadata.yaml'
        if meta_path.is_file():
            try:
                with open(meta_path, encoding='utf-8') as f:
                    doc = yaml.safe_load(f)
                meta = doc['rosbag2_bagfile_information']
            except Exception as exc:  # noqa: BLE001
                raise BagError(f'{meta_path}: not a rosbag2 metadata file ({exc})') from None
            self.folder_metadata = meta
            storage = meta.get('storage_identifier', 'mcap')
            if storage != 'mcap':
                raise BagError(f'{path}: storage {storage!r} is not supported (only mcap)')
            if str(meta.get('compression_mode', '') or '').lower() == 'file':
                raise BagError(f'{path}: file-compressed bags are not supported')
            files = [path / PurePath(p).name for p in meta.get('relative_file_paths') or ()]
            present = [p for p in files if p.is_file()]
            for p in files:
                if not p.is_file():
                    self._mark_truncated(f'{path}: bag file {p.name} listed in metadata.yaml '
                                         'is missing')
            if present:
                return present
            raise BagError(f'{path}: none of the bag files in metadata.yaml exist')
        files = sorted((p for p in path.iterdir() if p.suffix == '.mcap' and p.is_file()),
                       key=_natural_key)
        if not files:
            raise BagError(f'{path}: not a rosbag2 bag folder (no metadata.yaml, no .mcap file)')
        log.warning('%s: no metadata.yaml (interrupted recording?); reading %d .mcap file(s)',
                    path, len(files))
        return files

    def _mark_truncated(self, why):
        if not self.truncated:
            self.truncated = True
        log.warning('%s: %s', self.path, why)

    def _build_topics(self):
        for mf in self._files:
            for cid, ch in mf.channels.items():
                schema = mf.schemas.get(ch.schema_id)
                type_name = schema.name if schema is not None else ''
                if ch.topic in self._types and self._types[ch.topic] != type_name:
                    log.warning('%s: topic %s has types %s and %s', self.path, ch.topic,
                                self._types[ch.topic], type_name)
                self._types.setdefault(ch.topic, type_name)
                self._topic_channels.setdefault(ch.topic, []).append((mf.index, cid))

    # -- information
    def topics(self):
        """``{topic: type_name}``."""
        return dict(self._types)

    @property
    def files(self):
        return [mf.path for mf in self._files]

    @property
    def metadata(self):
        """The rosbag2 BagMetadata dict (metadata.yaml, else the MCAP ``rosbag2`` record),
        or None."""
        if self.folder_metadata is not None:
            return self.folder_metadata
        for mf in self._files:
            text = mf.metadata.get('rosbag2', {}).get('serialized_metadata')
            if text:
                try:
                    return yaml.safe_load(text)
                except yaml.YAMLError:
                    log.warning('%s: unparsable rosbag2 serialized_metadata', mf.path)
        return None

    @property
    def ros_distro(self):
        for mf in self._files:
            d = mf.metadata.get('rosbag2', {}).get('ROS_DISTRO')
            if d:
                return d
        meta = self.metadata or {}
        return meta.get('ros_distro')

    def metadata_records(self):
        """``{name: {key: value}}`` of the MCAP Metadata records (first file wins)."""
        out = {}
        for mf in self._files:
            for k, v in mf.metadata.items():
                out.setdefault(k, v)
        return out

    def _channel(self, topic):
        for fi, cid in self._topic_channels.get(topic, ()):
            return self._files[fi].channels[cid]
        raise BagError(f'{self.path}: no topic {topic}')

    def qos_profiles_yaml(self, topic):
        """The ``offered_qos_profiles`` YAML text recorded for ``topic`` ('' if none)."""
        return self._channel(topic).metadata.get('offered_qos_profiles', '')

    def qos_profiles(self, topic):
        """The recorded offered QoS profiles of ``topic`` as normalized dicts."""
        try:
            return parse_qos_profiles(self.qos_profiles_yaml(topic))
        except (BagError, yaml.YAMLError) as exc:
            log.warning('%s: unparsable QoS of %s: %s', self.path, topic, exc)
            return []

    def type_description_hash(self, topic):
        return self._channel(topic).metadata.get('topic_type_hash', '')

    def schema(self, topic):
        """``(encoding, text)`` of the schema stored for ``topic``."""
        ch = self._channel(topic)
        for mf in self._files:
            s = mf.schemas.get(ch.schema_id)
            if s is not None:
                return s.encoding, s.data.decode('utf-8', 'replace')
        return '', ''

    def message_count(self, topics=None):
        """Number of messages (of ``topics``): from the statistics when every file has
        them, else by reading the bag."""
        wanted = None if topics is None else set(topics)
        if all(mf.statistics is not None for mf in self._files):
            n = 0
            for mf in self._files:
                counts = mf.statistics.channel_message_counts
                for cid, c in counts.items():
                    ch = mf.channels.get(cid)
                    if ch is not None and (wanted is None or ch.topic in wanted):
                        n += c
            return n
        return sum(1 for _ in self.records(topics))

    def time_range(self):
        """``(first_log_time_ns, last_log_time_ns)`` or ``(None, None)`` for no messages."""
        refs = [r for mf in self._files for r in mf.refs]
        if not refs:
            return None, None
        return min(r.start for r in refs), max(r.end for r in refs)

    # -- messages
    def records(self, topics=None):
        """Yield `BagRecord` in log-time order (ties: file order)."""
        yield from self._iterate(topics, True)

    def messages(self, topics=None):
        """Yield ``BagMessage(topic, type_name, log_time_ns, data)`` in log-time order."""
        yield from self._iterate(topics, False)

    def _iterate(self, topics, full):
        """Merge the units (chunks, ...) of all files by log time, ties in (file, unit
        offset, position in unit) order. Units are loaded lazily: only those that may
        hold a message earlier than the next one to yield. Each loaded unit is sorted;
        then the run of its messages before the earliest message any other unit may hold
        is yielded at once (the whole unit, when units do not overlap in time)."""
        wanted = None if topics is None else set(topics)
        # per file: channel id -> (topic, type), or None for a channel not wanted
        keys = [{cid: self._key_info(ch, wanted) for cid, ch in mf.channels.items()}
                for mf in self._files]
        refs = []
        for mf in self._files:
            file_keys = keys[mf.index]
            for r in mf.refs:
                if wanted is not None and r.channels is not None and \
                        not any(file_keys.get(c) for c in r.channels):
                    continue
                refs.append(r)
        refs.sort(key=lambda r: (r.start, r.file, r.offset))
        handles = {}
        heappush, heappop = heapq.heappush, heapq.heappop
        try:
            heap = []      # [log time of the unit's next message, file, offset, msgs, next]
            i, n_refs = 0, len(refs)
            while True:
                # Load every unit that may hold a message earlier than the heap's top.
                while i < n_refs:
                    ref = refs[i]
                    if heap:
                        top = heap[0]
                        if ref.start > top[0] or (ref.start == top[0] and
                                                  (ref.file, ref.offset) > (top[1], top[2])):
                            break
                    i += 1
                    msgs = self._load(ref, handles, keys, wanted, full)
                    if msgs:
                        heappush(heap, [msgs[0][2], ref.file, ref.offset, msgs, 0])
                if not heap:
                    return
                entry = heappop(heap)
                _t, file, offset, msgs, k = entry
                count = len(msgs)
                # the earliest (time, file, offset) any other unit may hold
                bound = heap[0] if heap else None
                if i < n_refs:
                    ref = refs[i]
                    if bound is None or (ref.start, ref.file, ref.offset) < \
                            (bound[0], bound[1], bound[2]):
                        bound = (ref.start, ref.file, ref.offset)
                if bound is None or msgs[-1][2] < bound[0]:
                    stop = count
                elif (file, offset) < (bound[1], bound[2]):
                    stop = bisect_right(msgs, bound[0], k, count, key=_log_time)
                else:
                    stop = bisect_left(msgs, bound[0], k, count, key=_log_time)
                if k == 0 and stop == count:
                    yield from msgs
                else:
                    yield from msgs[k:stop]
                if stop < count:
                    entry[0], entry[4] = msgs[stop][2], stop
                    heappush(heap, entry)
        finally:
            for h in handles.values():
                h.close()

    def _load(self, ref, handles, keys, wanted, full):
        """The sorted messages of one unit ([] if unreadable: marks the bag truncated)."""
        mf = self._files[ref.file]
        if ref.file not in handles and ref.kind != 'memory':
            handles[ref.file] = open(mf.path, 'rb')
        file_keys = keys[ref.file]

        def resolve(cid):                 # a channel defined inside the chunk (or nowhere)
            ch = mf.channels.get(cid)
            if ch is None:
                log.warning('%s: messages on undefined channel %d skipped', mf.path, cid)
                key = None
            else:
                if ch.topic not in self._types:
                    schema = mf.schemas.get(ch.schema_id)
                    self._types[ch.topic] = schema.name if schema else ''
                key = self._key_info(ch, wanted)
            file_keys[cid] = key
            return key
        try:
            return mf.load(handles.get(ref.file), ref, file_keys, resolve, full)
        except Exception as exc:  # noqa: BLE001
            self._mark_truncated(f'{mf.path}: unreadable chunk at byte {ref.offset} '
                                 f'skipped ({exc})')
            return []

    def _key_info(self, channel, wanted):
        if wanted is not None and channel.topic not in wanted:
            return None
        return channel.topic, self._types.get(channel.topic, '')

    def __iter__(self):
        return self.messages()

    @staticmethod
    def deserialize(type_name, raw):
        """CDR bytes -> message object of ``type_name``."""
        from rclpy.serialization import deserialize_message
        return deserialize_message(bytes(raw), get_message(type_name))

    def close(self):
        """Nothing to release (files are opened per iteration); for symmetry."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        return f'BagReader({str(self.path)!r}, topics={len(self._types)}, ' \
               f'truncated={self.truncated})'
