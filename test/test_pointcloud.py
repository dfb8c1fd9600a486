"""PointCloud2 <-> numpy: layout, round trips, malformed clouds, speed."""
import array

import numpy as np
import pytest

from wavebias_ros.ros.wire.pointcloud import PointCloudError, make_cloud, read_cloud

Header = pytest.importorskip('std_msgs.msg').Header
PointCloud2 = pytest.importorskip('sensor_msgs.msg').PointCloud2
PointField = pytest.importorskip('sensor_msgs.msg').PointField


def _fields(h=4, w=50, seed=0):
    rng = np.random.default_rng(seed)
    return {
        'x': rng.normal(size=(h, w)).astype(np.float32),
        'y': rng.normal(size=(h, w)),                                  # float64
        'z': -np.tile(np.arange(w, dtype=np.float32), (h, 1)),
        'beam': np.tile(np.arange(h, dtype=np.uint8)[:, None], (1, w)),
        'corr': rng.integers(-100, 100, size=(h, w)).astype(np.int8),
        'amp': rng.integers(0, 60000, size=(h, w)).astype(np.uint16),
        'ping': rng.integers(-30000, 30000, size=(h, w)).astype(np.int16),
        'count': rng.integers(0, 2**31, size=(h, w)).astype(np.uint32),
        'flags': rng.integers(-2**31, 2**31 - 1, size=(h, w)).astype(np.int32),
    }


def test_layout_and_round_trip():
    f = _fields()
    msg = make_cloud(Header(frame_id='adcp'), f)
    assert (msg.height, msg.width) == (4, 50)
    assert msg.is_bigendian is False
    sizes = [4, 8, 4, 1, 1, 2, 2, 4, 4]
    assert msg.point_step == sum(sizes)
    assert msg.row_step == msg.point_step * 50
    assert len(msg.data) == msg.row_step * msg.height
    assert [p.name for p in msg.fields] == list(f)
    assert [p.offset for p in msg.fields] == list(np.cumsum([0] + sizes[:-1]))
    assert [p.datatype for p in msg.fields] == [PointField.FLOAT32, PointField.FLOAT64,
                                                PointField.FLOAT32, PointField.UINT8,
                                                PointField.INT8, PointField.UINT16,
                                                PointField.INT16, PointField.UINT32,
                                                PointField.INT32]
    assert all(p.count == 1 for p in msg.fields)
    assert msg.is_dense is True
    assert msg.header.frame_id == 'adcp'
    # point 0 of row 1, field y, little-endian float64 at its offset
    off = 1 * msg.row_step + 4
    assert np.frombuffer(bytes(msg.data[off:off + 8]), '<f8')[0] == f['y'][1, 0]

    out = read_cloud(msg)
    assert list(out) == list(f)
    for name, a in f.items():
        assert out[name].shape == (4, 50)
        assert out[name].dtype == a.dtype
        np.testing.assert_array_equal(out[name], a)
    assert out['x'].flags.writeable and out['x'].flags.c_contiguous


def test_nan_makes_cloud_not_dense_and_survives_serialization():
    from rclpy.serialization import deserialize_message, serialize_message
    f = _fields()
    f['x'][2, 7] = np.nan
    msg = make_cloud(None, f)
    assert msg.is_dense is False
    back = deserialize_message(serialize_message(msg), PointCloud2)
    out = read_cloud(back, required=('x', 'beam'))
    assert np.isnan(out['x'][2, 7])
    np.testing.assert_array_equal(out['beam'], f['beam'])


def test_structured_array_one_d_input_and_dtype_cast():
    rec = np.zeros((3, 5), dtype=[('x', 'f8'), ('y', 'f8'), ('z', 'f8'), ('i', 'u1')])
    rec['x'] = np.arange(15).reshape(3, 5)
    rec['i'] = 7
    msg = make_cloud(Header(), rec, dtypes={'x': np.float32})
    assert msg.fields[0].datatype == PointField.FLOAT32 and msg.point_step == 4 + 8 + 8 + 1
    out = read_cloud(msg)
    assert out['x'].dtype == np.float32
    np.testing.assert_array_equal(out['x'], rec['x'])
    np.testing.assert_array_equal(out['i'], 7)

    row = make_cloud(Header(), {'x': np.arange(6.0), 'y': np.ones(6), 'z': np.zeros(6)})
    assert (row.height, row.width) == (1, 6)
    assert read_cloud(row)['x'].shape == (1, 6)
    flag = make_cloud(Header(), {'x': np.ones(3), 'y': np.ones(3), 'z': np.ones(3),
                                 'ok': np.array([True, False, True])})
    assert flag.fields[3].datatype == PointField.UINT8
    np.testing.assert_array_equal(read_cloud(flag)['ok'], [[1, 0, 1]])


def _manual_cloud(h, w, fields, point_step, row_step, data, big=False):
    msg = PointCloud2()
    msg.height, msg.width = h, w
    msg.fields = [PointField(name=n, offset=o, datatype=t, count=c) for n, o, t, c in fields]
    msg.point_step, msg.row_step = point_step, row_step
    msg.is_bigendian = big
    msg.data = array.array('B', data)
    return msg


def test_offsets_padding_row_padding_and_big_endian():
    h, w = 2, 3
    xyz = np.arange(h * w * 3, dtype=np.float32).reshape(h, w, 3)
    # PCL-style: x y z float32 then 4 pad bytes (point_step 16), 8 pad bytes per row.
    point_step, row_step = 16, 16 * w + 8
    for big in (False, True):
        buf = bytearray(row_step * h)
        for r in range(h):
            for c in range(w):
                base = r * row_step + c * point_step
                buf[base:base + 12] = xyz[r, c].astype('>f4' if big else '<f4').tobytes()
        msg = _manual_cloud(h, w, [('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1)],
                            point_step, row_step, bytes(buf), big=big)
        out = read_cloud(msg)
        for i, n in enumerate('xyz'):
            np.testing.assert_array_equal(out[n], xyz[:, :, i])
            assert out[n].dtype.byteorder in ('=', '|')
    # fields listed out of offset order, count 0 read as 1, count 3 as a sub-array
    data = np.arange(2 * 4, dtype='<f4').reshape(2, 4).tobytes()
    msg = _manual_cloud(1, 2, [('v', 4, 7, 3), ('x', 0, 7, 0)], 16, 32, data)
    out = read_cloud(msg, required=('x',))
    np.testing.assert_array_equal(out['x'], [[0, 4]])
    assert out['v'].shape == (1, 2, 3)
    np.testing.assert_array_equal(out['v'][0, 1], [5, 6, 7])


@pytest.mark.parametrize('mutate, match', [
    (lambda m: setattr(m, 'fields', [f for f in m.fields if f.name != 'z']), "required.*'z'"),
    (lambda m: setattr(m, 'data', array.array('B', bytes(m.data)[:-1])), 'data has 3199 bytes'),
    (lambda m: setattr(m, 'row_step', m.point_step * m.width - 1), 'row_step .* < point_step'),
    (lambda m: setattr(m.fields[1], 'datatype', 9), "'y' has unknown datatype 9"),
    (lambda m: setattr(m.fields[1], 'offset', 2), 'overlap'),
    (lambda m: setattr(m.fields[2], 'offset', 14), 'outside point_step'),
    (lambda m: setattr(m.fields[1], 'name', 'x'), 'duplicate field'),
])
def test_malformed_clouds_raise_clear_errors(mutate, match):
    msg = make_cloud(Header(), {k: v for k, v in _fields().items() if k in 'xyz'})
    assert msg.point_step == 16 and len(msg.data) == 3200
    mutate(msg)
    with pytest.raises(PointCloudError, match=match):
        read_cloud(msg)
    assert issubclass(PointCloudError, ValueError)


def test_make_cloud_rejects_bad_input():
    with pytest.raises(PointCloudError, match='shape'):
        make_cloud(Header(), {'x': np.zeros((2, 3)), 'y': np.zeros((3, 2))})
    with pytest.raises(PointCloudError, match='no PointField datatype'):
        make_cloud(Header(), {'x': np.zeros((2, 3), np.float16)})
    with pytest.raises(PointCloudError, match='no PointField datatype'):
        make_cloud(Header(), {'x': np.zeros((2, 3), np.int64)})
    with pytest.raises(PointCloudError, match='expected \\(height, width\\)'):
        make_cloud(Header(), {'x': np.zeros((2, 3, 4))})
    with pytest.raises(PointCloudError, match='at least one field'):
        make_cloud(Header(), {})
    with pytest.raises(PointCloudError, match='point_step'):
        make_cloud(Header(), {'x': np.zeros(3)}, point_step=4)
    padded = make_cloud(Header(), {'x': np.ones(3, np.float32)}, point_step=8)
    assert padded.point_step == 8 and padded.row_step == 24
    np.testing.assert_array_equal(read_cloud(padded, required=('x',))['x'], [[1, 1, 1]])


def test_empty_cloud():
    msg = make_cloud(Header(), {'x': np.zeros((0, 5)), 'y': np.zeros((0, 5)),
                                'z': np.zeros((0, 5))})
    assert msg.height == 0 and len(msg.data) == 0
    assert read_cloud(msg)['x'].shape == (0, 5)

