"""Fast read-only decoding of the two high-rate sensor messages, for offline processing.

`wavebias process` reads tens of thousands of ``sensor_msgs/Imu`` and ``MagneticField``
records; building rclpy message objects for each costs more than the AHRS itself. These
decoders read the CDR bytes directly (little-endian XCDR1, as rmw writes them: a 4-byte
encapsulation header, then ``std_msgs/Header`` -- int32 sec, uint32 nanosec, uint32 string
length with its NUL, the characters -- then the float64 fields, 8-byte aligned relative to
the end of the encapsulation header) into light objects with the same attribute names as
the messages, for code that only reads them. Anything unexpected falls back to rclpy.
"""
import struct
from types import SimpleNamespace

import numpy as np

_HEAD = struct.Struct('<4siiI')  # encapsulation, sec, nanosec, frame_id length
_LITTLE_ENDIAN_CDR = (b'\x00\x01', )


def _header(raw):
    enc, sec, nanosec, n = _HEAD.unpack_from(raw, 0)
    if enc[:2] not in _LITTLE_ENDIAN_CDR:
        raise ValueError('not little-endian plain CDR')
    frame = raw[16:16 + n - 1].decode('utf-8') if n else ''
    pos = 16 + n
    pos = 4 + ((pos - 4 + 7) // 8) * 8  # align 8 relative to the payload start
    return SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id=frame), pos


def _vec(v):
    return SimpleNamespace(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def decode_imu(raw):
    """sensor_msgs/msg/Imu bytes -> an object with the message's attributes (read-only use)."""
    header, pos = _header(raw)
    d = np.frombuffer(raw, '<f8', count=37, offset=pos)
    q = SimpleNamespace(x=float(d[0]), y=float(d[1]), z=float(d[2]), w=float(d[3]))
    return SimpleNamespace(header=header, orientation=q, orientation_covariance=d[4:13],
                           angular_velocity=_vec(d[13:16]), angular_velocity_covariance=d[16:25],
                           linear_acceleration=_vec(d[25:28]), linear_acceleration_covariance=d[28:37])


def decode_magnetic_field(raw):
    """sensor_msgs/msg/MagneticField bytes -> an object with the message's attributes."""
    header, pos = _header(raw)
    d = np.frombuffer(raw, '<f8', count=12, offset=pos)
    return SimpleNamespace(header=header, magnetic_field=_vec(d[0:3]), magnetic_field_covariance=d[3:12])


DECODERS = {
    'sensor_msgs/msg/Imu': decode_imu,
    'sensor_msgs/msg/MagneticField': decode_magnetic_field,
}
