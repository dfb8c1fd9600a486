"""Per-ping wave-bias correction: the directional spectrum from buoy moments, and a cached
bias predictor for the heads of a platform (no ROS).

Spectrum convention (docs/interfaces.md): theta is the NDBC direction the waves come FROM,
degrees clockwise from true North; the Fourier coefficients of the normalised directional
distribution D(theta) are a1 = int D cos(theta), b1 = int D sin(theta), a2 = int D cos(2 theta),
b2 = int D sin(2 theta), so the mean direction is atan2(b1, a1) and the circular spread
sqrt(2 (1 - r1)), r1 = hypot(a1, b1) (Kuik et al. 1988).

`spectrum_from_moments` rebuilds S(f, theta) as a cos-2s distribution per frequency with that
mean direction and spread (a2, b2 are accepted but do not shape the distribution: a cos-2s
distribution is fixed by its first moment). `BiasPredictor` turns the latest spectrum, the
platform's state and a head into per-cell predicted biases with
`bias_kernels.predict(..., attitude_corrected=True)`, the frame-rotation term being the residual
left after per-ping attitude correction; predictions are cached because one takes ~0.1-0.5 s.
"""
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .bias_kernels import predict
from .dispersion import GRAVITY
from .platform import Platform, nominal_gamma, parse_tilt
from .spectra import DirectionalSpectrum, extend_tail

# the isotropic limit of a cos-2s distribution is r1 = 0 (s = 0, spread sqrt(2) rad = 81 deg)
MAX_SPREAD_DEG = float(np.rad2deg(np.sqrt(2.0)))


def spectrum_from_moments(frequency, energy, a1, b1, a2=None, b2=None, n_directions=36,
                          min_spread_deg=None):
    """A `spectra.DirectionalSpectrum` from a buoy-style spectrum (per-frequency moments).

    ``frequency`` (Hz), ``energy`` S(f) (m^2/Hz), ``a1``, ``b1`` (``a2``, ``b2``) per frequency,
    NDBC convention (see the module docstring). Per frequency the distribution is
    D(theta) ~ cos^{2s}((theta - theta0)/2) with theta0 = atan2(b1, a1) (deg, coming from,
    clockwise from North) on a grid of ``n_directions`` directions, its exponent s chosen so
    that the first moment of the *discrete* distribution is r1 = hypot(a1, b1) (so the spread
    sqrt(2(1 - r1)) round-trips). Spreads are clipped to what cos-2s on the grid allows:
    r1 <= 0 gives the isotropic distribution (81 deg, s = 0), and spreads narrower than
    ``min_spread_deg`` (default: half the direction step) are widened to it. Rows with a
    non-finite frequency or moments, or a non-positive frequency, are dropped; a negative or
    non-finite energy counts as 0.
    """
    f = np.asarray(frequency, float).ravel()
    E = np.asarray(energy, float).ravel()
    A1 = np.asarray(a1, float).ravel()
    B1 = np.asarray(b1, float).ravel()
    if not (f.size == E.size == A1.size == B1.size):
        raise ValueError('frequency, energy, a1 and b1 must have one value per frequency')
    if n_directions < 4:
        raise ValueError('need at least 4 directions')
    keep = np.isfinite(f) & (f > 0) & np.isfinite(A1) & np.isfinite(B1)
    f, E, A1, B1 = f[keep], E[keep], A1[keep], B1[keep]
    if f.size == 0:
        raise ValueError('the spectrum has no usable frequency')
    order = np.argsort(f, kind='stable')
    f, E, A1, B1 = f[order], E[order], A1[order], B1[order]
    uniq = np.concatenate([[True], np.diff(f) > 0])
    f, E, A1, B1 = f[uniq], E[uniq], A1[uniq], B1[uniq]
    E = np.where(np.isfinite(E) & (E > 0), E, 0.0)

    step = 360.0 / n_directions
    direction = np.arange(n_directions) * step
    theta0 = np.mod(np.rad2deg(np.arctan2(B1, A1)), 360.0)
    r1 = np.hypot(A1, B1)
    min_spread = np.deg2rad(step / 2.0 if min_spread_deg is None else float(min_spread_deg))
    r1_max = 1.0 - min_spread ** 2 / 2.0
    r1 = np.clip(r1, 0.0, r1_max)

    th = np.deg2rad(direction)[None, :]
    target = np.deg2rad(theta0)
    centre = target.copy()
    s = np.zeros(f.size)
    # Solve for (centre, s) so that the DISCRETE distribution's first moment is exactly
    # r1 e^{i theta0}: bisection on log(s) for |m1| (monotonic in s), then shift the centre by
    # the error of the discrete mean direction (it converges in a couple of rounds).
    for _ in range(4):
        lo = np.full(f.size, -12.0)
        hi = np.full(f.size, 12.0)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            above = np.abs(_first_moment(np.exp(mid), th, centre)) > r1
            hi = np.where(above, mid, hi)
            lo = np.where(above, lo, mid)
        s = np.where(r1 > 0, np.exp(0.5 * (lo + hi)), 0.0)
        m1 = _first_moment(s, th, centre)
        miss = np.angle(np.exp(1j * target) / np.where(m1 != 0, m1, 1.0))
        centre = centre + np.where(r1 > 0, miss, 0.0)
    w = _weights(s, th, centre)
    D = w / (w.sum(1, keepdims=True) * step)  # 1/deg, sums to 1 over the grid
    return DirectionalSpectrum(f, direction, E[:, None] * D)


def _weights(s, th, centre):
    """cos^{2s}((theta - centre)/2) per row, scaled by its maximum (no underflow for large s)."""
    c = np.abs(np.cos((th - centre[:, None]) / 2.0))
    logc = np.log(np.maximum(c, 1e-300))
    return np.exp(2.0 * s[:, None] * (logc - logc.max(axis=1, keepdims=True)))


def _first_moment(s, th, centre):
    """a1 + i b1 of the normalised discrete cos-2s distribution, per row."""
    w = _weights(s, th, centre)
    return (w * np.exp(1j * th)).sum(1) / w.sum(1)


def moments_of(spectrum):
    """(a1, b1, a2, b2) per frequency of a `DirectionalSpectrum` (the module's convention)."""
    th = np.deg2rad(spectrum.direction)
    e = spectrum.density * spectrum.direction_step
    tot = e.sum(1)
    with np.errstate(invalid='ignore', divide='ignore'):
        d = e / np.where(tot > 0, tot, 1.0)[:, None]
    return d @ np.cos(th), d @ np.sin(th), d @ np.cos(2 * th), d @ np.sin(2 * th)


@dataclass
class PlatformState:
    """What the prediction needs of the platform at a ping.

    depth: m, positive down (clipped at 0); tilt: 'none' | 'hydrostatic' | 'inertial' | gamma
    (number, complex allowed; see `platform.Platform`); propulsion: through-the-water speed
    along the heading (m/s); heading: compass heading of body x (deg, from the attitude);
    water_depth: m, or None for deep water; vertical_path: 'material' or 'isobar', the surface
    through its depth the platform follows (`platform.Platform`; they differ in finite depth only).
    """
    depth: float
    tilt: object = 'hydrostatic'
    propulsion: float = 0.0
    heading: float = 0.0
    water_depth: object = None
    vertical_path: str = 'material'


def _tilt_key(tilt):
    t = parse_tilt(tilt)
    if isinstance(t, str):
        return t
    return (round(t.real, 3), round(t.imag, 3))


def _head_key(head):
    return (int(head.n_beams), round(float(head.beam_angle), 3), head.orientation,
            tuple(np.round(np.asarray(head.ranges, float), 3)),
            round(float(np.mod(head.azimuth_offset, 360.0)), 2))


class BiasPredictor:
    """Predicted wave-induced biases of the latest spectrum for any head and platform state.

    ``set_spectrum(...)`` installs a spectrum (its moments, as `spectrum_from_moments` takes
    them, or a `DirectionalSpectrum` via ``set_directional``); ``predict(head, state)`` returns
    the `bias_kernels.BiasProfile` (attitude-corrected: the rotation term is the residual
    that per-ping attitude correction leaves) or None when there is no spectrum yet.

    Results are cached by (spectrum identity, head geometry, depth rounded to ``depth_step``,
    heading rounded to ``heading_step``, tilt/gamma, propulsion rounded to 0.05 m/s, water
    depth, vertical path). Heading and propulsion are predicted AT their rounded values (the biases vary
    slowly with them); the depth is that of the first request of its bucket, because near the
    surface the biases change fast with depth (0.3 m instead of 0.5 m changes a surface
    vehicle's bias by ~10%) and a platform's depth is usually constant or slowly varying. The
    result depends on the order of the requests only, never on the wall clock.

    The weakest components, together carrying at most ``drop_fraction`` of the surface Stokes
    drift, are dropped (`wave_kinematics.WaveField.strongest`: the prediction moves by about
    that fraction; a cut on the variance, used before 2026-12-20, dropped 6% of the Stokes
    drift of a narrow 14-s swell and predicted its bias 6% low, docs/correction.md), and so
    are those a propelled platform would ride (encounter factor |gamma_p| >
    ``max_encounter_factor``, eq. 62); the variance fraction dropped for the latter is in
    ``dropped_variance_fraction``.
    """

    def __init__(self, n_directions=36, depth_step=0.5, heading_step=5.0, cache_size=64,
                 drop_fraction=1e-4, max_encounter_factor=10.0, g=GRAVITY):
        self.n_directions = int(n_directions)
        self.depth_step = float(depth_step)
        self.heading_step = float(heading_step)
        self.cache_size = int(cache_size)
        self.drop_fraction = float(drop_fraction)
        self.max_encounter_factor = float(max_encounter_factor)
        self.g = g
        self.spectrum = None
        self.spectrum_id = 0
        self.dropped_variance_fraction = 0.0
        self.n_predictions = 0
        self._cache = OrderedDict()
        self._pending = {}  # key -> Future, for predict_nowait
        self._latest = {}  # head key -> the latest prediction (a stand-in while a new one runs)

    # -- spectrum ------------------------------------------------------------------------

    def set_spectrum(self, frequency, energy, a1, b1, a2=None, b2=None, tail_to_hz=None):
        """Install a spectrum given as per-frequency moments; returns the new spectrum id.
        ``tail_to_hz``: fill the bins above the last valid frequency up to it with an f^-5
        tail (`spectra.extend_tail`: a subsurface platform's spectrum stops where its heave
        does, the biases near the surface do not)."""
        if tail_to_hz is not None:
            frequency, energy, a1, b1, a2, b2 = extend_tail(frequency, energy, a1, b1, a2, b2, f_to=tail_to_hz)
        return self.set_directional(spectrum_from_moments(frequency, energy, a1, b1, a2, b2,
                                                          self.n_directions))

    def set_directional(self, spectrum):
        if not isinstance(spectrum, DirectionalSpectrum):
            raise TypeError('spectrum must be a DirectionalSpectrum')
        self.spectrum = spectrum
        self.spectrum_id += 1
        self._cache.clear()  # entries of older spectra are never used again
        self._pending.clear()
        return self.spectrum_id

    # -- prediction ----------------------------------------------------------------------

    def rounded(self, state):
        """(depth bucket, heading, propulsion, water depth): the cache key part of ``state``."""
        depth = int(round(max(0.0, float(state.depth)) / self.depth_step))
        heading = float(np.mod(round(float(state.heading) / self.heading_step) * self.heading_step, 360.0))
        propulsion = round(float(state.propulsion) / 0.05) * 0.05
        wd = None
        if state.water_depth is not None and np.isfinite(state.water_depth) and state.water_depth > 0:
            wd = round(float(state.water_depth), 1)
        return depth, heading, propulsion, wd

    def _key(self, head, state):
        depth, heading, propulsion, wd = self.rounded(state)
        return (self.spectrum_id, _head_key(head), depth, heading, _tilt_key(state.tilt), propulsion, wd,
                state.vertical_path)

    def _compute(self, head, state):
        _, heading, propulsion, wd = self.rounded(state)
        platform = Platform(depth=max(0.0, float(state.depth)), tilt=state.tilt, propulsion=propulsion, heading=heading,
                            vertical_path=state.vertical_path)
        field = self._wavefield(platform, wd)
        self.n_predictions += 1
        return None if field is None else predict(field, platform, head, attitude_corrected=True)

    def _store(self, key, result, head):
        self._cache[key] = result
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        if result is not None:
            self._latest[_head_key(head)] = result

    def predict(self, head, state):
        """`BiasProfile` for ``head`` (an `ADCPHead`, body frame) and ``state`` (`PlatformState`), or None."""
        if self.spectrum is None:
            return None
        key = self._key(head, state)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        result = self._compute(head, state)
        self._store(key, result, head)
        return result

    def predict_nowait(self, head, state, pool):
        """Like `predict`, but a prediction not yet cached is computed on ``pool`` (a
        concurrent.futures executor) while the caller gets the latest prediction for the same
        head; the first prediction of a head, which has none, is waited for. Returns
        (profile, fresh): fresh is False for such a stand-in. The cache is only touched from
        the calling thread.
        """
        if self.spectrum is None:
            return None, False
        key = self._key(head, state)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key], True
        fut = self._pending.get(key)
        if fut is None:
            fut = self._pending[key] = pool.submit(self._compute, head, state)
        standin = self._latest.get(_head_key(head))
        if fut.done() or standin is None:
            # with no earlier prediction for this head to stand in (the first one), wait for it
            del self._pending[key]
            result = fut.result()
            self._store(key, result, head)
            return result, True
        return standin, False

    def computing(self):
        """True while a prediction submitted by `predict_nowait` is still running."""
        return any(not fut.done() for fut in list(self._pending.values()))

    def _wavefield(self, platform, water_depth):
        spec = self.spectrum
        var = spec.variance_per_cell()
        total = var.sum()
        if not total > 0:
            return None
        field = spec.to_wavefield(depth=water_depth, g=self.g, phases=None, rng=0).strongest(self.drop_fraction)
        # drop the components a propelled platform rides (u_p . k_hat ~ c_ph)
        up = platform.propulsion_vector
        up_k = field.k_hat @ up
        omega_e = field.omega - field.k * up_k
        with np.errstate(divide='ignore'):
            gp = np.abs(field.omega / omega_e)
        keep = np.isfinite(gp) & (gp <= self.max_encounter_factor)
        a2 = field.amplitude ** 2
        self.dropped_variance_fraction = float(a2[~keep].sum() / a2.sum()) if a2.sum() > 0 else 0.0
        if not np.any(keep):
            return None
        if not np.all(keep):
            field = type(field)(field.amplitude[keep], field.omega[keep], field.direction[keep],
                                field.phase[keep], field.depth, field.g)
        return field

    def stokes_drift(self, z, water_depth=None):
        """Eulerian-frame Stokes drift (east, north) of the spectrum at heights z (eq. 72), or None."""
        if self.spectrum is None:
            return None
        return self.spectrum.stokes_drift(z, depth=water_depth, g=self.g)


def prediction_uncertainty(bias, spectrum_error, gamma_std=None, tilt=None):
    """Per-cell 1-sigma uncertainty (n_cells, 2) (m/s, of u and of v) of a predicted
    `BiasProfile` from the spectrum's uncertainty, or None when it is not known.

    ``spectrum_error`` = (rel, sigma_theta): the relative error of the Stokes-weighted
    spectrum (every bias scales with U_S0 = a^2 omega k, Table 1) and the error (rad) of its
    mean direction; ``gamma_std`` the error of the estimated tilt response, which scales the
    sweeping and frame-rotation terms (Table 1) relative to |gamma|. The three are taken as
    independent: sigma^2 = (rel |total|)^2 + (sigma_theta |total|)^2 + (gamma_std / |gamma|
    |sweep + rotation|)^2, the same for u and v (a direction error turns the bias vector).
    """
    if spectrum_error is None:
        return None
    rel, s_theta = spectrum_error
    total = np.linalg.norm(bias.total[:, :2], axis=1)
    var = (rel ** 2 + s_theta ** 2) * total ** 2
    if gamma_std is not None and np.isfinite(gamma_std) and tilt is not None:
        g = nominal_gamma(tilt)
        if abs(g) > 1e-6:
            tilt_part = np.linalg.norm((bias.sweep + bias.rotation)[:, :2], axis=1)
            var = var + (gamma_std / abs(g) * tilt_part) ** 2
    sigma = np.sqrt(var)
    return np.stack([sigma, sigma], axis=1)
