"""ADCP processing of beam velocities: bin mapping, beam -> instrument -> earth.

Names follow the instrument manuals (Teledyne RDI "ADCP Coordinate Transformation",
Nortek Signature principles of operation): beam coordinates are radial velocities along
each beam, positive away from the transducer; instrument coordinates are the head's (here
the body frame FLU unless a mounting rotation says otherwise); earth coordinates are ENU.

- `bin_map`: map tilted beams' cells back to the nominal depths (RDI nearest / Ott 2002 linear);
- `head_geometry_from_cells`: a head's beams, angles, orientation, cell ranges, Janus
  symmetry and least-squares inverse from one ping's cell centres (`HeadGeometry`, which also
  builds the `beam_geometry.ADCPHead` the bias prediction needs);
- `beam_to_instrument`: per-cell least-squares solutions, 3-beam solutions, error velocity,
  correlation screening; `instrument_to_earth`: the rotation ENU <- head;
- `AttitudeBuffer`: timestamped quaternions (ENU <- body, ROS order x, y, z, w) interpolated
  (slerp) at a ping's own time, saying whether the time is covered, too old or not yet
  covered; `quaternion_to_matrix`, `matrix_to_quaternion`, `slerp`, `rpy_to_matrix`.

Numpy only.
"""
import bisect
from dataclasses import dataclass

import numpy as np

from .rotations import matrix_from_quaternion, matrix_from_rpy, quaternion_from_matrix

BIN_MAPPINGS = ('none', 'nearest', 'linear')


def bin_map(beams, Rs, e_body, ranges, method):
    """Map each tilted beam's cells back to the nominal vertical distances (RDI / Ott 2002).

    The cells of beam j lie on one line through the head, so their vertical distances
    scale by s_j(t) = |(R e_j)_z| / |e_j,z|; the nominal distance r_c is reached at
    along-axis range r_c / s_j(t), where the beam's profile is interpolated (or its
    nearest cell taken). Targets beyond the profile become NaN.
    """
    ez = np.einsum('tab,jb->tja', Rs, e_body)[..., 2]  # (nt, nb)
    s = np.abs(ez) / np.abs(e_body[:, 2])[None, :]
    target = ranges[None, None, :] / s[..., None]  # (nt, nb, nc) in nominal-range coordinates
    r = ranges
    if method == 'nearest':
        idx = np.clip(np.searchsorted(r, target), 1, r.size - 1) if r.size > 1 else np.zeros(target.shape, int)
        if r.size > 1:
            left = r[idx - 1]
            idx = np.where(np.abs(target - left) <= np.abs(r[idx] - target), idx - 1, idx)
        out = np.take_along_axis(beams, idx, axis=2)
        half = 0.5 * (r[1] - r[0]) if r.size > 1 else np.inf
        out = np.where((target < r[0] - half) | (target > r[-1] + half), np.nan, out)
        return out
    if r.size < 2:
        return beams
    i = np.clip(np.searchsorted(r, target) - 1, 0, r.size - 2)
    r0, r1 = r[i], r[i + 1]
    w = (target - r0) / (r1 - r0)
    b0 = np.take_along_axis(beams, i, axis=2)
    b1 = np.take_along_axis(beams, i + 1, axis=2)
    out = (1 - w) * b0 + w * b1
    return np.where((target < r[0]) | (target > r[-1]), np.nan, out)



# --------------------------------------------------------------------------- geometry

# Tolerances of the geometry recovery (float32 cell positions are good to ~1e-7 relative).
_LINE_TOL_DEG = 1.0        # cells of one beam must lie on a line through the transducer
_SYMMETRY_TOL_DEG = 0.5    # equal beam angles / equally spaced azimuths of a Janus head
_VERTICAL_TOL_DEG = 1.0    # the fifth beam lies along the axis
_RANGE_TOL = 0.02          # relative spread of the along-axis ranges of one cell across beams


@dataclass
class HeadGeometry:
    """The geometry of one ADCP head recovered from its cell centres (`head_geometry_from_cells`).

    ``beam_vectors`` (nb, 3): unit vectors in the frame of the cell positions, away from the
    transducer; ``beam_angles`` (nb,) deg from the head's axis; ``azimuths`` (nb,) deg
    counter-clockwise from x (NaN for a beam along the axis); ``beam_angle``: the mean angle
    of the slanted beams; ``orientation`` 'up' (+z) or 'down' (-z); ``ranges`` (nc,) the
    cells' distances along the axis (mean over beams, m, positive, increasing);
    ``janus``: a symmetric 3-, 4- or 5-beam head (equal slanted angles, equally spaced
    azimuths, a fifth beam along the axis), i.e. one `beam_geometry.ADCPHead` describes it
    exactly; ``azimuth_offset``: azimuth of the first slanted beam of that ADCPHead (deg,
    in [0, 360/n)); ``M`` (3, nb): the least-squares inverse of the beam matrix;
    ``slanted`` (nb,) bool; ``vertical_offsets`` (nb, nc): the z of every cell (m).
    """
    beam_vectors: np.ndarray
    beam_angles: np.ndarray
    azimuths: np.ndarray
    beam_angle: float
    orientation: str
    ranges: np.ndarray
    janus: bool
    azimuth_offset: float
    M: np.ndarray
    slanted: np.ndarray
    vertical_offsets: np.ndarray

    @property
    def n_beams(self):
        return int(self.beam_vectors.shape[0])

    @property
    def n_cells(self):
        return int(self.ranges.size)

    @property
    def axis_sign(self):
        return 1.0 if self.orientation == 'up' else -1.0

    def adcp_head(self, rotation=None):
        """The `ADCPHead` for the bias prediction, in the frame ``rotation @ (this frame)``.

        ``rotation`` (3, 3) is e.g. the mounting rotation body <- head, so the head comes out
        in the body frame (azimuths from body x) as `bias_kernels.predict` wants it. Returns
        ``(head, exact)``: ``exact`` is False when the head is not a symmetric Janus head in
        that frame (then ``head`` is the nearest symmetric one: the mean slanted beam angle,
        the mean azimuth offset, the axis of the mean beam) -- or raises ValueError when no
        such head exists (not 3, 4 or 5 beams, or no consistent up/down).
        """
        e = self.beam_vectors if rotation is None else self.beam_vectors @ np.asarray(rotation, float).T
        info = _describe_beams(e, self.slanted)
        if info['n_slanted'] not in (3, 4) or self.n_beams not in (3, 4, 5):
            raise ValueError(f'no Janus ADCPHead describes a head with {self.n_beams} beams '
                             f"({info['n_slanted']} slanted)")
        from .beam_geometry import ADCPHead
        head = ADCPHead(n_beams=self.n_beams, beam_angle=float(info['beam_angle']),
                        orientation=info['orientation'], ranges=self.ranges.copy(),
                        azimuth_offset=float(info['azimuth_offset']))
        return head, bool(info['janus'])


def _describe_beams(e, slanted=None):
    """Angles, azimuths, orientation and Janus symmetry of unit beam vectors e (nb, 3).

    ``slanted`` (nb,) bool: which beams are the slanted ones (default: those more than
    `_VERTICAL_TOL_DEG` from the z axis), e.g. as classified in the head's own frame."""
    nb = e.shape[0]
    axial = np.abs(e[:, 2])
    angles = np.rad2deg(np.arccos(np.clip(axial, 0.0, 1.0)))
    if slanted is None:
        slanted = angles >= _VERTICAL_TOL_DEG
    slanted = np.asarray(slanted, bool)
    vertical = ~slanted
    az = np.where(slanted, np.mod(np.rad2deg(np.arctan2(e[:, 1], e[:, 0])), 360.0), np.nan)
    signs = np.sign(e[:, 2])
    if np.any(signs == 0):
        raise ValueError('a beam is horizontal (perpendicular to the head axis z): '
                         'the cells have no along-axis range')
    if not (np.all(signs > 0) or np.all(signs < 0)):
        raise ValueError('the beams point both up and down: not one head '
                         '(give each head its own frame and ping messages)')
    orientation = 'up' if signs[0] > 0 else 'down'
    ns = int(slanted.sum())
    beam_angle = float(angles[slanted].mean()) if ns else 0.0
    janus = False
    offset = 0.0
    if ns in (3, 4):
        step = 360.0 / ns
        # circular mean of the azimuths modulo the spacing
        ph = np.deg2rad(az[slanted] * ns)
        offset = float(np.mod(np.rad2deg(np.arctan2(np.sin(ph).mean(), np.cos(ph).mean())) / ns, step))
        rel = np.sort(np.mod(az[slanted] - offset + step / 2, 360.0)) - step / 2
        expected = np.arange(ns) * step
        spacing_ok = np.all(np.abs(rel - expected) < _SYMMETRY_TOL_DEG)
        angle_ok = np.all(np.abs(angles[slanted] - beam_angle) < _SYMMETRY_TOL_DEG)
        count_ok = (nb == ns) or (nb == 5 and ns == 4 and vertical.sum() == 1)
        vertical_ok = np.all(angles[vertical] < _VERTICAL_TOL_DEG)
        janus = bool(spacing_ok and angle_ok and count_ok and vertical_ok)
        if offset > step - 1e-6:
            offset = 0.0
    return dict(angles=angles, azimuths=az, slanted=slanted, orientation=orientation,
                beam_angle=beam_angle, azimuth_offset=offset, janus=janus, n_slanted=ns)


def head_geometry_from_cells(x, y, z):
    """Recover a head's geometry from one ping's cell centres (head frame, m).

    ``x``, ``y``, ``z``: arrays (n_beams, n_cells), the cell centres of every beam, as the
    ``adcp/pings`` interface carries them. Every beam's cells must lie on one line through
    the transducer (the origin), all on the same side of the head (up or down), at the same
    along-axis distances for every beam (within 2%; their mean is the cell's range) and
    increasing along the beam. Returns a
    `HeadGeometry`; raises ValueError saying what is degenerate (fewer than 3 beams, beams
    that do not span 3D, NaN or zero positions, crooked or mixed-up beams, ...).
    """
    p = np.stack([np.asarray(x, float), np.asarray(y, float), np.asarray(z, float)], axis=-1)
    if p.ndim != 3:
        raise ValueError(f'cell positions must be (n_beams, n_cells) arrays, not shape {p.shape[:-1]}')
    nb, nc = p.shape[:2]
    if nb < 3:
        raise ValueError(f'{nb} beam(s): an ADCP head needs at least 3 beams for a velocity vector')
    if nc < 1:
        raise ValueError('the ping has no cells')
    if not np.all(np.isfinite(p)):
        raise ValueError('cell positions contain NaN or inf')
    dist = np.linalg.norm(p, axis=-1)
    if np.any(dist <= 0):
        raise ValueError('a cell centre lies at the transducer (zero distance)')
    u = p / dist[..., None]
    e = u.mean(axis=1)
    e /= np.linalg.norm(e, axis=1)[:, None]
    crooked = np.rad2deg(np.arccos(np.clip(np.einsum('jcm,jm->jc', u, e), -1.0, 1.0)))
    if np.any(crooked > _LINE_TOL_DEG):
        j = int(np.argmax(crooked.max(axis=1)))
        raise ValueError(f'the cells of beam {j} do not lie on a line through the transducer '
                         f'(off by up to {crooked[j].max():.2f} deg)')
    info = _describe_beams(e)
    if np.linalg.matrix_rank(e, tol=1e-6) < 3:
        raise ValueError('the beam vectors do not span three dimensions (coplanar beams)')
    axial = np.abs(p[..., 2])  # along-axis range of every cell
    ranges = axial.mean(axis=0)
    if np.any(np.abs(axial - ranges[None]) > _RANGE_TOL * np.maximum(ranges[None], 1e-9) + 1e-4):
        raise ValueError('the beams have their cells at different along-axis ranges '
                         '(expected one range per cell for every beam)')
    if nc > 1 and np.any(np.diff(ranges) <= 0):
        raise ValueError('cell ranges must increase along the beams')
    M = np.linalg.pinv(e)
    return HeadGeometry(beam_vectors=e, beam_angles=info['angles'], azimuths=info['azimuths'],
                        beam_angle=info['beam_angle'], orientation=info['orientation'],
                        ranges=ranges, janus=info['janus'], azimuth_offset=info['azimuth_offset'],
                        M=M, slanted=info['slanted'], vertical_offsets=p[..., 2].copy())


# --------------------------------------------------------------------------- beam -> instrument

def _janus_error_weights(e):
    """Weights w (nb,) with error velocity = w . b for a symmetric 4- or 5-beam head, or None.

    The RDI / Nortek definition: the difference of the two beam pairs' vertical estimates,
    (b_a1 + b_a2 - b_b1 - b_b2) / (2 sqrt(2) sin beta), pairs a and b being the opposite
    slanted beams (pair a holds the first slanted beam). It is zero for any uniform flow.
    """
    try:
        info = _describe_beams(e)
    except ValueError:
        return None
    if not info['janus'] or info['n_slanted'] != 4:
        return None
    idx = np.flatnonzero(info['slanted'])
    az = info['azimuths'][idx]
    w = np.zeros(e.shape[0])
    first = az[0]
    sb = np.sin(np.deg2rad(info['beam_angle']))
    for j, a in zip(idx, az):
        d = np.mod(a - first + 45.0, 180.0) - 45.0  # 0 for pair a, 90 for pair b
        w[j] = 1.0 if abs(d) < 45.0 else -1.0
    return w / (2.0 * np.sqrt(2.0) * sb)


def beam_to_instrument(b, e, correlation=None, correlation_threshold=None, max_invalid_beams=1):
    """Beam velocities -> velocity vectors in the head's frame, per cell.

    ``b`` (nb, nc) radial velocities (m/s, positive away from the transducer, NaN where
    invalid); ``e`` (nb, 3) the beam unit vectors (away from the transducer).
    ``correlation`` (nb, nc) and ``correlation_threshold``: beams with a correlation below
    the threshold are invalid (the threshold is in the correlation's own units, e.g. 64
    counts for RDI). With every beam valid the solution is the least-squares inverse of the
    beam matrix (for a symmetric Janus head eqs. 36; a 5-beam head combines its four slanted
    beams and the vertical one). When up to ``max_invalid_beams`` beams are invalid in a cell
    the remaining ones are solved by least squares as long as they still span 3D (a 4-beam
    head's 3-beam solution); with more invalid beams, or rank < 3, the cell is invalid.

    Error velocity (m/s): for a symmetric 4- or 5-beam head the RDI definition (the
    difference between the two beam pairs' estimates, `_janus_error_weights`), NaN when a
    slanted beam is missing; for other heads with redundant beams, the rms least-squares
    residual per redundant beam (unsigned); NaN when there is no redundancy (3 beams).

    Returns ``(velocity (nc, 3), error (nc,), valid (nc,) bool)``; invalid cells are NaN.
    """
    b = np.array(b, dtype=float, copy=True)
    e = np.asarray(e, dtype=float)
    if b.ndim != 2 or e.ndim != 2 or e.shape[1] != 3 or b.shape[0] != e.shape[0]:
        raise ValueError(f'need b (n_beams, n_cells) and e (n_beams, 3), got {b.shape} and {e.shape}')
    nb, nc = b.shape
    if nb > 62:
        raise ValueError(f'{nb} beams: at most 62 are supported')
    if correlation is not None and correlation_threshold is not None and correlation_threshold > 0:
        corr = np.asarray(correlation, dtype=float)
        if corr.shape != b.shape:
            raise ValueError(f'correlation has shape {corr.shape}, velocities {b.shape}')
        b[~(corr >= correlation_threshold)] = np.nan
    ok = np.isfinite(b)
    vel = np.full((nc, 3), np.nan)
    err = np.full(nc, np.nan)
    valid = np.zeros(nc, bool)
    solver = _solver_for(e)
    w_err = solver.w_err
    # one solve per distinct pattern of valid beams (usually one or a handful per ping):
    # the pattern of a cell is the integer whose bit j says beam j is valid
    codes = (1 << np.arange(nb, dtype=np.int64)) @ ok
    full = (1 << nb) - 1
    if np.all(codes == full):
        groups = [(full, slice(None))]
    else:
        uniq, inverse = np.unique(codes, return_inverse=True)
        groups = [(int(u), np.flatnonzero(inverse == i)) for i, u in enumerate(uniq)]
    for code, cols in groups:
        use, M = solver.inverse(code, max_invalid_beams)
        if M is None:
            continue
        n_use = int(use.sum())
        bb = b[use][:, cols]  # (n_use, ncols)
        v = M @ bb  # (3, ncols)
        vel[cols] = v.T
        valid[cols] = True
        if n_use == nb and w_err is not None:
            err[cols] = w_err @ b[:, cols]
        elif w_err is not None and np.all(use[w_err != 0]):
            err[cols] = w_err @ np.where(ok[:, cols], b[:, cols], 0.0)  # only the vertical beam missing
        elif w_err is None and n_use > 3:
            res = bb - e[use] @ v
            err[cols] = np.sqrt((res ** 2).sum(0) / (n_use - 3))
    return vel, err, valid


class _BeamSolver:
    """What `beam_to_instrument` needs of one head's beam vectors, computed once: the
    error-velocity weights and, per pattern of valid beams, the least-squares inverse
    (None where the valid beams are too few or do not span 3D)."""

    def __init__(self, e):
        self.e = e
        self.w_err = _janus_error_weights(e)
        self._inverses = {}

    def inverse(self, code, max_invalid_beams):
        key = (code, max_invalid_beams)
        hit = self._inverses.get(key)
        if hit is None:
            nb = self.e.shape[0]
            use = np.array([(code >> j) & 1 for j in range(nb)], bool)
            n_use = int(use.sum())
            M = None
            if nb - n_use <= max_invalid_beams and n_use >= 3:
                ee = self.e[use]
                if np.linalg.matrix_rank(ee, tol=1e-6) >= 3:
                    M = np.linalg.pinv(ee)
            hit = self._inverses[key] = (use, M)
        return hit


_SOLVERS = {}


def _solver_for(e):
    key = (e.shape, e.tobytes())
    solver = _SOLVERS.get(key)
    if solver is None:
        if len(_SOLVERS) >= 64:
            _SOLVERS.pop(next(iter(_SOLVERS)))
        solver = _SOLVERS[key] = _BeamSolver(e.copy())
    return solver


def instrument_to_earth(v, R):
    """Rotate velocities ``v`` (..., 3) from the head frame to ENU with ``R`` (3, 3) = ENU <- head
    (the attitude ENU <- body times the mounting rotation body <- head)."""
    v = np.asarray(v, dtype=float)
    return v @ np.asarray(R, dtype=float).T


# --------------------------------------------------------------------------- attitude

def quaternion_to_matrix(q):
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in ROS order (x, y, z, w)."""
    q = np.asarray(q, dtype=float)
    return matrix_from_quaternion(q[..., [3, 0, 1, 2]])


def matrix_to_quaternion(R):
    """Unit quaternions (..., 4) in ROS order (x, y, z, w), w >= 0, of rotation matrices (..., 3, 3)."""
    return quaternion_from_matrix(R)[..., [1, 2, 3, 0]]


rpy_to_matrix = matrix_from_rpy  # R = Rz(yaw) Ry(pitch) Rx(roll), REP-103 (rotations.matrix_from_rpy)


def slerp(q0, q1, f):
    """Spherical linear interpolation between unit quaternions (x, y, z, w) at fraction f in [0, 1]
    (f > 1 extrapolates along the same arc)."""
    q0 = np.asarray(q0, float) / np.linalg.norm(q0)
    q1 = np.asarray(q1, float) / np.linalg.norm(q1)
    d = float(q0 @ q1)
    if d < 0.0:  # the shorter arc
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + f * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(min(d, 1.0))
    s = np.sin(th)
    return (np.sin((1.0 - f) * th) * q0 + np.sin(f * th) * q1) / s


COVERED, NOT_YET, TOO_OLD, GAP, EMPTY = 'covered', 'not_yet', 'too_old', 'gap', 'empty'


@dataclass
class AttitudeSample:
    """The attitude at a requested time: ``status`` one of COVERED (interpolated between two
    samples no further apart than the buffer's ``max_gap_s``, or extrapolated at most
    ``max_extrapolation_s`` past the newest along the last interval), NOT_YET (later than the newest
    sample: wait for newer data), TOO_OLD (earlier than the oldest kept sample), GAP (between
    two samples further apart than ``max_gap_s``), EMPTY; ``quaternion`` (x, y, z, w) and ``rotation`` (3, 3)
    ENU <- body -- interpolated when covered, else the nearest sample (None when empty);
    ``offset_s``: time from the requested time to the nearest sample used (0 when covered)."""
    status: str
    quaternion: object = None
    rotation: object = None
    offset_s: float = 0.0


class AttitudeBuffer:
    """Timestamped attitude quaternions (ENU <- body), interpolated (slerp) at a ping's own time.

    Times are integer nanoseconds (header stamps). Samples may arrive slightly out of order;
    they are kept sorted, a repeated stamp replaces the earlier sample. Samples older than
    ``keep_s`` before the newest are forgotten (by stamp, not by the wall clock, so offline
    runs are deterministic). ``max_gap_s``: the widest interval interpolated across.
    """

    def __init__(self, keep_s=30.0, max_gap_s=1.0, max_extrapolation_s=0.0):
        self.keep_ns = int(keep_s * 1e9)
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.max_extrapolation_ns = int(max_extrapolation_s * 1e9)
        self._t = []
        self._q = []

    def __len__(self):
        return len(self._t)

    @property
    def newest_ns(self):
        return self._t[-1] if self._t else None

    @property
    def oldest_ns(self):
        return self._t[0] if self._t else None

    def add(self, t_ns, q):
        """Store quaternion ``q`` (x, y, z, w) at stamp ``t_ns``; raises ValueError if not finite/zero."""
        q = np.asarray(q, dtype=float).reshape(4)
        n = np.linalg.norm(q)
        if not np.isfinite(n) or n < 1e-6:
            raise ValueError('attitude quaternion is zero or not finite')
        q = q / n
        t_ns = int(t_ns)
        i = bisect.bisect_left(self._t, t_ns)
        if i < len(self._t) and self._t[i] == t_ns:
            self._q[i] = q
        else:
            self._t.insert(i, t_ns)
            self._q.insert(i, q)
        cut = bisect.bisect_left(self._t, self._t[-1] - self.keep_ns)
        if cut > 0:
            del self._t[:cut]
            del self._q[:cut]

    def nearest(self, t_ns):
        """(quaternion, offset_s) of the sample nearest to ``t_ns``; (None, inf) when empty."""
        if not self._t:
            return None, float('inf')
        i = bisect.bisect_left(self._t, int(t_ns))
        cands = [j for j in (i - 1, i) if 0 <= j < len(self._t)]
        j = min(cands, key=lambda j: abs(self._t[j] - t_ns))
        return self._q[j], (self._t[j] - int(t_ns)) * 1e-9

    def lookup(self, t_ns):
        """The `AttitudeSample` at ``t_ns`` (see its status values)."""
        t_ns = int(t_ns)
        if not self._t:
            return AttitudeSample(EMPTY)
        q_near, off = self.nearest(t_ns)
        if t_ns > self._t[-1]:
            # a little past the newest sample: continue along the last arc (the rotation rate of
            # the last interval held for at most max_extrapolation_s) rather than wait for data
            if (len(self._t) >= 2 and t_ns - self._t[-1] <= self.max_extrapolation_ns
                    and self._t[-1] - self._t[-2] <= self.max_gap_ns):
                t0, t1 = self._t[-2], self._t[-1]
                q = slerp(self._q[-2], self._q[-1], (t_ns - t0) / (t1 - t0))
                return AttitudeSample(COVERED, q, quaternion_to_matrix(q), (t1 - t_ns) * 1e-9)
            return AttitudeSample(NOT_YET, q_near, quaternion_to_matrix(q_near), off)
        if t_ns < self._t[0]:
            return AttitudeSample(TOO_OLD, q_near, quaternion_to_matrix(q_near), off)
        i = bisect.bisect_left(self._t, t_ns)
        if self._t[i] == t_ns:
            q = self._q[i]
        else:
            t0, t1 = self._t[i - 1], self._t[i]
            if t1 - t0 > self.max_gap_ns:
                return AttitudeSample(GAP, q_near, quaternion_to_matrix(q_near), off)
            q = slerp(self._q[i - 1], self._q[i], (t_ns - t0) / (t1 - t0))
        return AttitudeSample(COVERED, q, quaternion_to_matrix(q), 0.0)
