"""``sensor_msgs/PointCloud2`` <-> numpy, vectorised (no per-point Python loops).

Conventions followed
--------------------
* A cloud is *organized*: ``height`` rows x ``width`` points (for an ADCP, e.g. beams or
  components x cells). Every field comes back as an ``(height, width)`` array; a
  1-D input array is taken as one row (``height == 1``).
* `make_cloud` packs the fields in the order given, without padding, little-endian
  (``is_bigendian = False``); ``point_step`` is the sum of the field sizes (or the
  ``point_step`` asked for, e.g. 16 for PCL-style xyz+pad), ``row_step = point_step *
  width`` and ``is_dense`` is False iff any floating-point field holds a NaN.
* `read_cloud` builds one numpy structured dtype from the ``PointField`` list (honouring
  offsets, datatypes INT8..FLOAT64 and ``is_bigendian``; ``count`` 0 is read as 1, as
  some drivers write it, and ``count`` > 1 gives ``(height, width, count)``), views
  ``data`` with strides ``(row_step, point_step)`` and returns native-endian copies.
  Malformed clouds raise `PointCloudError` (a ``ValueError``) saying what is wrong.
"""
import array

import numpy as np

__all__ = ['PointCloudError', 'DATATYPES', 'make_cloud', 'read_cloud', 'cloud_dtype']

# sensor_msgs/PointField datatype constants -> numpy scalar type.
DATATYPES = {
    1: np.dtype(np.int8),     # INT8
    2: np.dtype(np.uint8),    # UINT8
    3: np.dtype(np.int16),    # INT16
    4: np.dtype(np.uint16),   # UINT16
    5: np.dtype(np.int32),    # INT32
    6: np.dtype(np.uint32),   # UINT32
    7: np.dtype(np.float32),  # FLOAT32
    8: np.dtype(np.float64),  # FLOAT64
}
_DATATYPE_OF = {(dt.kind, dt.itemsize): code for code, dt in DATATYPES.items()}
_DATATYPE_NAMES = {1: 'INT8', 2: 'UINT8', 3: 'INT16', 4: 'UINT16', 5: 'INT32', 6: 'UINT32',
                   7: 'FLOAT32', 8: 'FLOAT64'}


class PointCloudError(ValueError):
    """A PointCloud2 cannot be built or read; the message says why."""


def _datatype_code(dtype, name):
    dtype = np.dtype(dtype)
    if dtype.kind == 'b':
        dtype = np.dtype(np.uint8)
    code = _DATATYPE_OF.get((dtype.kind, dtype.itemsize))
    if code is None or dtype.shape:
        raise PointCloudError(
            f'field {name!r}: dtype {dtype} has no PointField datatype '
            '(use int8/uint8/int16/uint16/int32/uint32/float32/float64)')
    return code


def make_cloud(header, fields, dtypes=None, *, point_step=None, frame_id=None, share_fields=False):
    """Build an organized ``sensor_msgs/msg/PointCloud2``.

    ``header``: a ``std_msgs/Header`` (or None for an empty one). ``fields``: a mapping
    ``name -> array`` (all the same shape ``(height, width)``, or 1-D for one row) or a
    numpy structured array of shape ``(height, width)`` / ``(n,)``. ``dtypes`` optionally
    maps names to the dtype to store (default: the array's own; bool is stored as uint8).
    ``point_step`` may pad each point beyond the packed size. ``frame_id`` overrides
    ``header.frame_id``. ``share_fields``: the cloud's PointField objects are shared by every
    cloud of the same layout made so (building them is most of the cost of a small cloud): for
    outputs that are only published, never modified.
    """
    PointCloud2, PointField, Header = _MSG or _message_classes()

    dtypes = dict(dtypes or {})
    if isinstance(fields, np.ndarray) and fields.dtype.names:
        names = list(fields.dtype.names)
        columns = {n: fields[n] for n in names}
    elif hasattr(fields, 'items'):
        names = list(fields.keys())
        columns = {n: np.asarray(v) for n, v in fields.items()}
    else:
        raise PointCloudError('fields must be a mapping name -> array or a structured array')
    if not names:
        raise PointCloudError('a point cloud needs at least one field')
    for n in dtypes:
        if n not in columns:
            raise PointCloudError(f'dtypes names unknown field {n!r}')

    shape = None
    for n in names:
        if not isinstance(n, str) or not n:
            raise PointCloudError(f'field names must be non-empty strings, got {n!r}')
        a = columns[n]
        if a.ndim == 1:
            a = a.reshape(1, -1)
        if a.ndim != 2:
            raise PointCloudError(f'field {n!r} has shape {a.shape}; expected (height, width)')
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise PointCloudError(
                f'field {n!r} has shape {a.shape}, other fields have {shape}')
        columns[n] = a
    height, width = shape

    if dtypes:
        strs = tuple(np.dtype(dtypes.get(n, columns[n].dtype)).str for n in names)
    else:
        strs = tuple(columns[n].dtype.str for n in names)
    layout = _layout(tuple(names), strs, point_step)
    dtype, codes, point_fields, packed, point_step = layout

    buf = np.zeros((height, width), dtype=dtype) if point_step > packed else \
        np.empty((height, width), dtype=dtype)
    for n in names:
        buf[n] = columns[n]
    # dense: no NaN in a floating-point field (checked on the stored values, all fields at once)
    dense = True
    floats = [n for n, code in zip(names, codes) if code in (7, 8)]
    if floats:
        dense = not np.isnan(np.stack([buf[n] for n in floats])).any()

    msg = PointCloud2()
    msg.header = header if header is not None else Header()
    if frame_id is not None:
        msg.header.frame_id = frame_id
    msg.height = int(height)
    msg.width = int(width)
    if share_fields:
        shared = _POINT_FIELDS.get(point_fields)
        if shared is None:
            shared = _POINT_FIELDS[point_fields] = tuple(PointField(name=n, offset=o, datatype=c, count=1)
                                                          for n, o, c in point_fields)
        msg.fields = list(shared)
    else:
        msg.fields = [PointField(name=n, offset=o, datatype=c, count=1) for n, o, c in point_fields]
    msg.is_bigendian = False
    msg.point_step = int(point_step)
    msg.row_step = int(point_step) * int(width)
    msg.data = array.array('B', buf.tobytes())
    msg.is_dense = bool(dense)
    return msg


_LAYOUTS = {}
_POINT_FIELDS = {}
_MSG = None


def _message_classes():
    """(PointCloud2, PointField, Header), imported on first use (the module itself needs no ROS)."""
    global _MSG
    from sensor_msgs.msg import PointCloud2, PointField
    from std_msgs.msg import Header
    _MSG = (PointCloud2, PointField, Header)
    return _MSG


def _layout(names, dtype_strs, point_step):
    """The packed layout of fields ``names`` stored as ``dtype_strs``: (structured dtype,
    datatype codes, (name, offset, datatype) per field, packed size, point_step); cached, as
    a node builds clouds of the same few layouts over and over."""
    key = (names, dtype_strs, point_step)
    hit = _LAYOUTS.get(key)
    if hit is not None:
        return hit
    offsets, formats, codes = [], [], []
    offset = 0
    for n, d in zip(names, dtype_strs):
        code = _datatype_code(np.dtype(d), n)
        dt = DATATYPES[code].newbyteorder('<')
        offsets.append(offset)
        formats.append(dt)
        codes.append(code)
        offset += dt.itemsize
    packed = offset
    step = packed if point_step is None else int(point_step)
    if step < packed:
        raise PointCloudError(f'point_step {step} < packed point size {packed}')
    dtype = np.dtype({'names': list(names), 'formats': formats, 'offsets': offsets,
                      'itemsize': step})
    fields = tuple((n, int(o), int(c)) for n, o, c in zip(names, offsets, codes))
    hit = (dtype, tuple(codes), fields, packed, step)
    if len(_LAYOUTS) >= 256:
        _LAYOUTS.pop(next(iter(_LAYOUTS)))
    _LAYOUTS[key] = hit
    return hit


_DTYPES = {}


def cloud_dtype(msg):
    """The numpy structured dtype (itemsize ``point_step``) described by ``msg.fields``;
    validates datatypes, counts, duplicate names and that fields lie inside a point
    without overlapping. Cached per layout (a stream of pings repeats one layout)."""
    point_step = int(msg.point_step)
    key = (point_step, bool(msg.is_bigendian),
           tuple((f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields))
    dtype = _DTYPES.get(key)
    if dtype is None:
        dtype = _build_dtype(*key)
        if len(_DTYPES) >= 256:
            _DTYPES.pop(next(iter(_DTYPES)))
        _DTYPES[key] = dtype
    return dtype


def _build_dtype(point_step, is_bigendian, fields):
    order = '>' if is_bigendian else '<'
    names, formats, offsets = [], [], []
    spans = []
    for name, offset, datatype, count in fields:
        if name in names:
            raise PointCloudError(f'duplicate field name {name!r}')
        base = DATATYPES.get(datatype)
        if base is None:
            raise PointCloudError(
                f'field {name!r} has unknown datatype {datatype} (expected 1..8, INT8..FLOAT64)')
        count = count if count > 0 else 1
        dt = base.newbyteorder(order)
        if count > 1:
            dt = np.dtype((dt, (count,)))
        start, end = offset, offset + dt.itemsize
        if end > point_step:
            raise PointCloudError(
                f'field {name!r} ({_DATATYPE_NAMES[datatype]} x{count} at offset '
                f'{start}) ends at byte {end}, outside point_step {point_step}')
        for other, (s, e) in spans:
            if start < e and s < end:
                raise PointCloudError(
                    f'fields {other!r} (bytes {s}..{e}) and {name!r} (bytes {start}..{end}) '
                    'overlap')
        spans.append((name, (start, end)))
        names.append(name)
        formats.append(dt)
        offsets.append(start)
    if point_step <= 0 and names:
        raise PointCloudError(f'point_step is {point_step}')
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                     'itemsize': max(point_step, 1)})


def read_cloud(msg, required=('x', 'y', 'z'), fields=None):
    """Read a ``sensor_msgs/PointCloud2`` into ``{name: ndarray (height, width)}``.

    ``required`` fields must be present (else `PointCloudError`); ``fields`` restricts the
    output to those names (all fields by default). Arrays are native-endian copies.
    """
    dtype = cloud_dtype(msg)
    available = list(dtype.names)
    missing = [n for n in (required or ()) if n not in available]
    if missing:
        raise PointCloudError(
            f'point cloud lacks required field(s) {missing}; it has {available}')
    wanted = available if fields is None else list(fields)
    unknown = [n for n in wanted if n not in available]
    if unknown:
        raise PointCloudError(f'point cloud has no field(s) {unknown}; it has {available}')

    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    data = msg.data
    nbytes = len(data)
    if row_step < point_step * width:
        raise PointCloudError(
            f'row_step {row_step} < point_step {point_step} x width {width}')
    if nbytes != row_step * height:
        raise PointCloudError(
            f'data has {nbytes} bytes, expected row_step {row_step} x height {height} '
            f'= {row_step * height}')
    if height == 0 or width == 0 or not wanted:
        return {n: np.empty((height, width) + dtype[n].shape, dtype=dtype[n].base.newbyteorder('='))
                for n in wanted}
    if not isinstance(data, (bytes, bytearray, memoryview, array.array, np.ndarray)):
        data = bytes(data)
    raw = np.frombuffer(data, dtype=np.uint8)
    points = np.ndarray(shape=(height, width), dtype=dtype, buffer=raw,
                        strides=(row_step, point_step))
    out = {}
    for n in wanted:
        col = points[n]  # (height, width) or (height, width, count) strided view
        out[n] = col.astype(col.dtype.newbyteorder('='), copy=True)
    return out
