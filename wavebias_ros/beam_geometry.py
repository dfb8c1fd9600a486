"""ADCP beam geometry: Janus heads of 3, 4 or 5 beams, up- or downward, in the body frame.

Body frame: REP-103 FLU (x forward, y left, z up). A head looks ``up`` (+z) or ``down``
(-z). Slanted beam j leaves the transducer at ``beam_angle`` beta from the head's axis,
at azimuth alpha_j counter-clockwise from body x (4 beams: 0, 90, 180, 270 deg; 3
beams: 0, 120, 240 deg; plus ``azimuth_offset``); a 5-beam head adds a beam along the
axis. Beam unit vectors point away from the transducer, so radial velocities are
positive away from it, as the `adcp/pings` interface has them.

Cells are given by their range r along the head's axis (m, positive); the cell of beam
j lies at slant range r / cos(beta_j), i.e. at the offset r e_j / |e_j . z| from the
head, at height z0 +/- r.
"""
import math
from dataclasses import dataclass

import numpy as np


@dataclass
class ADCPHead:
    """A Janus ADCP head: ``n_beams`` in (3, 4, 5), ``beam_angle`` (deg), ``orientation`` 'up'/'down',
    ``ranges`` the cell centres' distances along the axis from the head (m, positive)."""
    n_beams: int = 4
    beam_angle: float = 20.0
    orientation: str = 'down'
    ranges: tuple = (1.0,)
    azimuth_offset: float = 0.0

    def __post_init__(self):
        if self.n_beams not in (3, 4, 5):
            raise ValueError(f'n_beams must be 3, 4 or 5, not {self.n_beams}')
        if not 0.0 < self.beam_angle < 90.0:
            raise ValueError(f'beam_angle must lie in (0, 90) deg, not {self.beam_angle}')
        if self.orientation not in ('up', 'down'):
            raise ValueError(f"orientation must be 'up' or 'down', not {self.orientation!r}")
        self.ranges = np.atleast_1d(np.asarray(self.ranges, dtype=float))
        if self.ranges.size == 0 or np.any(self.ranges <= 0) or not np.all(np.isfinite(self.ranges)):
            raise ValueError('cell ranges must be positive distances along the axis from the head')

    @property
    def axis_sign(self):
        """+1 for an upward-looking head, -1 for a downward-looking one."""
        return 1.0 if self.orientation == 'up' else -1.0

    @property
    def signed_ranges(self):
        """r = z1 - z0 (m): positive above the head (upward), negative below (downward)."""
        return self.axis_sign * self.ranges

    @property
    def azimuths(self):
        """Azimuths of the slanted beams (deg, counter-clockwise from body x)."""
        n = 3 if self.n_beams == 3 else 4
        return self.azimuth_offset + np.arange(n) * 360.0 / n

    @property
    def beam_vectors(self):
        """Unit vectors (n_beams, 3) of the beams in the body frame, away from the transducer."""
        b = np.deg2rad(self.beam_angle)
        az = np.deg2rad(self.azimuths)
        e = np.stack([np.sin(b) * np.cos(az), np.sin(b) * np.sin(az),
                      np.full(az.shape, self.axis_sign * np.cos(b))], axis=1)
        if self.n_beams == 5:
            e = np.vstack([e, [0.0, 0.0, self.axis_sign]])
        return e

    @property
    def beam_to_instrument(self):
        """The (3, n_beams) least-squares inverse M of the beam matrix: v_instrument = M b.

        For a symmetric 4-beam head this is the standard Janus solution,
        u = (b1 - b3)/(2 sin beta) etc. (eq. 36).
        """
        return np.linalg.pinv(self.beam_vectors)

    def cell_offsets(self):
        """Offsets (n_beams, n_cells, 3) of the cell centres from the head, body frame (m)."""
        e = self.beam_vectors
        slant = self.ranges[None, :] / np.abs(e[:, 2])[:, None]
        return slant[..., None] * e[:, None, :]

    def slant_ranges(self):
        """Distance (n_beams, n_cells) along each beam from the head to each cell centre (m)."""
        e = self.beam_vectors
        return self.ranges[None, :] / np.abs(e[:, 2])[:, None]


def rotation_from_tilt(tilt_xy):
    """Rotation matrices (..., 3, 3) that turn z_hat into the unit vector along (tx, ty, 1).

    ``tilt_xy`` (..., 2) is the horizontal projection of the platform axis per unit
    vertical (eq. 22: V = gamma ak e^{kz0} cos(phi) + i). The rotation is about
    z_hat x tilt by atan |tilt|, exact (Rodrigues), with no yaw.
    """
    t = np.asarray(tilt_xy, dtype=float)
    tx, ty = t[..., 0], t[..., 1]
    n = np.sqrt(tx * tx + ty * ty)
    ang = np.arctan(n)
    c, s = np.cos(ang), np.sin(ang)
    with np.errstate(invalid='ignore', divide='ignore'):
        ux = np.where(n > 0, -ty / np.where(n > 0, n, 1.0), 1.0)  # axis = z x t / |t|
        uy = np.where(n > 0, tx / np.where(n > 0, n, 1.0), 0.0)
    C = 1.0 - c
    R = np.empty(t.shape[:-1] + (3, 3))
    R[..., 0, 0] = c + ux * ux * C
    R[..., 0, 1] = ux * uy * C
    R[..., 0, 2] = uy * s
    R[..., 1, 0] = ux * uy * C
    R[..., 1, 1] = c + uy * uy * C
    R[..., 1, 2] = -ux * s
    R[..., 2, 0] = -uy * s
    R[..., 2, 1] = ux * s
    R[..., 2, 2] = c
    return R


def rotation_from_one_tilt(tx, ty):
    """`rotation_from_tilt` of one tilt (tx, ty), with scalar math (per ping: the correction
    node's low-passed tilt); the same matrix to rounding (cos(atan n) as 1 / sqrt(1 + n^2)).

    Examples
    --------
    >>> import numpy as np
    >>> bool(np.allclose(rotation_from_one_tilt(0.1, -0.2), rotation_from_tilt(np.array([0.1, -0.2])), atol=1e-15))
    True
    """
    n = math.hypot(tx, ty)
    if n == 0.0:
        return np.eye(3)
    c = 1.0 / math.sqrt(1.0 + n * n)  # cos(atan n)
    s = n * c
    ux, uy = -ty / n, tx / n
    C = 1.0 - c
    return np.array([[c + ux * ux * C, ux * uy * C, uy * s],
                     [ux * uy * C, c + uy * uy * C, -ux * s],
                     [-uy * s, ux * s, c]])
