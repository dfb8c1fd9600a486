"""Linear wave kinematics of a field of monochromatic components (sections 2.1, 3.2, 6).

Each component n has amplitude a_n, radian frequency omega_n, direction (NDBC,
coming from) theta_n and phase psi_n; its phase at horizontal position x (ENU, m)
and time t is phi_n = k_n . x - omega_n t + psi_n and its surface elevation is
eta = a sin(phi) (eq. 1). With z positive up from the mean surface and H the water
depth, a particle whose mean position is (x0, z0) moves by (eqs. 2-5, 66)

    x' = a Fc(z0) cos(phi) k_hat,    z' = a Fs(z0) sin(phi),
    u  = a omega Fc(z) sin(phi) k_hat, w = -a omega Fs(z) cos(phi),

with the depth profiles

    Fc = cosh k(z+H) / sinh kH,   Fs = sinh k(z+H) / sinh kH   (both e^{kz} in deep water).

The complex notation of eq. (66) in the paper is shorthand for exactly these two
real components.
"""
from dataclasses import dataclass, field

import numpy as np

from .directions import propagation_vector
from .dispersion import GRAVITY, is_deep, wavenumber


def depth_profiles(k, z, depth=None):
    """Return (Fc, Fs, Fp) at height ``z`` (m, positive up) for wavenumber ``k``.

    Fc = cosh k(z+H)/sinh kH (horizontal orbital amplitude, eq. 66),
    Fs = sinh k(z+H)/sinh kH (vertical orbital amplitude, eq. 66),
    Fp = cosh k(z+H)/cosh kH (dynamic pressure head; isobar displacement).
    All three equal e^{kz} in deep water (eq. 3). Written with decaying exponentials
    only, so they are finite for any kH.
    """
    k = np.asarray(k, dtype=float)
    z = np.asarray(z, dtype=float)
    e = np.exp(k * z)
    if is_deep(depth):
        return e, e, e
    H = float(depth)
    r = np.exp(-k * (z + 2.0 * H))
    q = np.exp(-2.0 * k * H)
    return (e + r) / (1.0 - q), (e - r) / (1.0 - q), (e + r) / (1.0 + q)


@dataclass
class WaveField:
    """A linear superposition of monochromatic wave components.

    amplitude: a_n (m); omega: omega_n (rad/s); direction: theta_n (deg, NDBC, coming
    from); phase: psi_n (rad); depth: water depth H (m), None for deep water.
    """
    amplitude: np.ndarray
    omega: np.ndarray
    direction: np.ndarray = None
    phase: np.ndarray = None
    depth: float = None
    g: float = GRAVITY
    k: np.ndarray = field(init=False)
    k_hat: np.ndarray = field(init=False)

    def __post_init__(self):
        self.amplitude = np.atleast_1d(np.asarray(self.amplitude, dtype=float))
        n = self.amplitude.size
        self.omega = np.broadcast_to(np.asarray(self.omega, dtype=float), (n,)).copy()
        d = 270.0 if self.direction is None else self.direction  # default: towards +x (east)
        self.direction = np.broadcast_to(np.asarray(d, dtype=float), (n,)).copy()
        p = 0.0 if self.phase is None else self.phase
        self.phase = np.broadcast_to(np.asarray(p, dtype=float), (n,)).copy()
        if np.any(self.amplitude < 0) or not np.all(np.isfinite(self.amplitude)):
            raise ValueError('wave amplitudes must be finite and non-negative')
        if np.any(self.omega <= 0) or not np.all(np.isfinite(self.omega)):
            raise ValueError('wave frequencies must be finite and positive')
        if self.depth is not None and not np.isinf(self.depth) and self.depth <= 0:
            raise ValueError('water depth must be positive')
        if self.depth is not None and np.isinf(self.depth):
            self.depth = None
        self.k = wavenumber(self.omega, self.depth, self.g)
        self.k_hat = propagation_vector(self.direction)

    @classmethod
    def monochromatic(cls, amplitude, period, direction=270.0, phase=0.0, depth=None, g=GRAVITY):
        """One component of the given amplitude (m) and period (s)."""
        if period <= 0:
            raise ValueError('period must be positive')
        return cls([amplitude], [2 * np.pi / period], [direction], [phase], depth, g)

    def __len__(self):
        return self.amplitude.size

    @property
    def phase_speed(self):
        """c_ph = omega / k of each component (m/s)."""
        return self.omega / self.k

    @property
    def steepness(self):
        """ak of each component."""
        return self.amplitude * self.k

    @property
    def surface_stokes_drift(self):
        """|U_S0| of each component: a^2 omega k in deep water (eq. 14), times (Fc^2 + Fs^2)/2 at z = 0
        in finite depth (section 6)."""
        fc, fs, _ = self.profiles(0.0)
        return self.amplitude ** 2 * self.omega * self.k * 0.5 * (fc ** 2 + fs ** 2)

    def strongest(self, drop_fraction):
        """The components that carry all but ``drop_fraction`` of the surface Stokes drift.

        The weakest components, by |U_S0| = a^2 omega k (Fc^2 + Fs^2)/2 (`surface_stokes_drift`),
        are dropped as long as together they carry at most ``drop_fraction`` of its sum
        (components of equal weight, to 1e-9, go together); what is kept is a `WaveField` in the
        original order. Every bias of the theory is a sum over components of a^2 omega k times
        factors of order one or smaller (eqs. 14, 28, 32, 69-75), so the prediction changes by
        at most about ``drop_fraction`` of its size. A cut on the
        variance instead drops the high frequencies first, which carry the Stokes drift out of
        proportion to their variance (omega^3): on a 111-frequency x 36-direction spectrum of
        Hs 4 m, Tp 14 s, 20 deg spread, dropping the components under 1e-5 of the variance lost
        0.2% of the variance and 6.3% of the Stokes drift.

        >>> wf = WaveField([1.0, 0.1, 0.001], 2 * np.pi / np.array([10.0, 4.0, 2.0]))
        >>> len(wf.strongest(1e-3)), len(wf.strongest(0.0))
        (2, 3)
        """
        f = float(drop_fraction)
        if not (0.0 <= f < 1.0):
            raise ValueError(f'drop_fraction must be in [0, 1), not {drop_fraction!r}')
        w = self.surface_stokes_drift
        total = w.sum()
        if f == 0.0 or not total > 0:
            return self
        ws = np.sort(w)
        n = int(np.searchsorted(np.cumsum(ws), f * total, side='right'))
        if n == 0:
            return self
        # below the weakest component kept: components of equal weight to 1e-9 (the two sides
        # of a symmetric spreading, equal but for rounding) are kept or dropped together, so
        # the selection breaks no symmetry of the spectrum
        keep = w >= ws[n] * (1.0 - 1e-9)
        return WaveField(self.amplitude[keep], self.omega[keep], self.direction[keep], self.phase[keep],
                         self.depth, self.g)

    def profiles(self, z):
        """(Fc, Fs, Fp) with a trailing component axis, for heights ``z`` of any shape."""
        return depth_profiles(self.k, np.asarray(z, dtype=float)[..., None], self.depth)

    def phase_at(self, x, t):
        """phi_n = k_n . x - omega_n t + psi_n, shape x.shape[:-1] broadcast with t, plus (n,)."""
        x = np.asarray(x, dtype=float)
        t = np.asarray(t, dtype=float)
        kx = (x[..., None, :] * (self.k[:, None] * self.k_hat)).sum(-1)
        return kx - self.omega * t[..., None] + self.phase

    def _combine(self, horizontal, vertical):
        """Sum components: horizontal along k_hat, vertical along z -> (..., 3) ENU."""
        h = horizontal[..., None] * self.k_hat  # (..., n, 2)
        return np.concatenate([h.sum(-2), vertical.sum(-1)[..., None]], axis=-1)

    def surface_elevation(self, x, t):
        """eta (m) at horizontal positions ``x`` (..., 2) and times ``t`` (eq. 1)."""
        return (self.amplitude * np.sin(self.phase_at(x, t))).sum(-1)

    def displacement(self, x0, z0, t):
        """Orbital displacement (x', y', z') (m) of particles with mean position (x0, z0) (eqs. 2, 66)."""
        phi = self.phase_at(x0, t)
        fc, fs, _ = self.profiles(z0)
        a = self.amplitude
        return self._combine(a * fc * np.cos(phi), a * fs * np.sin(phi))

    def velocity(self, x, z, t):
        """Eulerian orbital velocity (u, v, w) (m/s) at (x, z) and t (eqs. 4-5, 66)."""
        phi = self.phase_at(x, t)
        fc, fs, _ = self.profiles(z)
        aw = self.amplitude * self.omega
        return self._combine(aw * fc * np.sin(phi), -aw * fs * np.cos(phi))

    def acceleration(self, x, z, t):
        """Local orbital acceleration du/dt (m/s^2) at (x, z) and t (eq. 18, linear)."""
        phi = self.phase_at(x, t)
        fc, fs, _ = self.profiles(z)
        aw2 = self.amplitude * self.omega ** 2
        return self._combine(-aw2 * fc * np.cos(phi), -aw2 * fs * np.sin(phi))

    def effective_gravity(self, x0, z0, t):
        """Effective gravity G = -A/g - z_hat, normalised by g (eqs. 17-19), shape (..., 3).

        ``-G`` is the effective "up" direction (eq. 20) with which a hydrostatic platform aligns.
        """
        up = np.zeros(np.broadcast_shapes(np.shape(z0), np.shape(t)) + (3,))
        up[..., 2] = 1.0
        return -self.acceleration(x0, z0, t) / self.g - up

    def material_line(self, x0, z0, t):
        """Orientation M = dX/dz0 of the vertical material line (eq. 21), shape (..., 3)."""
        phi = self.phase_at(x0, t)
        fc, fs, _ = self.profiles(z0)
        ak = self.amplitude * self.k
        m = self._combine(ak * fs * np.cos(phi), ak * fc * np.sin(phi))
        m[..., 2] += 1.0
        return m

    def slope(self, x0, z0, t):
        """Kinematic wave slope at depth z0: the horizontal tilt (2,) of the material line (eq. 21).

        This is the sea-surface slope grad(eta) at z0 = 0 and, in deep water, also the slope
        of the isobar through z0. Tilt responses gamma are defined relative to it (eq. 22).
        """
        return self.material_line(x0, z0, t)[..., :2]
