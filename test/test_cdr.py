"""Fast CDR encoders (`cdr.serialize`, `cdr.ENCODERS`) against rclpy, byte for byte.

rmw_fastrtps does not write alignment padding (Fast-CDR skips those bytes, so they hold
whatever the heap buffer held, and change from run to run); the encoders write zeros. So
every comparison computes, independently of `cdr` -- by walking the message's rosidl type
description -- where the padding lies and how long the message is, checks that rclpy's
bytes have that length, that our padding is zero, and that every other byte is rclpy's.
"""
import math
import random
import string
import struct
import subprocess
import sys

import numpy as np
import pytest

from wavebias_ros.ros.wire import cdr

serialization = pytest.importorskip('rclpy.serialization')
definition = pytest.importorskip('rosidl_parser.definition')
serialize_message = serialization.serialize_message
deserialize_message = serialization.deserialize_message

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import TwistWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import Imu, MagneticField, PointCloud2, PointField  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402

TYPES = {
    'sensor_msgs/msg/PointCloud2': PointCloud2,
    'sensor_msgs/msg/Imu': Imu,
    'nav_msgs/msg/Odometry': Odometry,
    'diagnostic_msgs/msg/DiagnosticArray': DiagnosticArray,
    'geometry_msgs/msg/TwistWithCovarianceStamped': TwistWithCovarianceStamped,
}
NAME_OF = {cls: name for name, cls in TYPES.items()}

# --------------------------------------------------------------- reference layout walker

_SIZES = {'boolean': 1, 'octet': 1, 'char': 1, 'uint8': 1, 'int8': 1, 'uint16': 2, 'int16': 2,
          'uint32': 4, 'int32': 4, 'float': 4, 'uint64': 8, 'int64': 8, 'double': 8}


def _c_string(s):
    # rclpy copies a C string: the characters up to an embedded NUL
    return s.split('\x00', 1)[0].encode('utf-8')


def layout(msg):
    """(total length, absolute positions of alignment padding) of ``msg`` as XCDR1 with the
    4-byte encapsulation header, from the rosidl type description alone."""
    pads = []
    pos = 0  # payload offset

    def align(a):
        nonlocal pos
        while pos % a:
            pads.append(4 + pos)
            pos += 1

    def value(t, v):
        nonlocal pos
        if isinstance(t, definition.BasicType):
            size = _SIZES[t.typename]
            align(size)
            pos += size
        elif isinstance(t, definition.UnboundedString):
            align(4)
            pos += 4 + len(_c_string(v)) + 1
        elif isinstance(t, definition.NamespacedType):
            message(v)
        elif isinstance(t, definition.Array):
            assert len(v) == t.size
            for e in (v):
                value(t.value_type, e)
        elif isinstance(t, definition.UnboundedSequence):
            align(4)
            pos += 4
            if isinstance(t.value_type, definition.BasicType) and len(v):
                size = _SIZES[t.value_type.typename]
                align(size)
                pos += size * len(v)
            else:
                for e in v:
                    value(t.value_type, e)
        else:
            raise NotImplementedError(t)

    def message(m):
        for name, t in zip(m.get_fields_and_field_types(), m.SLOT_TYPES):
            value(t, getattr(m, name))

    message(msg)
    return 4 + pos, pads


def check(msg):
    """``cdr.serialize(msg)`` is rclpy's serialization (data bytes equal, padding zero),
    comes from the fast encoder, and round-trips through rclpy."""
    ours = cdr.serialize(msg)
    assert isinstance(ours, bytes)
    assert cdr.ENCODERS[NAME_OF[type(msg)]](msg) == ours  # the fast path, not the fallback
    ref = bytearray(serialize_message(msg))
    total, pads = layout(msg)
    assert len(ref) == total
    assert len(ours) == total
    assert ours[:4] == b'\x00\x01\x00\x00'
    for p in pads:
        assert ours[p] == 0, f'padding byte {p} is {ours[p]}'
        ref[p] = 0
    if ours != bytes(ref):
        first = next(i for i in range(total) if ours[i] != ref[i])
        pytest.fail(f'{type(msg).__name__}: byte {first} differs (padding at {pads}): '
                    f'ours {ours[first:first + 16].hex()} rclpy {bytes(ref[first:first + 16]).hex()}')
    back = deserialize_message(ours, type(msg))
    assert cdr.serialize(back) == ours
    if not _has_nan(msg) and not _has_nul(msg):
        assert back == msg
    return ours


def _has_nan(m):
    for name in m.get_fields_and_field_types():
        v = getattr(m, name)
        if isinstance(v, float) and math.isnan(v):
            return True
        if isinstance(v, np.ndarray) and np.isnan(v).any():
            return True
        if hasattr(v, 'get_fields_and_field_types') and _has_nan(v):
            return True
        if isinstance(v, list) and any(_has_nan(e) for e in v):
            return True
    return False


def _has_nul(m):
    for name in m.get_fields_and_field_types():
        v = getattr(m, name)
        if isinstance(v, str) and '\x00' in v:
            return True
        if hasattr(v, 'get_fields_and_field_types') and _has_nul(v):
            return True
        if isinstance(v, list) and any(_has_nul(e) for e in v):
            return True
    return False


# ------------------------------------------------------------------ random messages

_ALPHABETS = [string.ascii_letters + string.digits + '_/',
              'äöüßéèñçÅØ', '波浪偏差日本語', '🌊🚢⚓', string.printable]
_SPECIAL = [math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1.7976931348623157e308, -1e-300]


def rstr(rng, n=None):
    if n is None:
        n = rng.choice([0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, rng.randint(10, 40)])
    alphabet = rng.choice(_ALPHABETS)
    return ''.join(rng.choice(alphabet) for _ in range(n))


def rfloat(rng):
    r = rng.random()
    if r < 0.15:
        return rng.choice(_SPECIAL)
    if r < 0.25:
        return float(rng.randint(-5, 5))
    return rng.gauss(0, 10 ** rng.uniform(-6, 6))


def rcov(rng, n):
    c = np.array([rfloat(rng) for _ in range(n)], dtype=np.float64)
    return c if rng.random() < 0.5 else np.zeros(n)


def rheader(rng, frame_id=None):
    return Header(stamp=Time(sec=rng.randint(-2**31, 2**31 - 1), nanosec=rng.randint(0, 2**32 - 1)),
                  frame_id=rstr(rng) if frame_id is None else frame_id)


def rvec(rng, cls):
    return cls(**{k: rfloat(rng) for k in cls.get_fields_and_field_types()})


def random_imu(rng, frame_id=None):
    from geometry_msgs.msg import Quaternion, Vector3
    return Imu(header=rheader(rng, frame_id), orientation=rvec(rng, Quaternion),
               orientation_covariance=rcov(rng, 9), angular_velocity=rvec(rng, Vector3),
               angular_velocity_covariance=rcov(rng, 9), linear_acceleration=rvec(rng, Vector3),
               linear_acceleration_covariance=rcov(rng, 9))


def random_twist_with_covariance(rng):
    from geometry_msgs.msg import Twist, TwistWithCovariance, Vector3
    return TwistWithCovariance(twist=Twist(linear=rvec(rng, Vector3), angular=rvec(rng, Vector3)),
                               covariance=rcov(rng, 36))


def random_odometry(rng, frame_id=None, child=None):
    from geometry_msgs.msg import Point, Pose, PoseWithCovariance, Quaternion
    pose = PoseWithCovariance(pose=Pose(position=rvec(rng, Point), orientation=rvec(rng, Quaternion)),
                              covariance=rcov(rng, 36))
    return Odometry(header=rheader(rng, frame_id), child_frame_id=rstr(rng) if child is None else child,
                    pose=pose, twist=random_twist_with_covariance(rng))


def random_twist_stamped(rng, frame_id=None):
    return TwistWithCovarianceStamped(header=rheader(rng, frame_id), twist=random_twist_with_covariance(rng))


def random_cloud(rng, frame_id=None):
    fields = [PointField(name=rstr(rng, rng.randint(1, 12)), offset=rng.randint(0, 2**32 - 1),
                         datatype=rng.randint(0, 255), count=rng.randint(0, 2**32 - 1))
              for _ in range(rng.choice([0, 1, 2, 3, 8, rng.randint(0, 12)]))]
    n = rng.choice([0, 1, 2, 3, 5, 7, 31, 6400, rng.randint(0, 10001)])
    m = PointCloud2(header=rheader(rng, frame_id), height=rng.randint(0, 2**32 - 1),
                    width=rng.randint(0, 2**32 - 1), fields=fields, is_bigendian=rng.random() < 0.5,
                    point_step=rng.randint(0, 2**32 - 1), row_step=rng.randint(0, 2**32 - 1),
                    is_dense=rng.random() < 0.5)
    m.data = rng.randbytes(n)
    return m


def random_diagnostics(rng, n_status=None, frame_id=None):
    if n_status is None:
        n_status = rng.choice([0, 1, 2, 5, rng.randint(0, 8)])
    status = [DiagnosticStatus(level=bytes([rng.randint(0, 255)]), name=rstr(rng), message=rstr(rng),
                               hardware_id=rstr(rng),
                               values=[KeyValue(key=rstr(rng), value=rstr(rng))
                                       for _ in range(rng.choice([0, 1, 2, 3, rng.randint(0, 12)]))])
              for _ in range(n_status)]
    return DiagnosticArray(header=rheader(rng, frame_id), status=status)


RANDOM = {
    PointCloud2: random_cloud,
    Imu: random_imu,
    Odometry: random_odometry,
    DiagnosticArray: random_diagnostics,
    TwistWithCovarianceStamped: random_twist_stamped,
}

# ------------------------------------------------------------------------------ tests


def test_encoders_cover_the_types_and_are_chosen_by_class():
    assert set(cdr.ENCODERS) == set(TYPES)
    for name, cls in TYPES.items():
        assert cdr.encoder_for(cls) is cdr.ENCODERS[name]
    for cls in (String, MagneticField, Header, PointField, KeyValue, DiagnosticStatus):
        assert cdr.encoder_for(cls) is None


@pytest.mark.parametrize('cls', list(TYPES.values()), ids=lambda c: c.__name__)
def test_default_constructed(cls):
    check(cls())


@pytest.mark.parametrize('cls', list(TYPES.values()), ids=lambda c: c.__name__)
def test_frame_id_lengths(cls):
    rng = random.Random(1)
    for n in range(0, 18):
        for text in ('x' * n, rstr(rng, n)):
            check(RANDOM[cls](rng, frame_id=text))
            m = cls()
            m.header.frame_id = text
            check(m)


def test_odometry_frame_and_child_lengths():
    rng = random.Random(2)
    for n in range(10):
        for k in range(10):
            check(random_odometry(rng, frame_id='f' * n, child='c' * k))
            m = Odometry()
            m.header.frame_id = 'é' * n
            m.child_frame_id = 'c' * k
            check(m)


@pytest.mark.parametrize('cls', list(TYPES.values()), ids=lambda c: c.__name__)
def test_random_messages(cls):
    rng = random.Random(100 + list(TYPES.values()).index(cls))
    for _ in range(300):
        check(RANDOM[cls](rng))


def test_special_floats():
    for v in _SPECIAL:
        m = Imu()
        m.orientation.w = v
        m.angular_velocity.y = v
        m.linear_acceleration_covariance = np.full(9, v)
        check(m)
        o = Odometry()
        o.pose.pose.position.z = v
        o.twist.covariance = np.full(36, v)
        check(o)
        t = TwistWithCovarianceStamped()
        t.twist.twist.angular.x = v
        t.twist.covariance[7] = v
        check(t)


def test_covariance_array_views():
    # rclpy reads element i of a 1-D array at data + i * stride, so strided and reversed
    # views go in logical order, as ``tobytes`` writes them. (2-D arrays of the right size
    # also pass the setter's checks, but rclpy then strides by the first axis and reads
    # past the array, so there is nothing to agree with.)
    m = Imu()
    m.orientation_covariance = np.arange(9.0)[::-1]
    m.angular_velocity_covariance = np.arange(18.0)[::2]
    m.linear_acceleration_covariance = np.arange(30.0)[3::3]
    check(m)
    o = Odometry()
    o.pose.covariance = np.arange(36.0)[::-1]
    o.twist.covariance = np.arange(72.0)[1::2]
    check(o)
    t = TwistWithCovarianceStamped()
    t.twist.covariance = np.arange(108.0)[::-3]
    check(t)


def test_point_clouds():
    rng = random.Random(3)
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate('xyzabcde')]
    for n in [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 255, 256, 257, 6399, 6400, 6401, 10001]:
        for big in (False, True):
            for nf in (0, 1, 3, 8):
                m = PointCloud2(header=rheader(rng), height=4, width=50, fields=fields[:nf],
                                is_bigendian=big, point_step=32, row_step=1600, is_dense=bool(n % 2))
                m.data = rng.randbytes(n)
                check(m)
    # field names of every length (alignment inside the fields sequence)
    for k in range(1, 14):
        m = PointCloud2(fields=[PointField(name='n' * k, offset=k, datatype=k % 9, count=k),
                                PointField(name='ü' * (k % 5 + 1), offset=1, datatype=2, count=3)])
        m.data = bytes(range(k))
        check(m)


def test_point_cloud_from_make_cloud():
    from wavebias_ros.ros.wire.pointcloud import make_cloud
    rng = np.random.default_rng(4)
    for frame in ('', 'adcp', 'adcp_link'):
        m = make_cloud(Header(frame_id=frame), {k: rng.normal(size=(4, 50)).astype(np.float32)
                                                for k in 'abcdefgh'})
        check(m)
        m = make_cloud(None, {'x': rng.normal(size=(1, 7)), 'flag': np.ones((1, 7), np.uint8)})
        check(m)


def test_diagnostics():
    rng = random.Random(5)
    for n_status in (0, 1, 2, 3, 7):
        for _ in range(30):
            check(random_diagnostics(rng, n_status))
    a = DiagnosticArray(status=[DiagnosticStatus()])
    check(a)
    values = [KeyValue(key='k' * i, value='v' * j) for i in range(6) for j in range(5)]
    a = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.ERROR, name='n', message='',
                                                 hardware_id='hw', values=values)
                                for _ in range(3)])
    check(a)


def test_processor_status_diagnostics():
    # the DiagnosticArray `wavebias process` writes once a second
    from wavebias_ros.ros.nodes.suite import make_processors
    procs = make_processors({}, offline=True)
    arr = DiagnosticArray()
    arr.header.stamp = Time(sec=12, nanosec=5)
    arr.status = [p.status(12_000_000_005) for p in procs]
    assert arr.status
    check(arr)


def test_embedded_nul_is_cut_like_rclpy():
    for text in ('a\x00b', '\x00', 'abc\x00', '\x00xyz'):
        m = Imu()
        m.header.frame_id = text
        check(m)
        o = Odometry()
        o.child_frame_id = text
        check(o)
        a = DiagnosticArray(status=[DiagnosticStatus(name=text, values=[KeyValue(key=text, value='v')])])
        check(a)
        c = PointCloud2(fields=[PointField(name=text)])
        check(c)


def test_unicode_strings():
    for text in ('é', 'ß', '日本語', '🌊', 'a🌊b', 'Ωmega/ßeta'):
        m = random_diagnostics(random.Random(6), 2, frame_id=text)
        m.status[0].values = [KeyValue(key=text, value=text * 3)]
        check(m)
        o = Odometry()
        o.header.frame_id = text
        o.child_frame_id = text * 2
        check(o)


def test_many_distinct_strings():
    # more distinct frame ids than the encoders keep cached
    rng = random.Random(7)
    for i in range(5000):
        m = Imu()
        m.header.frame_id = f'frame_{i}'
        assert cdr.serialize(m)[16:16 + len(m.header.frame_id)] == m.header.frame_id.encode()
        if i % 97 == 0:
            check(m)
            check(random_odometry(rng, frame_id=f'f{i}', child=f'c{i}'))


def test_wrong_sized_covariance_is_refused():
    # without ROS_PYTHON_CHECK_FIELDS the setters take any length; rclpy would then read
    # past a short array
    from geometry_msgs.msg import TwistWithCovariance
    m = Imu(check_fields=False)
    m.orientation_covariance = np.zeros(8)
    with pytest.raises(cdr.CdrError):
        cdr.serialize(m)
    o = Odometry()
    o.twist = TwistWithCovariance(check_fields=False)
    o.twist.covariance = np.zeros(37)
    with pytest.raises(cdr.CdrError):
        cdr.serialize(o)
    t = TwistWithCovarianceStamped()
    t.twist = TwistWithCovariance(check_fields=False)
    t.twist.covariance = np.zeros(35)
    with pytest.raises(cdr.CdrError):
        cdr.serialize(t)


def test_fallback_to_rclpy():
    for m in (String(data=''), String(data='hello'), String(data='日本')):
        assert cdr.serialize(m) == serialize_message(m)
    mf = MagneticField()
    mf.header.frame_id = 'mag'
    mf.magnetic_field.x = 1.5
    back = deserialize_message(cdr.serialize(mf), MagneticField)
    assert back == mf
    # a value rclpy accepts without checks (it wraps the integer) but struct does not
    m = Imu()
    m.header.stamp._sec = 2**40
    assert cdr.serialize(m)[:12] == serialize_message(m)[:12]
    with pytest.raises(Exception) as theirs:
        serialize_message(object())
    with pytest.raises(theirs.type):
        cdr.serialize(object())


def test_decoders_read_encoded_imu():
    rng = random.Random(8)
    for _ in range(50):
        m = random_imu(rng)
        d = cdr.decode_imu(cdr.serialize(m))
        assert d.header.frame_id == m.header.frame_id
        assert (d.header.stamp.sec, d.header.stamp.nanosec) == (m.header.stamp.sec, m.header.stamp.nanosec)
        assert np.array_equal(d.orientation_covariance, m.orientation_covariance, equal_nan=True)
        assert np.array_equal([d.linear_acceleration.x, d.orientation.w],
                              [m.linear_acceleration.x, m.orientation.w], equal_nan=True)


def test_module_does_not_import_rclpy():
    code = ('import sys; import wavebias_ros.ros.wire.cdr as c; '
            'assert "rclpy" not in sys.modules, "rclpy imported"; print(len(c.ENCODERS))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == '5'



def test_point_cloud2_decoder_reads_what_rclpy_wrote():
    from wavebias_ros.ros.wire.pointcloud import make_cloud, read_cloud
    rng = np.random.default_rng(3)
    for frame in ('', 'a', 'adcp', 'adcp_down_head'):
        for names in ('x', 'xy', 'xyzv', 'abcdefgh'):
            cols = {k: rng.normal(size=(4, 7)).astype(np.float32) for k in names}
            cols['flag'] = rng.integers(0, 2, size=(4, 7)).astype(np.uint8)
            msg = make_cloud(Header(frame_id=frame), cols)
            msg.header.stamp.sec, msg.header.stamp.nanosec = 17, 999_999_999
            fast = cdr.decode_point_cloud2(serialize_message(msg))
            assert fast.header.frame_id == frame
            assert (fast.header.stamp.sec, fast.header.stamp.nanosec) == (17, 999_999_999)
            for a in ('height', 'width', 'is_bigendian', 'point_step', 'row_step', 'is_dense'):
                assert getattr(fast, a) == getattr(msg, a), a
            assert [(f.name, f.offset, f.datatype, f.count) for f in fast.fields] == \
                [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
            assert fast.data == msg.data.tobytes()
            got, want = read_cloud(fast, required=()), read_cloud(msg, required=())
            assert got.keys() == want.keys()
            for k in got:
                np.testing.assert_array_equal(got[k], want[k])
    raw = serialize_message(make_cloud(Header(), {'x': np.zeros((2, 3), np.float32)}))
    for cut in (10, 30, len(raw) - 5, len(raw) - 1):
        with pytest.raises((ValueError, struct.error)):  # what process_bag catches
            cdr.decode_point_cloud2(raw[:cut])
