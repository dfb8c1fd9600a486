"""ROS 2 message helpers: type lookup, rosbag2 schema text, type hashes, time stamps.

Conventions followed
--------------------
* Type names are ``pkg/msg/Type`` (canonical, what rosbag2 and the graph report); the
  short ROS 1 style ``pkg/Type`` is accepted everywhere and means ``pkg/msg/Type``.
* `message_definition` reproduces the text rosbag2's MCAP storage plugin
  (``rosbag2_storage_mcap``, ``MessageDefinitionCache``) writes into a Schema record with
  encoding ``ros2msg``: the root type's ``.msg`` file verbatim, then, depth first, for every
  nested non-primitive type not already emitted (the dependencies of each type taken in
  sorted order), a ``"\\n"``, a line of 80 ``=``, a line ``MSG: <name as written in the
  .msg, e.g. std_msgs/Header>`` and that type's ``.msg`` text. Field types are found with
  the same regular expression rosbag2 uses, so the output is byte-identical for the same
  ``.msg`` files. If no ``.msg`` exists but an ``.idl`` does, the ``ros2idl`` variant
  (``IDL:`` delimiters, ``#include`` dependencies) is produced, as rosbag2 falls back to.
* ``.msg``/``.idl``/``.json`` files are searched, in this order, in the install prefix of
  the imported Python package (so the text matches the class that serializes), the
  ament index (``ament_index_python``, needs ``AMENT_PREFIX_PATH``), every prefix of
  ``AMENT_PREFIX_PATH`` and ``sys.prefix`` (pip-installed ROS wheels put them in
  ``<venv>/share/<pkg>/msg``).
* Times: integer nanoseconds since the epoch (or since the clock's origin); a
  ``builtin_interfaces/Time`` has ``sec`` (int32, floor) and ``nanosec`` in [0, 1e9).
"""
import functools
import importlib
import importlib.util
import json
import os
import re
import sys
from pathlib import Path

__all__ = [
    'MessageTypeError', 'MessageDefinitionError', 'normalize_type', 'canonical_type',
    'get_message',
    'type_name_of', 'interface_file', 'message_definition', 'schema_for', 'type_hash',
    'stamp_to_ns', 'ns_to_stamp',
]

_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(?:(msg|srv|action)/)?([A-Za-z][A-Za-z0-9_]*)$')
# rosbag2_storage_mcap: field types of a .msg ("foo_msgs/Bar" in "foo_msgs/Bar[] bar").
_MSG_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
# ... and of an .idl ("#include <foo_msgs/msg/Bar.idl>").
_IDL_INCLUDE_RE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))
_DELIMITER = '=' * 80 + '\n'
_MAX_DEPTH = 50


class MessageTypeError(ValueError):
    """A message type name is malformed or its Python class cannot be imported."""


class MessageDefinitionError(LookupError):
    """No .msg/.idl definition could be found for a type."""


def normalize_type(type_name):
    """``'sensor_msgs/Imu'`` or ``'sensor_msgs/msg/Imu'`` -> ``('sensor_msgs', 'msg', 'Imu')``."""
    if not isinstance(type_name, str):
        raise MessageTypeError(f'message type name must be a string, got {type_name!r}')
    m = _TYPE_RE.match(type_name.strip())
    if not m:
        raise MessageTypeError(
            f'malformed message type name {type_name!r} (expected pkg/msg/Type or pkg/Type)')
    return m.group(1), m.group(2) or 'msg', m.group(3)


def canonical_type(type_name):
    """``'sensor_msgs/Imu'`` -> ``'sensor_msgs/msg/Imu'``."""
    return '/'.join(normalize_type(type_name))


def get_message(type_name):
    """The Python class of a ROS 2 interface type (``'sensor_msgs/msg/Imu'`` or
    ``'sensor_msgs/Imu'``); a class is returned unchanged."""
    if isinstance(type_name, type):
        return type_name
    pkg, iface, name = normalize_type(type_name)
    return _import_type(pkg, iface, name)


@functools.lru_cache(maxsize=None)
def _import_type(pkg, iface, name):
    try:
        module = importlib.import_module(f'{pkg}.{iface}')
    except ImportError as exc:
        raise MessageTypeError(
            f'cannot import {pkg}.{iface} for type {pkg}/{iface}/{name}: {exc}') from None
    try:
        cls = getattr(module, name)
    except AttributeError:
        raise MessageTypeError(f'{pkg}.{iface} has no type {name!r}') from None
    if not isinstance(cls, type):
        raise MessageTypeError(f'{pkg}.{iface}.{name} is not a message class')
    return cls


def type_name_of(msg_or_class):
    """``'sensor_msgs/msg/Imu'`` for an Imu instance or the Imu class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split('.')
    if len(parts) < 2 or parts[1] not in ('msg', 'srv', 'action'):
        raise MessageTypeError(f'{cls!r} is not a generated ROS 2 interface class')
    return f'{parts[0]}/{parts[1]}/{cls.__name__}'


# ---------------------------------------------------------------- interface files

def _share_dirs(pkg):
    """Candidate ``share/<pkg>`` directories, best first, existing ones only."""
    cands = []
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            # <prefix>/lib/pythonX.Y/site-packages/<pkg>  ->  <prefix>/share/<pkg>
            for parent in list(Path(loc).resolve().parents)[:5]:
                cands.append(parent / 'share' / pkg)
    if os.environ.get('AMENT_PREFIX_PATH'):
        try:
            from ament_index_python.packages import get_package_share_directory
            cands.append(Path(get_package_share_directory(pkg)))
        except Exception:  # noqa: BLE001 - not installed / not indexed
            pass
        for prefix in os.environ['AMENT_PREFIX_PATH'].split(os.pathsep):
            if prefix:
                cands.append(Path(prefix) / 'share' / pkg)
    for prefix in (sys.prefix, sys.base_prefix):
        cands.append(Path(prefix) / 'share' / pkg)
    seen, out = set(), []
    for c in cands:
        key = str(c)
        if key not in seen and c.is_dir():
            seen.add(key)
            out.append(c)
    return out


@functools.lru_cache(maxsize=None)
def interface_file(type_name, ext='msg'):
    """Path of ``<share>/<pkg>/<msg|srv|action>/<Type>.<ext>`` or None."""
    pkg, iface, name = normalize_type(type_name)
    for share in _share_dirs(pkg):
        p = share / iface / f'{name}.{ext}'
        if p.is_file():
            return p
    return None


@functools.lru_cache(maxsize=None)
def _read_text(path):
    with open(path, 'r', encoding='utf-8', newline='') as f:
        return f.read()


def _msg_dependencies(text, package):
    deps = set()
    for m in _MSG_FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if '/' in t else f'{package}/{t}')
    return sorted(deps)


def _idl_dependencies(text):
    return sorted({m.group(1) for m in _IDL_INCLUDE_RE.finditer(text)})


def _full_text(root, fmt):
    seen = set()
    ext = 'msg' if fmt == 'msg' else 'idl'
    tag = 'MSG: ' if fmt == 'msg' else 'IDL: '

    def load(name):
        path = interface_file(name, ext)
        if path is None:
            raise MessageDefinitionError(f'no .{ext} definition found for {name}')
        return _read_text(path)

    def append(name, depth):
        if depth <= 0:
            raise MessageDefinitionError(f'max recursion depth resolving definition of {root}')
        text = load(name)
        if fmt == 'msg':
            deps = _msg_dependencies(text, normalize_type(name)[0])
        else:
            deps = _idl_dependencies(text)
        parts = [text]
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                parts.append('\n' + _DELIMITER + tag + dep + '\n')
                parts.append(append(dep, depth - 1))
        return ''.join(parts)

    if fmt == 'msg':
        return append(root, _MAX_DEPTH)
    return _DELIMITER + tag + root + '\n' + append(root, _MAX_DEPTH)


@functools.lru_cache(maxsize=None)
def schema_for(type_name):
    """``(schema_encoding, text)`` as rosbag2 writes it: ``('ros2msg', ...)`` from the
    ``.msg`` files, falling back to ``('ros2idl', ...)``; raises `MessageDefinitionError`."""
    root = canonical_type(type_name)
    try:
        return 'ros2msg', _full_text(root, 'msg')
    except MessageDefinitionError as msg_err:
        try:
            return 'ros2idl', _full_text(root, 'idl')
        except MessageDefinitionError:
            raise msg_err from None


def message_definition(type_name):
    """The full ``ros2msg`` schema text of a type, exactly as rosbag2 writes it into MCAP."""
    encoding, text = schema_for(type_name)
    if encoding != 'ros2msg':
        raise MessageDefinitionError(
            f'no .msg definition for {type_name} (only .idl); use schema_for()')
    return text


@functools.lru_cache(maxsize=None)
def type_hash(type_name):
    """The ``RIHS01_...`` type description hash of a type (from the ``.json`` type
    description installed next to the ``.msg``), or ``''`` when unavailable."""
    canonical = canonical_type(type_name)
    path = interface_file(canonical, 'json')
    if path is None:
        return ''
    try:
        data = json.loads(_read_text(path))
        for entry in data.get('type_hashes', ()):
            if entry.get('type_name') == canonical:
                return str(entry.get('hash_string', ''))
    except (ValueError, AttributeError, TypeError):
        pass
    return ''


# ---------------------------------------------------------------- time

_NS = 1_000_000_000


def stamp_to_ns(stamp):
    """``builtin_interfaces/Time`` (or ``Duration``, anything with ``sec``/``nanosec``) ->
    int nanoseconds."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


_Time = None


def ns_to_stamp(ns):
    """int nanoseconds -> ``builtin_interfaces/Time`` (sec floored, nanosec in [0, 1e9))."""
    global _Time
    if _Time is None:
        from builtin_interfaces.msg import Time as _Time
    ns = int(ns)
    sec, nanosec = divmod(ns, _NS)
    if not -2**31 <= sec < 2**31:
        raise ValueError(f'{ns} ns does not fit a builtin_interfaces/Time (int32 seconds)')
    return _Time(sec=sec, nanosec=nanosec)
