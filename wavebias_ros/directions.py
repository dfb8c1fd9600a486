"""Direction conventions.

Waves: the NDBC convention of the paper's footnote 3 -- degrees clockwise from true
North to the direction the waves come FROM. A wave coming from theta propagates
towards theta + 180 deg, and its horizontal wavenumber unit vector in ENU (x east,
y north) is k_hat = (-sin theta, -cos theta) (eq. 70).

Platform heading: compass heading of the body x (forward) axis, degrees clockwise
from true North. REP-103 yaw (ENU, counter-clockwise from East) is 90 deg - heading.
"""
import numpy as np


def propagation_vector(direction_from_deg):
    """ENU unit vector(s) (..., 2) towards which a wave coming from ``direction_from_deg`` travels."""
    th = np.deg2rad(np.asarray(direction_from_deg, dtype=float))
    return np.stack([-np.sin(th), -np.cos(th)], axis=-1)


def direction_from_vector(east, north):
    """NDBC direction (deg, coming from, clockwise from North, in [0, 360)) of a propagation vector."""
    east = np.asarray(east, dtype=float)
    north = np.asarray(north, dtype=float)
    towards = np.rad2deg(np.arctan2(east, north))  # clockwise from North, going towards
    return np.mod(towards + 180.0, 360.0)


def heading_to_yaw(heading_deg):
    """REP-103 yaw (rad, ENU, counter-clockwise from East) of a compass heading (deg)."""
    return np.deg2rad(90.0 - np.asarray(heading_deg, dtype=float))


def yaw_to_heading(yaw_rad):
    """Compass heading (deg clockwise from North, in [0, 360)) of a REP-103 yaw (rad)."""
    return np.mod(90.0 - np.rad2deg(np.asarray(yaw_rad, dtype=float)), 360.0)


def rotation_z(yaw_rad):
    """3x3 rotation (ENU <- body) about the vertical by ``yaw_rad`` (counter-clockwise)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
