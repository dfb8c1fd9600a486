"""Rotation matrices and unit quaternions (w, x, y, z), Hamilton convention, active.

A quaternion q "ENU <- body" rotates body vectors into ENU: v_enu = R(q) v_body (REP-103).
"""
import numpy as np


def quaternion_from_matrix(R):
    """Unit quaternions (..., 4) (w, x, y, z), w >= 0, of rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    q = np.empty(R.shape[:-2] + (4,))
    # Shepperd's method, branch-free over the four candidate pivots
    cand = np.stack([1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = np.argmax(cand, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(cand, k[..., None], -1)[..., 0], 1e-300)) * 2
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    w = np.choose(k, [s / 4, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s])
    x = np.choose(k, [(r21 - r12) / s, s / 4, (r01 + r10) / s, (r02 + r20) / s])
    y = np.choose(k, [(r02 - r20) / s, (r01 + r10) / s, s / 4, (r12 + r21) / s])
    z = np.choose(k, [(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, s / 4])
    q[..., 0], q[..., 1], q[..., 2], q[..., 3] = w, x, y, z
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def matrix_from_quaternion(q):
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) (w, x, y, z); normalises q."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_from_rpy(roll, pitch, yaw):
    """R = Rz(yaw) Ry(pitch) Rx(roll) (REP-103 fixed-axis roll, pitch, yaw; radians)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def rpy_from_matrix(R):
    """(roll, pitch, yaw) (radians) of R = Rz(yaw) Ry(pitch) Rx(roll); arrays for (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return roll, pitch, yaw


def tilt_angle(R):
    """Angle (rad) between the body z axis and the vertical."""
    return np.arccos(np.clip(np.asarray(R)[..., 2, 2], -1.0, 1.0))
