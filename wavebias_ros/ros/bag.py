"""rosbag2-compatible MCAP bags: `BagWriter` and a truncation-tolerant `BagReader`.

Built on the ``mcap`` package (record encoding, chunking, compression) and
``rclpy.serialization`` (CDR). No ``rosbag2_py`` needed.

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
* Reading: messages come out in log-time order (ties in file order), merged over chunks
  and over the files of a folder. An intact file is read through its summary section
  (chunk indexes); a damaged one (no footer: an interrupted recording, a cut copy) is
  scanned record by record, including the complete messages of a partially written last
  chunk; the reader then logs a warning and sets ``truncated = True`` instead of raising.
  A missing, empty or non-MCAP file raises `BagError` naming the path.
"""
import heapq
import io
import logging
import os
import re
import struct
import threading
import zlib
from pathlib import Path, PurePath
from typing import NamedTuple

import yaml

from .messages import canonical_type, get_message, schema_for, type_hash, type_name_of

__all__ = [
    'BagError', 'BagWriter', 'BagReader', 'BagMessage', 'BagRecord',
    'default_qos_profiles', 'qos_profiles_yaml', 'parse_qos_profiles',
    'qos_profile_to_dict', 'qos_profile_from_dict',
]

log = logging.getLogger(__name__)

MAGIC = b'\x89MCAP0\r\n'
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_CHUNK_INDEX, _OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX, _OP_DATA_END = 8, 11, 12, 13, 15
_FOOTER_LEN = 9 + 20 + len(MAGIC)
METADATA_VERSION = 9
DEFAULT_CHUNK_SIZE = 768 * 1024   # libmcap's / rosbag2's default chunk size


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


# ============================================================== writer

class _TopicInfo:
    __slots__ = ('name', 'type', 'channel_id', 'qos_yaml', 'hash', 'count')

    def __init__(self, name, type_, channel_id, qos_yaml, hash_):
        self.name, self.type, self.channel_id = name, type_, channel_id
        self.qos_yaml, self.hash, self.count = qos_yaml, hash_, 0


def _library_string():
    try:
        from importlib.metadata import version
        mcap_version = version('mcap')
    except Exception:  # noqa: BLE001
        mcap_version = '?'
    from .. import __version__
    return f'wavebias_ros {__version__} (mcap-python {mcap_version})'


class _WriteThrough:
    """File wrapper that flushes every write: the mcap writer writes whole records (a
    finished chunk, the header, metadata) at once, so each lands on disk when complete and
    an interrupted recording keeps every finished chunk."""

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
        from mcap.writer import CompressionType, Writer
        path = Path(path)
        comp = (compression or 'none').lower()
        kinds = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                 'none': CompressionType.NONE, '': CompressionType.NONE}
        if comp not in kinds:
            raise BagError(f'{path}: unknown compression {compression!r} (zstd, lz4 or none)')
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
        self._start = None
        self._end = None
        self._count = 0
        self.closed = False
        try:
            self._stream = _WriteThrough(open(self.file_path, 'wb'))
        except OSError as exc:
            raise BagError(f'{self.file_path}: cannot create bag file: {exc}') from None
        self._writer = Writer(self._stream, chunk_size=int(chunk_size),
                              compression=kinds[comp], enable_crcs=True)
        self._writer.start(profile='ros2', library=_library_string())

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
                schema_id = self._writer.register_schema(
                    name=type_name, encoding=encoding, data=text.encode('utf-8'))
                self._schemas[type_name] = schema_id
            hash_ = type_hash(type_name) if type_description_hash is None else \
                str(type_description_hash)
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=schema_id,
                metadata={'offered_qos_profiles': qos_yaml, 'topic_type_hash': hash_})
            info = _TopicInfo(topic, type_name, channel_id, qos_yaml, hash_)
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
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
            msg_type = None
        else:
            from rclpy.serialization import serialize_message
            msg_type = type_name_of(msg)
            data = serialize_message(msg)
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f'{self.path}: negative log time {log_time_ns} on {topic}')
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            self._check_open()
            info = self._topics.get(topic)
            if info is None:
                if msg_type is None:
                    raise BagError(f'{self.path}: topic {topic} was not added '
                                   '(add_topic before writing serialized bytes)')
                info = self.add_topic(topic, msg_type)
            elif msg_type is not None and msg_type != info.type:
                raise BagError(f'{self.path}: topic {topic} has type {info.type}, '
                               f'got a {msg_type}')
            self._writer.add_message(channel_id=info.channel_id, log_time=log_time_ns,
                                     data=data, publish_time=max(publish_time_ns, 0),
                                     sequence=int(sequence) & 0xFFFFFFFF)
            info.count += 1
            self._count += 1
            if self._start is None or log_time_ns < self._start:
                self._start = log_time_ns
            if self._end is None or log_time_ns > self._end:
                self._end = log_time_ns

    @property
    def message_count(self):
        return self._count

    def flush(self):
        """Write out the chunk in progress (a crash then loses nothing written so far)."""
        with self._lock:
            self._check_open()
            self._writer.flush()

    # -- metadata / close
    def bag_metadata(self):
        """The rosbag2 ``BagMetadata`` (version 9) of what was written so far, as a dict."""
        with self._lock:
            start = self._start if self._start is not None else 0
            duration = (self._end - self._start) if self._start is not None else 0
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


class _Ref:
    """A unit of messages to load: a chunk, a top-level message or recovered messages."""
    __slots__ = ('start', 'end', 'file', 'offset', 'kind', 'channels', 'payload')

    def __init__(self, start, end, file, offset, kind, channels=None, payload=None):
        self.start, self.end, self.file, self.offset = start, end, file, offset
        self.kind, self.channels, self.payload = kind, channels, payload


def _stream(data):
    from mcap.data_stream import ReadDataStream
    return ReadDataStream(io.BytesIO(data))


def _split_records(buf):
    """Yield ``(opcode, body)`` of the complete records in ``buf``; returns (as the
    generator's value) True if the buffer ended exactly on a record boundary."""
    pos, n = 0, len(buf)
    while pos < n:
        if pos + 9 > n:
            return False
        opcode, length = struct.unpack_from('<BQ', buf, pos)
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
            return zstandard.ZstdDecompressor().decompressobj().decompress(bytes(data))
        return zstandard.ZstdDecompressor().decompress(bytes(data),
                                                       max_output_size=uncompressed_size)
    if compression == 'lz4':
        import lz4.frame
        if partial:
            return lz4.frame.LZ4FrameDecompressor().decompress(bytes(data))
        return lz4.frame.decompress(bytes(data))
    raise BagError(f'unsupported chunk compression {compression!r}')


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
        from mcap.records import Schema
        s = Schema.read(_stream(body))
        self.schemas[s.id] = s

    def _add_channel(self, body):
        from mcap.records import Channel
        c = Channel.read(_stream(body))
        self.channels[c.id] = c

    def _add_metadata(self, body):
        from mcap.records import Metadata
        m = Metadata.read(_stream(body))
        self.metadata[m.name] = dict(m.metadata)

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
        from mcap.records import Header
        hdr = f.read(9)
        if len(hdr) == 9 and hdr[0] == _OP_HEADER:
            length = struct.unpack_from('<Q', hdr, 1)[0]
            body = f.read(length) if length <= self.size else b''
            if len(body) == length:
                try:
                    h = Header.read(_stream(body))
                    self.profile, self.library = h.profile, h.library
                except Exception:  # noqa: BLE001
                    pass

    def _read_summary(self, f):
        """Index from the summary section; False if there is no usable one."""
        from mcap.records import ChunkIndex, Footer, Statistics
        if self.size < 8 + _FOOTER_LEN + 9:
            return False
        f.seek(self.size - _FOOTER_LEN)
        tail = f.read(_FOOTER_LEN)
        if tail[-8:] != MAGIC or tail[0] != _OP_FOOTER or \
                struct.unpack_from('<Q', tail, 1)[0] != 20:
            return False
        footer = Footer.read(_stream(tail[9:29]))
        footer_start = self.size - _FOOTER_LEN
        self.footer_ok = True                 # the file is complete, summary or not
        if not 8 < footer.summary_start <= footer_start:
            return False
        f.seek(footer.summary_start)
        summary = f.read(footer_start - footer.summary_start)
        chunk_indexes, meta_offsets, stats = [], [], None
        try:
            gen = _split_records(summary)
            for opcode, body in gen:
                if opcode == _OP_SCHEMA:
                    self._add_schema(body)
                elif opcode == _OP_CHANNEL:
                    self._add_channel(body)
                elif opcode == _OP_CHUNK_INDEX:
                    chunk_indexes.append(ChunkIndex.read(_stream(body)))
                elif opcode == _OP_STATISTICS:
                    stats = Statistics.read(_stream(body))
                elif opcode == _OP_METADATA_INDEX:
                    from mcap.records import MetadataIndex
                    meta_offsets.append(MetadataIndex.read(_stream(body)))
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
        for mi in meta_offsets:
            try:
                f.seek(mi.offset)
                hdr = f.read(9)
                opcode, length = struct.unpack('<BQ', hdr)
                if opcode == _OP_METADATA:
                    self._add_metadata(f.read(length))
            except Exception as exc:  # noqa: BLE001
                log.warning('%s: unreadable metadata record %r: %s', self.path, mi.name, exc)
        return True

    def _scan(self, f):
        """No usable summary: walk the records from the start, recovering what is there."""
        from mcap.records import Chunk, Message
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
            opcode, length = struct.unpack('<BQ', f.read(9))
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
                    chunk = Chunk.read(_stream(f.read(length)))
                    records = self._chunk_records(chunk)
                    chans = set()
                    for op, body in records:
                        if op == _OP_SCHEMA:
                            self._add_schema(body)
                        elif op == _OP_CHANNEL:
                            self._add_channel(body)
                        elif op == _OP_MESSAGE:
                            chans.add(struct.unpack_from('<H', body, 0)[0])
                    if chans:
                        self.refs.append(_Ref(chunk.message_start_time, chunk.message_end_time,
                                              self.index, pos, 'chunk', channels=chans))
                elif opcode == _OP_MESSAGE:
                    body = f.read(length)
                    m = Message.read(_stream(body), length)
                    self.refs.append(_Ref(m.log_time, m.log_time, self.index, pos, 'message',
                                          channels={m.channel_id}))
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

    def _chunk_records(self, chunk):
        data = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            raise BagError('chunk CRC mismatch')
        return list(_split_records(data))

    def _recover_partial_chunk(self, f, pos, size):
        """Complete messages at the start of a chunk whose end is missing."""
        from mcap.records import Message
        f.seek(pos + 9)
        body = f.read(size - pos - 9)
        try:
            start, end_t, _usize, _crc, clen = struct.unpack_from('<QQQII', body, 0)
            off = 32
            compression = body[off:off + clen].decode('utf-8')
            off += clen + 8            # + records length (u64)
            if off > len(body):
                return
            data = _decompress(compression, body[off:], _usize, partial=True)
        except Exception as exc:  # noqa: BLE001
            log.debug('%s: partial chunk at %d not recoverable: %s', self.path, pos, exc)
            return
        messages = []
        for op, rec in _split_records(data):
            try:
                if op == _OP_SCHEMA:
                    self._add_schema(rec)
                elif op == _OP_CHANNEL:
                    self._add_channel(rec)
                elif op == _OP_MESSAGE:
                    messages.append(Message.read(_stream(rec), len(rec)))
            except Exception:  # noqa: BLE001 - stop at the first unparsable record
                break
        if messages:
            times = [m.log_time for m in messages]
            self.refs.append(_Ref(min(times), max(times), self.index, pos, 'memory',
                                  channels={m.channel_id for m in messages},
                                  payload=messages))

    def load(self, f, ref):
        """Messages of a unit, in file order."""
        from mcap.records import Chunk, Message
        if ref.kind == 'memory':
            return ref.payload
        f.seek(ref.offset)
        opcode, length = struct.unpack('<BQ', f.read(9))
        body = f.read(length)
        if len(body) != length:
            raise BagError(f'{self.path}: record at byte {ref.offset} is cut')
        if ref.kind == 'message':
            return [Message.read(_stream(body), length)]
        if opcode != _OP_CHUNK:
            raise BagError(f'{self.path}: no chunk at byte {ref.offset}')
        out = []
        for op, rec in self._chunk_records(Chunk.read(_stream(body))):
            if op == _OP_MESSAGE:
                out.append(Message.read(_stream(rec), len(rec)))
            elif op == _OP_CHANNEL and ref.kind == 'chunk':
                c_id = struct.unpack_from('<H', rec, 0)[0]
                if c_id not in self.channels:
                    self._add_channel(rec)
            elif op == _OP_SCHEMA:
                s_id = struct.unpack_from('<H', rec, 0)[0]
                if s_id not in self.schemas:
                    self._add_schema(rec)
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
        wanted = None if topics is None else set(topics)
        # (file, channel) -> (topic, type), or None for a channel not wanted
        keys = {}
        for mf in self._files:
            for cid, ch in mf.channels.items():
                keys[(mf.index, cid)] = self._key_info(ch, wanted)
        refs = []
        for mf in self._files:
            for r in mf.refs:
                if wanted is not None and r.channels is not None and \
                        not any(keys.get((mf.index, c)) for c in r.channels):
                    continue
                refs.append(r)
        refs.sort(key=lambda r: (r.start, r.file, r.offset))
        handles = {}
        try:
            heap = []
            i = 0
            while i < len(refs) or heap:
                # Load every unit that may hold a message earlier than the heap's top.
                while i < len(refs) and (not heap or refs[i].start <= heap[0][0]):
                    ref = refs[i]
                    i += 1
                    mf = self._files[ref.file]
                    if ref.file not in handles and ref.kind != 'memory':
                        handles[ref.file] = open(mf.path, 'rb')
                    try:
                        msgs = mf.load(handles.get(ref.file), ref)
                    except Exception as exc:  # noqa: BLE001
                        self._mark_truncated(f'{mf.path}: unreadable chunk at byte '
                                             f'{ref.offset} skipped ({exc})')
                        continue
                    for j, m in enumerate(msgs):
                        key = (ref.file, m.channel_id)
                        if key not in keys:
                            ch = mf.channels.get(m.channel_id)   # defined inside the chunk
                            if ch is None:
                                log.warning('%s: messages on undefined channel %d skipped',
                                            mf.path, m.channel_id)
                                keys[key] = None
                            else:
                                if ch.topic not in self._types:
                                    schema = mf.schemas.get(ch.schema_id)
                                    self._types[ch.topic] = schema.name if schema else ''
                                keys[key] = self._key_info(ch, wanted)
                        if keys[key] is None:
                            continue
                        heapq.heappush(heap, (m.log_time, ref.file, ref.offset, j, key, m))
                if heap:
                    t, _f, _o, _j, key, m = heapq.heappop(heap)
                    topic, type_name = keys[key]
                    yield BagRecord(topic, type_name, t, m.data, m.publish_time, m.sequence)
        finally:
            for h in handles.values():
                h.close()

    def _key_info(self, channel, wanted):
        if wanted is not None and channel.topic not in wanted:
            return None
        return channel.topic, self._types.get(channel.topic, '')

    def messages(self, topics=None):
        """Yield ``BagMessage(topic, type_name, log_time_ns, data)`` in log-time order."""
        for r in self.records(topics):
            yield BagMessage(r.topic, r.type_name, r.log_time_ns, r.data)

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
