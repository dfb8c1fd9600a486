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

from .adcp_processing import BIN_MAPPINGS, bin_map
from .beam_geometry import rotation_from_tilt
from .bias_kernels import tilt_amplitude
from .directions import rotation_z
from .field_tilt import field_tilt
from .platform import check_vertical_path, encounter_factor
from .wave_kinematics import depth_profiles

OUTPUT_FRAMES = ('earth', 'uncorrected', 'instrument')
_TWO_PI = 2.0 * np.pi
_ROUND = 1.5 * 2.0 ** 52  # adding and subtracting it rounds a double to an integer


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


def _rotations_z(yaw):
    """Rotations about z (..., 3, 3) for REP-103 yaws (..., ) (rad)."""
    yaw = np.asarray(yaw, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def _encounter_along(c, up):
    """gamma_p (nt, n) and k_hat . u_p (nt, n) for through-the-water velocities up (nt, 2) (eq. 62)."""
    up_k = up @ c.kh.T
    omega_e = c.om - c.k * up_k
    if np.any(np.abs(omega_e) <= 1e-6 * c.om):
        raise ValueError('the propulsion speed along a wave equals its phase speed (u_p = c_ph): '
                         'the platform rides the wave and the biases are singular (eq. 62)')
    return c.om / omega_e, up_k


def _chunks(n, per_step, budget=2_000_000):
    step = max(1, int(budget // max(per_step, 1)))
    for i in range(0, n, step):
        yield slice(i, min(n, i + step))


def platform_motion(field, platform, time, trajectory='analytic', trig='single', tilt_law=None,
                    vertical_path=None):
    """Platform kinematics: position (nt, 3), velocity (nt, 3), tilt (nt, 2), attitude (nt, 3, 3).

    ``analytic``: the first-order trajectory of eqs. (3) / (61) (horizontal excursion x
    gamma_p, vertical kept when isobaric); ``integrated``: the horizontal position is
    integrated (RK4) through the exact field, dx/dt = u_p + u(x, z, t), with the height on
    the isobaric surface through z0 (eqs. 57-60 without linearisation), or, when not
    isobaric, the height integrated too. The platform's velocity is always its
    through-the-water velocity plus the exact fluid velocity where it is.

    A manoeuvring platform (``platform.track``): the nominal path is the track's integrated
    through-the-water position X(t), the phase k . X(t) - omega t, and the amplitudes
    (gamma_p, tilt, w_p) are those of the instantaneous heading and speed (the adiabatic
    approximation of docs/derivations.md, "Manoeuvres").

    ``tilt_law``: None takes the tilt of ``platform.tilt`` from `bias_kernels.tilt_amplitude`;
    'isobar', 'material' or 'shear' computes it numerically from the field at the platform's
    position instead (`wavebias_ros.field_tilt`: the independent check of the tilt laws).

    ``vertical_path`` (an isobaric platform, constant heading, analytic trajectory): 'material'
    keeps it on the material surface through its depth, z0 + a Fs(z0) sin(phi); 'isobar' on the
    isobar through it, z0 + a Fp(z0) sin(phi) (a vehicle holding its depth on a pressure sensor),
    moving through the water vertically at w_p = a (omega Fs - omega_e Fp) cos(phi); None takes
    ``platform.vertical_path``. They differ only in finite depth below the surface.
    """
    t = np.asarray(time, dtype=float)
    c = _Components(field, platform, trig)
    nt = t.size
    if vertical_path is None:
        vertical_path = getattr(platform, 'vertical_path', 'material')
    check_vertical_path(vertical_path)
    isobar_path = vertical_path == 'isobar'
    if isobar_path and (platform.manoeuvring or trajectory != 'analytic' or not platform.isobaric):
        raise ValueError("vertical_path='isobar' needs an isobaric platform at constant heading and the "
                         "analytic trajectory")
    if platform.manoeuvring:
        return _manoeuvring_motion(c, field, platform, t, trajectory, tilt_law)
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
    if isobar_path:
        wp_hat = c.a * (c.om * fs0 - (c.om - c.k * up_k) * fp0)

    if trajectory == 'analytic':
        xy_nom = t[:, None] * up[None, :]
        phi = xy_nom @ c.kvec.T - t[:, None] * c.om + c.psi  # (nt, n)
        cp, sp = np.cos(phi), np.sin(phi)
        pos = np.empty((nt, 3))
        pos[:, :2] = xy_nom + (cp * (c.a * gp * fc0)) @ c.kh
        pos[:, 2] = platform.z0 + sp @ (c.a * gz * (fp0 if isobar_path else fs0))
    elif trajectory == 'integrated':
        pos, phi = _integrate_trajectory(c, platform, t, up, fs0, gz)
    else:
        raise ValueError(f"trajectory must be 'analytic' or 'integrated', not {trajectory!r}")
    # tilt: tau(t) = Re[tau_hat e^{i phi}] k_hat (eq. 22)
    if tilt_law is None:
        tilt = (np.real(np.exp(1j * phi) * tau_hat)) @ c.kh  # (nt, 2)
    else:
        tilt = field_tilt(field, tilt_law, pos, t, t[:, None] * up[None, :], platform.z0)
    R = rotation_from_tilt(tilt) @ rotation_z(platform.yaw)
    vel = c.field_at(pos[:, :2], pos[:, 2], t)
    vel[:, :2] += up
    vel[:, 2] += np.cos(phi) @ wp_hat
    return pos, vel, tilt, R


def _manoeuvring_motion(c, field, platform, t, trajectory, tilt_law=None):
    """`platform_motion` for a platform on a `Track` (adiabatic amplitudes, integrated phase)."""
    track = platform.track
    up = track.velocity(t)  # (nt, 2)
    xy_nom = track.position(t)
    gp, up_k = _encounter_along(c, up)  # (nt, n)
    fc0, fs0, fp0 = depth_profiles(c.k, platform.z0, c.H)
    gz = np.ones_like(gp) if platform.isobaric else gp
    tau_hat = tilt_amplitude(field, platform, gp, fs0, fp0)
    wp_hat = up_k * (c.a * c.k * fs0) if platform.isobaric else np.zeros_like(gp)
    if trajectory == 'analytic':
        phi = xy_nom @ c.kvec.T - t[:, None] * c.om + c.psi  # (nt, n)
        cp, sp = np.cos(phi), np.sin(phi)
        pos = np.empty((t.size, 3))
        pos[:, :2] = xy_nom + (cp * (c.a * gp * fc0)) @ c.kh
        pos[:, 2] = platform.z0 + (sp * (c.a * gz * fs0)).sum(1)
    elif trajectory == 'integrated':
        pos, phi = _integrate_trajectory(c, platform, t, track.velocity, fs0, gz)
    else:
        raise ValueError(f"trajectory must be 'analytic' or 'integrated', not {trajectory!r}")
    if tilt_law is None:
        tilt = (np.real(np.exp(1j * phi) * tau_hat)) @ c.kh
    else:
        tilt = field_tilt(field, tilt_law, pos, t, xy_nom, platform.z0)
    R = rotation_from_tilt(tilt) @ _rotations_z(track.yaw(t))
    vel = c.field_at(pos[:, :2], pos[:, 2], t)
    vel[:, :2] += up
    vel[:, 2] += (np.cos(phi) * wp_hat).sum(1)
    return pos, vel, tilt, R


def _integrate_trajectory(c, platform, t, up, fs0, gz):
    """RK4 through the exact field; returns positions (nt, 3) and phases (nt, n).

    ``up``: the through-the-water velocity (2,), or a function of time returning it (a track)."""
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
            u = up(tt) if callable(up) else up
            out = np.array([u[0] + v[0], u[1] + v[1], 0.0 if platform.isobaric else v[2]])
            return out

        p = np.array([xy[0], xy[1], zz])
        k1 = rhs(p, t[i])
        k2 = rhs(p + 0.5 * dt * k1, t[i] + 0.5 * dt)
        k3 = rhs(p + 0.5 * dt * k2, t[i] + 0.5 * dt)
        k4 = rhs(p + dt * k3, t[i] + dt)
        p = p + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        xy, zz = p[:2], p[2]
    return pos, phis


@dataclass
class BeamSamples:
    """Raw model output before processing: beam velocities relative to the transducer.

    beams: (nt, nb, nc) radial velocities (m/s, positive away from the transducer);
    attitude: (nt, 3, 3) true ENU <- body; geometry: the rotations that moved the
    sampling volumes (``sweep``) and the beams (``rotation``); e_body: (nb, 3) beam vectors;
    M: (3, nb) the head's inverse; platform_position / platform_velocity: (nt, 3) ENU;
    yaw_rotation: (nt, 3, 3) the heading alone (Rz(yaw(t))) for a manoeuvring platform, else None.
    """
    time: np.ndarray
    beams: np.ndarray
    attitude: np.ndarray
    sweep_rotation: np.ndarray
    e_body: np.ndarray
    M: np.ndarray
    platform_position: np.ndarray
    platform_velocity: np.ndarray
    z: np.ndarray
    yaw_rotation: np.ndarray = None


def sample_beams(field, platform, head, time, vector=False, sweep=True, rotation=True,
                 linearised=False, trajectory='analytic', trig='single', current=None, tilt_law=None,
                 vertical_path=None):
    """Sample the field along every beam and cell as the ADCP would, before any processing.

    ``current``: an optional Eulerian mean current, a callable taking heights z (m, any
    shape) and returning (u, v) east and north (m/s) of the same shape. It is added to the
    water velocity at every sampling volume and to the drift of a Lagrangian platform at
    its own height (the waves are taken as given in the earth frame; their Doppler shift by
    the current is not modelled). See `simulate` for the other arguments. Returns `BeamSamples`.

    A manoeuvring platform (``platform.track``): the beams turn with the heading yaw(t), and
    the relative velocity is taken against the instantaneous through-the-water velocity.
    """
    t = np.asarray(time, dtype=float)
    nt = t.size
    c = _Components(field, platform, trig)
    pos, pvel, tilt, R = platform_motion(field, platform, t, trajectory, trig, tilt_law, vertical_path)
    if current is not None and platform.motion != 'fixed':
        cu, cv = current(pos[:, 2])
        pvel = pvel.copy()
        pvel[:, 0] += cu
        pvel[:, 1] += cv
    Ryaw = rotation_z(platform.yaw)
    Ryaw_t = _rotations_z(platform.track.yaw(t)) if platform.manoeuvring else None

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
    Ry = np.broadcast_to(Ryaw, R.shape) if Ryaw_t is None else Ryaw_t
    Rs = R if sweep else Ry
    Rf = R if rotation else Ry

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
            if Ryaw_t is None:
                xn[..., :2] = (t[sl, None] * platform.propulsion_vector)[:, None, :] + nominal_offsets[:, :2]
                xn[..., 2] = platform.z0 + nominal_offsets[:, 2]
            else:
                offs = np.einsum('tij,kj->tki', Ryaw_t[sl], d_flat)  # (T, nb*nc, 3)
                xn[..., :2] = platform.track.position(t[sl])[:, None, :] + offs[..., :2]
                xn[..., 2] = platform.z0 + offs[..., 2]
            u0, g0 = c.field_and_gradient_at(xn[..., :2], xn[..., 2], tt.reshape(T, -1))
            u = u0 + np.einsum('...l,...lm->...m', np.stack(xm, axis=-1) - xn, g0)
            u = [u[..., i].ravel() for i in range(3)]
        else:
            u = list(c.velocity(xm[0].ravel(), xm[1].ravel(), xm[2].ravel(), tt))
        if current is not None:
            cu, cv = current(xm[2].ravel())
            u[0] = u[0] + cu
            u[1] = u[1] + cv
        ej = Rf[sl] @ e_body.T  # (T, 3, nb) beam directions in ENU
        b = np.zeros((T, nb, nc))
        for i in range(3):  # radial velocity relative to the transducer
            b += (u[i].reshape(T, nb, nc) - pvel[sl, i, None, None]) * ej[:, i, :, None]
        beams[sl] = b
    z = platform.z0 + head.signed_ranges
    return BeamSamples(t, beams, R, Rs, e_body, M, pos, pvel, z, Ryaw_t)


def process_beams(samples, head, platform, frame='uncorrected', reference='relative',
                  bin_mapping='none', vector=False):
    """ADCP processing of `BeamSamples`: bin mapping, beam -> instrument, frame, referencing.

    Returns the velocity (nt, nc, 3).
    """
    if frame not in OUTPUT_FRAMES:
        raise ValueError(f'frame must be one of {OUTPUT_FRAMES}, not {frame!r}')
    if reference not in ('relative', 'absolute'):
        raise ValueError(f"reference must be 'relative' or 'absolute', not {reference!r}")
    if bin_mapping not in BIN_MAPPINGS:
        raise ValueError(f'bin_mapping must be one of {BIN_MAPPINGS}, not {bin_mapping!r}')
    if reference == 'absolute' and frame == 'instrument':
        raise ValueError('absolute referencing needs an earth-referenced frame')
    beams = samples.beams
    if bin_mapping != 'none' and not vector:
        beams = bin_map(beams, samples.sweep_rotation, samples.e_body, head.ranges, bin_mapping)
    v_inst = samples.M @ beams  # (nt, 3, nc) body frame
    if frame == 'earth':
        v = samples.attitude @ v_inst
    elif frame == 'uncorrected':
        v = (rotation_z(platform.yaw) if samples.yaw_rotation is None else samples.yaw_rotation) @ v_inst
    else:
        v = v_inst
    v = np.swapaxes(v, 1, 2)  # (nt, nc, 3)
    if reference == 'absolute':
        v = v + samples.platform_velocity[:, None, :]
    return v


def simulate(field, platform, head, time, vector=False, sweep=True, rotation=True,
             frame='uncorrected', reference='relative', bin_mapping='none',
             linearised=False, trajectory='analytic', trig='single', current=None, tilt_law=None,
             vertical_path=None):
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
    trig: 'single' (fast, see `_Components.velocity`) or 'double' precision sines.
    current: an optional Eulerian mean current (see `sample_beams`). tilt_law: None (the tilt
    of ``platform.tilt`` in closed form) or a law of `wavebias_ros.field_tilt` computed from the
    field at the platform; vertical_path: 'material' (the material surface), 'isobar' or None
    (``platform.vertical_path``; see `platform_motion`).
    """
    if frame not in OUTPUT_FRAMES:
        raise ValueError(f'frame must be one of {OUTPUT_FRAMES}, not {frame!r}')
    samples = sample_beams(field, platform, head, time, vector, sweep, rotation, linearised,
                           trajectory, trig, current, tilt_law, vertical_path)
    v = process_beams(samples, head, platform, frame, reference, bin_mapping, vector)
    return ModelResult(samples.z, samples.time, v, frame, reference, samples.platform_position,
                       samples.platform_velocity, samples.attitude)


def platform_stokes_drift(field, platform, n_cycles=20, steps_per_cycle=64, trajectory='integrated'):
    """The platform's own Stokes drift: its mean velocity minus its through-the-water velocity (2,) ENU.

    The numerical counterpart of eqs. (8) and (65) (Fig. 13): the trajectory is
    integrated through the exact field (eqs. 59-60 without linearisation) over
    ``n_cycles`` periods of the slowest encounter frequency, and the fluid velocity
    along it averaged with a Hann taper.
    """
    if platform.manoeuvring:
        raise ValueError('platform_stokes_drift needs a constant heading and speed (a platform without a track)')
    gp, up_k = encounter_factor(field.omega, field.k, field.k_hat, platform.propulsion_vector)
    omega_e = np.abs(field.omega - field.k * up_k)
    period = 2 * np.pi / omega_e.min()
    dt = 2 * np.pi / omega_e.max() / steps_per_cycle
    t = np.arange(0.0, n_cycles * period, dt)
    _, vel, _, _ = platform_motion(field, platform, t, trajectory, trig='double')
    w = np.hanning(t.size + 2)[1:-1]
    return (vel[:, :2] * w[:, None]).sum(0) / w.sum() - platform.propulsion_vector


@dataclass
class PlatformKinematics:
    """What the platform's own sensors would feel (analytic trajectory), all ENU unless said.

    position: (nt, 3) nominal path plus wave excursion (eqs. 3, 61); displacement: (nt, 3)
    the wave excursion alone; velocity: (nt, 3) d(position)/dt plus the platform's mean
    Stokes drift (eqs. 8, 65); acceleration: (nt, 3) d^2(position)/dt^2; attitude: (nt, 3, 3)
    ENU <- body; angular_velocity: (nt, 3) in the body frame (rad/s); specific_force:
    (nt, 3) in the body frame (m/s^2, REP-145: +g on z when level and still).
    """
    time: np.ndarray
    position: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    attitude: np.ndarray
    angular_velocity: np.ndarray
    specific_force: np.ndarray


def platform_kinematics(field, platform, time, stokes_drift=None, chunk=20000):
    """Analytic platform kinematics for sensor simulation (IMU, GPS, pressure).

    The excursion xi(t) = sum Re[xi_hat e^{i phi}] is differentiated analytically at the
    encounter frequency; the attitude is the exact tilt rotation (eq. 22) after the
    heading, and its body-frame angular velocity comes from a central difference of the
    analytic attitude (h = 1 ms). ``stokes_drift`` (2,) is added to the velocity (pass
    `bias_kernels.predict(...).platform_stokes`), so a GPS sees the platform's drift; for a
    manoeuvring platform it may be (nt, 2), one per time. The vertical excursion is on the
    surface through z0 that ``platform.vertical_path`` names: a Fs(z0) sin(phi) (material) or
    a Fp(z0) sin(phi) (isobar).

    A manoeuvring platform (``platform.track``): the nominal path is the track's integrated
    through-the-water position X(t) (its velocity and its tangential plus centripetal
    acceleration included), the attitude is the tilt rotation after Rz(yaw(t)) (so the
    central difference gives the yaw rate), the phase is phi = k . X(t) - omega t + psi and
    the encounter frequency the instantaneous one, omega_e(t) = -d phi / dt. The wave
    amplitudes (gamma_p, tilt) are those of the instantaneous heading and speed (adiabatic:
    the excursion misses a term of relative order (r / omega_e)(k U / omega_e), r the yaw rate;
    docs/derivations.md, "Manoeuvres"); the velocity and acceleration are the exact time
    derivatives of that excursion (the slow change of gamma_p included), so the IMU, a GPS and
    the truth agree with one another.
    """
    t = np.asarray(time, dtype=float)
    c = _Components(field, platform, 'double')
    if platform.manoeuvring:
        return _manoeuvring_kinematics(c, field, platform, t, stokes_drift, chunk)
    up = platform.propulsion_vector
    gp, up_k = encounter_factor(c.om, c.k, c.kh, up)
    fc0, fs0, fp0 = depth_profiles(c.k, platform.z0, c.H)
    gz = np.ones_like(gp) if platform.isobaric else gp
    tau_hat = tilt_amplitude(field, platform, gp, fs0, fp0)
    omega_e = c.om - c.k * up_k
    # the vertical excursion on the surface through z0 the platform follows (`Platform.vertical_path`)
    fz0 = fp0 if getattr(platform, 'vertical_path', 'material') == 'isobar' else fs0
    xi_hat = np.concatenate([((c.a * gp * fc0)[:, None] * c.kh).astype(complex),
                             (-1j * c.a * gz * fz0)[:, None]], axis=1)  # (n, 3)
    if platform.motion == 'fixed':
        xi_hat = np.zeros_like(xi_hat)
        tau_hat = np.zeros_like(tau_hat)
        up = np.zeros(2)
    Ryaw = rotation_z(platform.yaw)
    nt = t.size
    out = {k: np.empty((nt, 3)) for k in ('position', 'displacement', 'velocity', 'acceleration',
                                          'angular_velocity', 'specific_force')}
    attitude = np.empty((nt, 3, 3))
    h = 1e-3
    drift = np.zeros(3) if stokes_drift is None else np.r_[np.asarray(stokes_drift, float)[:2], 0.0]
    for i in range(0, nt, chunk):
        tt = t[i:i + chunk]
        phi = (tt[:, None] * up) @ c.kvec.T - tt[:, None] * c.om + c.psi
        E = np.exp(1j * phi)
        disp = np.real(E @ xi_hat)
        vel = np.real((E * (-1j * omega_e)) @ xi_hat)
        acc = np.real((E * (-omega_e ** 2)) @ xi_hat)
        pos = disp.copy()
        pos[:, :2] += tt[:, None] * up
        pos[:, 2] += platform.z0

        def attitude_at(dt):
            Eh = E * np.exp(-1j * omega_e * dt)
            tilt = np.real(Eh * tau_hat) @ c.kh
            return rotation_from_tilt(tilt) @ Ryaw

        R = attitude_at(0.0)
        Rdot = (attitude_at(h) - attitude_at(-h)) / (2 * h)
        _store_kinematics(out, attitude, slice(i, i + tt.size), pos, disp, vel + np.r_[up, 0.0] + drift, acc,
                          R, Rdot, field.g)
    return PlatformKinematics(t, out['position'], out['displacement'], out['velocity'],
                              out['acceleration'], attitude, out['angular_velocity'], out['specific_force'])


def _store_kinematics(out, attitude, sl, pos, disp, vel, acc, R, Rdot, g):
    """Write one chunk of `platform_kinematics` into ``out`` / ``attitude`` at ``sl``: the
    body-frame angular velocity from the skew matrix R^T dR/dt and the body-frame specific
    force R^T (a + g z_hat)."""
    W = np.swapaxes(R, 1, 2) @ Rdot  # skew: body-frame angular velocity
    w = np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], 1) / 2
    f_enu = acc + np.array([0.0, 0.0, g])
    out['position'][sl] = pos
    out['displacement'][sl] = disp
    out['velocity'][sl] = vel
    out['acceleration'][sl] = acc
    out['angular_velocity'][sl] = w
    out['specific_force'][sl] = np.einsum('tba,tb->ta', R, f_enu)
    attitude[sl] = R


def _manoeuvring_kinematics(c, field, platform, t, stokes_drift, chunk):
    """`platform_kinematics` for a platform on a `Track` (see there)."""
    track = platform.track
    fc0, fs0, fp0 = depth_profiles(c.k, platform.z0, c.H)
    nt = t.size
    chunk = max(1, min(chunk, 2000))  # (chunk, n) complex arrays, a dozen of them at once
    out = {k: np.empty((nt, 3)) for k in ('position', 'displacement', 'velocity', 'acceleration',
                                          'angular_velocity', 'specific_force')}
    attitude = np.empty((nt, 3, 3))
    drift = np.zeros((nt, 2)) if stokes_drift is None else np.broadcast_to(
        np.asarray(stokes_drift, float)[..., :2], (nt, 2))
    h = 1e-3

    def waves(tt):
        """Phase factor E (T, n), gamma_p, omega_e and the tilt amplitude at times tt."""
        X, up = track.position(tt), track.velocity(tt)
        gp, up_k = _encounter_along(c, up)
        phi = X @ c.kvec.T - tt[:, None] * c.om + c.psi
        return np.exp(1j * phi), gp, c.om - c.k * up_k, tilt_amplitude(field, platform, gp, fs0, fp0)

    def attitude_at(tt):
        E, _, _, tau_hat = waves(tt)
        tilt = np.real(E * tau_hat) @ c.kh
        return rotation_from_tilt(tilt) @ _rotations_z(track.yaw(tt))

    for i in range(0, nt, chunk):
        tt = t[i:i + chunk]
        E, gp, omega_e, _ = waves(tt)
        # gamma_p' and gamma_p'' from q = k_hat . u_p(t): gamma_p = omega / (omega - k q)
        q1 = track.acceleration(tt) @ c.kh.T
        q2 = track.jerk(tt) @ c.kh.T
        gp1 = gp * gp * c.k * q1 / c.om
        gp2 = (2.0 * gp * gp1 * c.k * q1 + gp * gp * c.k * q2) / c.om
        om1 = -c.k * q1  # d omega_e / dt
        disp = np.empty((tt.size, 3))
        vel = np.empty((tt.size, 3))
        acc = np.empty((tt.size, 3))
        one = np.ones_like(gp)
        zero = np.zeros_like(gp)
        # excursion X(t) e^{i phi}: horizontal a gamma_p Fc along k_hat, vertical -i a gamma_z Fs
        for axis, amp, g, g1, g2 in ((0, c.a * fc0, gp, gp1, gp2),
                                     (1, -1j * c.a * fs0, *((one, zero, zero) if platform.isobaric
                                                            else (gp, gp1, gp2)))):
            X, X1, X2 = amp * g, amp * g1, amp * g2
            terms = (X, X1 - 1j * omega_e * X,
                     X2 - 2j * omega_e * X1 - 1j * om1 * X - omega_e ** 2 * X)
            for out_, term in zip((disp, vel, acc), terms):
                if axis == 0:
                    out_[:, :2] = np.real(E * term) @ c.kh
                else:
                    out_[:, 2] = np.real(E * term).sum(1)
        pos = disp.copy()
        pos[:, :2] += track.position(tt)
        pos[:, 2] += platform.z0
        acc[:, :2] += track.acceleration(tt)
        vel[:, :2] += track.velocity(tt)
        R = attitude_at(tt)
        Rdot = (attitude_at(tt + h) - attitude_at(tt - h)) / (2 * h)
        sl = slice(i, i + tt.size)
        vel[:, :2] += drift[sl]
        _store_kinematics(out, attitude, sl, pos, disp, vel, acc, R, Rdot, field.g)
    return PlatformKinematics(t, out['position'], out['displacement'], out['velocity'],
                              out['acceleration'], attitude, out['angular_velocity'], out['specific_force'])
