"""The semi-analytical model of section 2.2, in 3D.

The platform's trajectory and tilt are analytic (or integrated, for propelled
platforms near the singularity of eq. 62), the velocity field is sampled exactly at the
moving sampling volumes of every beam and cell (no linearisation of eq. 6 unless
asked), and the "post-processing" is what an ADCP does: beam velocities relative to the
transducer, the head's own beam-to-instrument inverse, optional bin mapping, optional
rotation to earth coordinates with the true attitude, optional referencing with the
platform's own velocity, and time averaging.

Frames: ENU (x east, y north, z up from the mean sea surface); body FLU; the head's
beams as in `wavebias_ros.beam_geometry`.
"""
from dataclasses import dataclass

import numpy as np

from .beam_geometry import ADCPHead, rotation_from_tilt
from .bias_kernels import tilt_amplitude
from .directions import rotation_z
from .platform import Platform, encounter_factor
from .wave_kinematics import WaveField, depth_profiles

OUTPUT_FRAMES = ('earth', 'uncorrected', 'instrument')
_TWO_PI = 2.0 * np.pi
_ROUND = 1.5 * 2.0 ** 52  # adding and subtracting it rounds a double to an integer
BIN_MAPPINGS = ('none', 'nearest', 'linear')


@dataclass
class ModelResult:
    """What the model returns.

    z: nominal cell heights (nc,); time: (nt,); velocity: (nt, nc, 3) the processed
    velocity in ``frame``; mean: (nc, 3) its time average (NaN-aware);
    platform_position, platform_velocity: (nt, 3) ENU; attitude: (nt, 3, 3) ENU <- body.
    """
    z: np.ndarray
    time: np.ndarray
    velocity: np.ndarray
    frame: str
    reference: str
    platform_position: np.ndarray
    platform_velocity: np.ndarray
    attitude: np.ndarray

    @property
    def mean(self):
        return np.nanmean(self.velocity, axis=0)

    def weighted_mean(self, window='hann'):
        """Time average with a taper (reduces end effects of records of non-integer cycles)."""
        n = self.time.size
        w = np.hanning(n + 2)[1:-1] if window == 'hann' else np.ones(n)
        ok = np.isfinite(self.velocity)
        ww = w[:, None, None] * ok
        return (np.where(ok, self.velocity, 0.0) * ww).sum(0) / ww.sum(0)


class _Components:
    """Per-component constants of the field for a given platform."""

    def __init__(self, field, platform, trig='single'):
        if trig not in ('single', 'double'):
            raise ValueError(f"trig must be 'single' or 'double', not {trig!r}")
        self.trig = trig
        self.a, self.om, self.k, self.kh = field.amplitude, field.omega, field.k, field.k_hat
        self.psi = field.phase
        self.H = field.depth
        self.kvec = self.k[:, None] * self.kh  # (n, 2)
        self.q = None if self.H is None else np.exp(-2.0 * self.k * self.H)
        self.weights = np.stack([self.a * self.om * self.kh[:, 0], self.a * self.om * self.kh[:, 1],
                                 self.a * self.om], axis=1).astype(complex)  # (n, 3)
        self.wh = np.ascontiguousarray(self.weights[:, :2].real)  # a omega k_hat (n, 2)
        self.wv = np.ascontiguousarray(self.weights[:, 2].real)  # a omega (n,)

    def field_at(self, xy, z, t):
        """Exact velocity (..., 3) at horizontal positions xy (..., 2), heights z (...), times t (...)."""
        shape = np.broadcast_shapes(np.shape(z), np.shape(t), np.shape(xy)[:-1])
        xy = np.broadcast_to(xy, shape + (2,))
        u, v, w = self.velocity(xy[..., 0].ravel(), xy[..., 1].ravel(),
                                np.broadcast_to(z, shape).ravel(), np.broadcast_to(t, shape).ravel())
        return np.stack([u, v, w], axis=-1).reshape(shape + (3,))

    def velocity(self, x, y, z, t):
        """Exact velocity components (u, v, w), each (N,), at points x, y, z (m) and times t (s), all (N,).

        Phases are kept in double precision and reduced to [-pi, pi] before the sines,
        which are then taken in single precision (vectorised, ~20x faster; the error,
        ~1e-7 of the orbital velocity, is far below any bias of interest) unless
        ``trig='double'``. Arrays are laid out (component, point) so every operation
        runs over long contiguous rows.
        """
        theta = self.kvec[:, 0:1] * x
        theta += self.kvec[:, 1:2] * y
        theta -= self.om[:, None] * t
        theta += self.psi[:, None]
        r = theta * (1.0 / _TWO_PI)
        r += _ROUND
        r -= _ROUND  # r = rint(theta / 2 pi), exactly, for |r| < 2^51
        r *= _TWO_PI
        theta -= r
        if self.trig == 'single':
            theta = theta.astype(np.float32)
        s, c = np.sin(theta), np.cos(theta)
        e = np.exp(self.k[:, None] * z)
        if self.q is None:
            fc = fs = e
        else:
            qq = self.q[:, None]
            rr = qq / e
            fc = (e + rr) / (1.0 - qq)
            fs = (e - rr) / (1.0 - qq)
        h = fc * s
        return self.wh[:, 0] @ h, self.wh[:, 1] @ h, -(self.wv @ (fs * c))

    def field_and_gradient_at(self, xy, z, t):
        """Velocity (..., 3) and gradient (..., 3[l], 3[m]) = d u_m / d x_l at the given points."""
        theta = xy @ self.kvec.T - t[..., None] * self.om + self.psi
        E = np.exp(self.k * z[..., None] + 1j * theta)
        if self.q is None:
            S = C = E  # sinh(A + i theta)/sinh kH and cosh(A + i theta)/sinh kH, deep limit
        else:
            S = (E - self.q / E) / (1.0 - self.q)
            C = (E + self.q / E) / (1.0 - self.q)
        # u_h = a w Im(S) k_hat, w = -a w Re(S); d/dx_h S = i k k_hat S; d/dz S = k C
        V = S @ self.weights
        vel = np.stack([V[..., 0].imag, V[..., 1].imag, -V[..., 2].real], axis=-1)
        grad = np.empty(vel.shape[:-1] + (3, 3))
        for l in range(2):
            G = (1j * S * self.kvec[:, l]) @ self.weights
            grad[..., l, :] = np.stack([G[..., 0].imag, G[..., 1].imag, -G[..., 2].real], axis=-1)
        G = (C * self.k) @ self.weights
        grad[..., 2, :] = np.stack([G[..., 0].imag, G[..., 1].imag, -G[..., 2].real], axis=-1)
        return vel, grad


def _chunks(n, per_step, budget=2_000_000):
    step = max(1, int(budget // max(per_step, 1)))
    for i in range(0, n, step):
        yield slice(i, min(n, i + step))


def platform_motion(field, platform, time, trajectory='analytic', trig='single'):
    """Platform kinematics: position (nt, 3), velocity (nt, 3), tilt (nt, 2), attitude (nt, 3, 3).

    ``analytic``: the first-order trajectory of eqs. (3) / (61) (horizontal excursion x
    gamma_p, vertical kept when isobaric); ``integrated``: the horizontal position is
    integrated (RK4) through the exact field, dx/dt = u_p + u(x, z, t), with the height on
    the isobaric surface through z0 (eqs. 57-60 without linearisation), or, when not
    isobaric, the height integrated too. The platform's velocity is always its
    through-the-water velocity plus the exact fluid velocity where it is.
    """
    t = np.asarray(time, dtype=float)
    c = _Components(field, platform, trig)
    nt = t.size
    if platform.motion == 'fixed':
        pos = np.zeros((nt, 3))
        pos[:, 2] = platform.z0
        R = np.broadcast_to(rotation_z(platform.yaw), (nt, 3, 3)).copy()
        return pos, np.zeros((nt, 3)), np.zeros((nt, 2)), R
    up = platform.propulsion_vector
    gp, up_k = encounter_factor(c.om, c.k, c.kh, up)
    fc0, fs0, fp0 = depth_profiles(c.k, platform.z0, c.H)
    gz = np.ones_like(gp) if platform.isobaric else gp
    tau_hat = tilt_amplitude(field, platform, gp, fs0, fp0)
    wp_hat = up_k * c.a * c.k * fs0 if platform.isobaric else np.zeros_like(c.a)

    if trajectory == 'analytic':
        xy_nom = t[:, None] * up[None, :]
        phi = xy_nom @ c.kvec.T - t[:, None] * c.om + c.psi  # (nt, n)
        cp, sp = np.cos(phi), np.sin(phi)
        pos = np.empty((nt, 3))
        pos[:, :2] = xy_nom + (cp * (c.a * gp * fc0)) @ c.kh
        pos[:, 2] = platform.z0 + sp @ (c.a * gz * fs0)
    elif trajectory == 'integrated':
        pos, phi = _integrate_trajectory(c, platform, t, up, fs0, gz)
    else:
        raise ValueError(f"trajectory must be 'analytic' or 'integrated', not {trajectory!r}")
    # tilt: tau(t) = Re[tau_hat e^{i phi}] k_hat (eq. 22)
    tilt = (np.real(np.exp(1j * phi) * tau_hat)) @ c.kh  # (nt, 2)
    R = rotation_from_tilt(tilt) @ rotation_z(platform.yaw)
    vel = c.field_at(pos[:, :2], pos[:, 2], t)
    vel[:, :2] += up
    vel[:, 2] += np.cos(phi) @ wp_hat
    return pos, vel, tilt, R


def _integrate_trajectory(c, platform, t, up, fs0, gz):
    """RK4 through the exact field; returns positions (nt, 3) and phases (nt, n)."""
    z0 = platform.z0

    def height(xy, tt):
        phi = xy @ c.kvec.T - tt * c.om + c.psi
        return z0 + np.sin(phi) @ (c.a * fs0), phi

    nt = t.size
    pos = np.empty((nt, 3))
    phis = np.empty((nt, c.a.size))
    xy = np.zeros(2)
    zz = z0
    for i in range(nt):
        if platform.isobaric:
            zz, phis[i] = height(xy, t[i])
        else:
            phis[i] = xy @ c.kvec.T - t[i] * c.om + c.psi
        pos[i, :2], pos[i, 2] = xy, zz
        if i == nt - 1:
            break
        dt = t[i + 1] - t[i]

        def rhs(p, tt):
            x2 = p[:2]
            zq = height(x2, tt)[0] if platform.isobaric else p[2]
            v = c.field_at(x2[None], np.array([zq]), np.array([tt]))[0]
            out = np.array([up[0] + v[0], up[1] + v[1], 0.0 if platform.isobaric else v[2]])
            return out

        p = np.array([xy[0], xy[1], zz])
        k1 = rhs(p, t[i])
        k2 = rhs(p + 0.5 * dt * k1, t[i] + 0.5 * dt)
        k3 = rhs(p + 0.5 * dt * k2, t[i] + 0.5 * dt)
        k4 = rhs(p + dt * k3, t[i] + dt)
        p = p + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        xy, zz = p[:2], p[2]
    return pos, phis


def simulate(field, platform, head, time, vector=False, sweep=True, rotation=True,
             frame='uncorrected', reference='relative', bin_mapping='none',
             linearised=False, trajectory='analytic', trig='single'):
    """Run the model and return a `ModelResult`.

    field: `WaveField`; platform: `Platform`; head: `ADCPHead` (its ranges are the cells);
    time: sample times (s). vector: ideal vector sampler on the axis instead of the
    beams. sweep / rotation: the paper's switches -- the sampling volumes move with the
    tilt / the beams (or the vector sampler's axes) rotate with it. frame: 'earth'
    (rotated with the true attitude: attitude-corrected), 'uncorrected' (rotated with the
    nominal heading only, the tilt ignored), 'instrument' (body frame). reference:
    'relative' (as the ADCP measures) or 'absolute' (the platform's true velocity added).
    bin_mapping: 'none', 'nearest' (RDI style) or 'linear' (Ott 2002). linearised: sample
    the field with the linear expansion of eq. (6) about the nominal sampling volume.
    trig: 'single' (fast, see `_Components.field_at`) or 'double' precision sines.
    """
    if frame not in OUTPUT_FRAMES:
        raise ValueError(f'frame must be one of {OUTPUT_FRAMES}, not {frame!r}')
    if reference not in ('relative', 'absolute'):
        raise ValueError(f"reference must be 'relative' or 'absolute', not {reference!r}")
    if bin_mapping not in BIN_MAPPINGS:
        raise ValueError(f'bin_mapping must be one of {BIN_MAPPINGS}, not {bin_mapping!r}')
    t = np.asarray(time, dtype=float)
    nt = t.size
    c = _Components(field, platform, trig)
    pos, pvel, tilt, R = platform_motion(field, platform, t, trajectory, trig)
    Ryaw = rotation_z(platform.yaw)

    if vector:
        e_body = np.eye(3)
        d_body = np.zeros((3, head.ranges.size, 3))
        d_body[..., 2] = head.signed_ranges[None, :]
        M = np.eye(3)
    else:
        e_body = head.beam_vectors
        d_body = head.cell_offsets()
        M = head.beam_to_instrument
    nb, nc = d_body.shape[:2]
    Rs = R if sweep else np.broadcast_to(Ryaw, R.shape)
    Rf = R if rotation else np.broadcast_to(Ryaw, R.shape)

    beams = np.empty((nt, nb, nc))
    per_step = nb * nc * len(field)
    d_flat = d_body.reshape(-1, 3)
    nominal_offsets = d_flat @ Ryaw.T  # (nb*nc, 3) ENU, untilted
    for sl in _chunks(nt, per_step):
        T = t[sl].size
        # sampling volumes: platform position + R d, one (T, nb*nc) array per ENU component
        xm = [Rs[sl, i, :] @ d_flat.T + pos[sl, i, None] for i in range(3)]
        tt = np.broadcast_to(t[sl, None], (T, nb * nc)).ravel()
        if linearised:
            xn = np.empty((T, nb * nc, 3))
            xn[..., :2] = (t[sl, None] * platform.propulsion_vector)[:, None, :] + nominal_offsets[:, :2]
            xn[..., 2] = platform.z0 + nominal_offsets[:, 2]
            u0, g0 = c.field_and_gradient_at(xn[..., :2], xn[..., 2], tt.reshape(T, -1))
            u = u0 + np.einsum('...l,...lm->...m', np.stack(xm, axis=-1) - xn, g0)
            u = [u[..., i].ravel() for i in range(3)]
        else:
            u = c.velocity(xm[0].ravel(), xm[1].ravel(), xm[2].ravel(), tt)
        ej = Rf[sl] @ e_body.T  # (T, 3, nb) beam directions in ENU
        b = np.zeros((T, nb, nc))
        for i in range(3):  # radial velocity relative to the transducer
            b += (u[i].reshape(T, nb, nc) - pvel[sl, i, None, None]) * ej[:, i, :, None]
        beams[sl] = b

    if bin_mapping != 'none' and not vector:
        beams = _bin_map(beams, Rs, e_body, head.ranges, bin_mapping)

    v_inst = M @ beams  # (nt, 3, nc) body frame
    if frame == 'earth':
        v = R @ v_inst
    elif frame == 'uncorrected':
        v = Ryaw @ v_inst
    else:
        v = v_inst
    v = np.swapaxes(v, 1, 2)  # (nt, nc, 3)
    if reference == 'absolute':
        if frame == 'instrument':
            raise ValueError('absolute referencing needs an earth-referenced frame')
        v = v + pvel[:, None, :]
    z = platform.z0 + head.signed_ranges
    return ModelResult(z, t, v, frame, reference, pos, pvel, R)


def _bin_map(beams, Rs, e_body, ranges, method):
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


def platform_stokes_drift(field, platform, n_cycles=20, steps_per_cycle=64, trajectory='integrated'):
    """The platform's own Stokes drift: its mean velocity minus its through-the-water velocity (2,) ENU.

    The numerical counterpart of eqs. (8) and (65) (Fig. 13): the trajectory is
    integrated through the exact field (eqs. 59-60 without linearisation) over
    ``n_cycles`` periods of the slowest encounter frequency, and the fluid velocity
    along it averaged with a Hann taper.
    """
    gp, up_k = encounter_factor(field.omega, field.k, field.k_hat, platform.propulsion_vector)
    omega_e = np.abs(field.omega - field.k * up_k)
    period = 2 * np.pi / omega_e.min()
    dt = 2 * np.pi / omega_e.max() / steps_per_cycle
    t = np.arange(0.0, n_cycles * period, dt)
    _, vel, _, _ = platform_motion(field, platform, t, trajectory, trig='double')
    w = np.hanning(t.size + 2)[1:-1]
    return (vel[:, :2] * w[:, None]).sum(0) / w.sum() - platform.propulsion_vector
