"""Directional wave spectrum from the platform's own wave motion (no ROS).

`SpectrumEstimator` collects the wave displacement of the platform (east, north, up; m) and,
once a window of ``window_s`` is full and then every ``update_s``, estimates the spectrum of
the surface elevation by the "xyz" (displacement) method of Datawell directional buoys and
the SWIFT drifters:

- Welch cross-spectra (Hann segments of ``segment_s``, 50% overlap, the mean of each removed,
  scaled as scipy.signal.csd) of the three displacements (and the tilt) resampled onto a
  uniform grid at ``sample_rate``;
- the known response of the motion filter that produced the displacements
  (``motion_response(f) -> (H_horizontal, H_vertical)``, e.g. `wave_ahrs.WaveAHRS.motion_response`)
  is divided out: ``P_ij / (conj(H_i) H_j)``;
- a platform at depth z0 = -``platform_depth`` moves with the orbital excursion, vertically
  ``a Fs(k, z0) sin(phi)`` and horizontally ``a Fc(k, z0) cos(phi) k_hat``
  (`wave_kinematics.depth_profiles`), so the surface elevation spectrum is
  ``S(f) = C_zz / Fs^2``; frequencies where Fs (or the motion filter's response) falls below
  ``noise_floor`` are cut (NaN). A platform that keeps to the isobar through its depth
  (``vertical_path='isobar'``: a vehicle holding its depth on a pressure sensor, a float
  ballasted to an isobar; `platform.VERTICAL_PATHS`) heaves ``a Fp(k, z0) sin(phi)`` instead,
  Fp = cosh k(z0+H) / cosh kH, and its vertical response Fz = Fp replaces Fs wherever the
  heave is converted (the energy, the check factor, the noise floor, the encounter mapping);
  the horizontal excursion and the tilt response are those of either path (docs/spectrum.md,
  "The vertical path"). The two are one in deep water and at the surface;
- the first five Fourier coefficients of the directional distribution in the convention of
  docs/interfaces.md (theta NDBC: clockwise from North, where the waves come FROM)::

      a1 = Im P_zN / sqrt(C_zz (C_EE + C_NN)),   b1 = Im P_zE / sqrt(C_zz (C_EE + C_NN)),
      a2 = (C_NN - C_EE) / (C_EE + C_NN),        b2 = 2 C_EN / (C_EE + C_NN),

  with ``P_xy = conj(X) Y`` (scipy's csd). Why: a wave from theta travels along
  k_hat = (-sin theta, -cos theta); its horizontal velocity is in phase with the elevation
  along k_hat, so ``<z u> = -omega Im P_zx`` is positive along k_hat and
  ``(Im P_zE, Im P_zN)`` points where the waves come from, (sin theta, cos theta). The
  normalisation by the measured horizontal variance makes a1, b1, a2, b2 independent of
  Fc / Fs;
- the horizontal source (``horizontal``): ``'displacement'`` (the xyz method above),
  ``'velocity'`` (a horizontal velocity stream such as GPS, divided by i omega; its own
  time base is resampled onto the grid) or ``'tilt'`` (the pitch-roll-heave method: the
  tilt vector tau = gamma k (Fs / Fc) x of eq. (22) stands in for the displacement, scaled
  by ``gamma_prior``; only the phase of gamma matters for the moments, but its sign flips
  the directions);
- per frequency: mean direction ``atan2(b1, a1)``, spread ``sqrt(2 (1 - r1))``
  (r1 = hypot(a1, b1), Kuik et al. 1988), check factor ``sqrt((C_EE + C_NN) / C_zz) Fz / Fc``
  (Fz = Fs, or Fp on the isobar; 1 for linear waves followed by a Lagrangian platform);
- confidence: every quantity is also computed with each Welch segment left out in turn and
  its jackknife standard error reported (``energy_std``, ``a1_std`` .. ``b2_std``,
  ``hs_std``, ``gamma_std``); the half-overlapping segments are not independent, so these
  are approximate (test_wave_spectrum checks the Hs error against the scatter over
  independent windows);
- bulk: Hs = 4 sqrt(m0), Tp (parabolic interpolation of the spectral peak), peak direction,
  energy-weighted mean direction and spread, mean check factor, and a quality score;
- the tilt response (docs/spectrum.md): when the platform's tilt is given (the horizontal
  projection tau of its up axis per unit vertical), eq. (22) says tau = gamma k (Fs / Fc) x
  for each wave, whatever its direction, so per frequency
  ``gamma(f) = (sum_j P_{x_j tau_j} / sum_j P_{x_j x_j}) Fc / (k Fs)`` (the H1 transfer
  function from the horizontal excursion to the tilt; complex: a phase-shifted response;
  engineering convention, as `platform.Platform` reads a numeric gamma), with its
  magnitude-squared coherence; the band value weights gamma(f) by S(f) f^3 (the weight of
  the Stokes drift, which all the biases scale with) times the coherence;
- the directional distribution D(f, theta) from a1, b1, a2, b2 averaged over ``smooth_bins``
  neighbouring frequencies (`smooth_moments`; the published moments stay per bin), by
  `directional_distribution`: Shannon maximum entropy by default, Lygre-Krogstad, weighted
  DFM or cos-2s;
- surface Stokes drift and its profile (eq. 72) from S(f, theta) = S(f) D(f, theta). The
  Stokes drift weights the spectrum by f^3, so frequencies cut between the last valid one
  and ``stokes_tail_hz`` (default ``f_max``; a deep platform loses the high frequencies to
  the depth attenuation) are filled with an f^-5 tail whose level is the median of f^5 S
  over the upper half of the valid bins above the peak (at least three), with a cos-2s
  distribution of their mean direction and spread. The tail beyond ``stokes_tail_hz`` is
  not included;
- quality flags: ``short_window``, ``gaps``, ``no_valid_band``, ``check_factor`` (mean check
  factor off 1 by more than 0.2), ``low_coherence`` (the tilt response's band coherence
  below ``min_coherence``), ``motion_too_small`` (Hs below ``min_hs``); the node adds
  ``clipped`` (`clipped_samples`: a flat-topped, saturated IMU in the window).

A self-propelled platform meets the waves at the encounter frequency ``omega - k . u_p``, not
at their own, and its horizontal excursion is amplified by gamma_p (eq. 62). Given
``propulsion`` (the speed through the water), the estimate maps each measured bin back to
intrinsic frequencies direction by direction (`_encounter_remap`; docs/spectrum.md, "The
mapping, per direction"). Limitation: following waves on both sides of the fold of
omega_e(omega) (g / (4 pi u_k)) meet the platform at the same encounter frequency and cannot
be told apart; they are all put on the lower branch.
"""
from dataclasses import dataclass, field
import math

import numpy as np
from scipy import signal

from .dispersion import GRAVITY, group_speed, wavenumber
from .platform import check_vertical_path
from .spectra import DirectionalSpectrum, cos2s_spreading
from .wave_kinematics import depth_profiles

__all__ = ['SpectrumEstimator', 'WaveSpectrumEstimate', 'attitude_tilt', 'clipped_samples',
           'directional_distribution', 'estimate_spectrum', 'fourier_direction', 'maximum_entropy_distribution']


def fourier_direction(a1, b1):
    """Mean direction (deg, NDBC, coming from) and spread (deg) of first-order moments."""
    a1 = np.asarray(a1, dtype=float)
    b1 = np.asarray(b1, dtype=float)
    direction = np.mod(np.rad2deg(np.arctan2(b1, a1)), 360.0)
    r1 = np.minimum(np.hypot(a1, b1), 1.0)
    spread = np.rad2deg(np.sqrt(2.0 * (1.0 - r1)))
    return direction, spread


@dataclass
class WaveSpectrumEstimate:
    """One spectrum estimate. Per-frequency arrays have NaN where the frequency was cut."""
    time: float  # s, the last sample of the window
    window_s: float
    n_samples: int
    frequency: np.ndarray  # Hz
    energy: np.ndarray  # m^2/Hz, surface elevation
    a1: np.ndarray
    b1: np.ndarray
    a2: np.ndarray
    b2: np.ndarray
    direction: np.ndarray  # deg, coming from, clockwise from North
    spread: np.ndarray  # deg
    check: np.ndarray
    valid: np.ndarray  # bool
    hs: float  # m
    tp: float  # s
    peak_direction: float  # deg
    mean_direction: float  # deg
    spread_deg: float  # deg
    check_factor: float
    stokes_surface: np.ndarray  # (2,) m/s, east, north
    directional: object  # DirectionalSpectrum over the valid frequencies (or None)
    quality: float  # 0 (useless) .. 1
    flags: list = field(default_factory=list)
    water_depth: float = None
    # jackknife standard errors (leave one Welch segment out), per frequency and of Hs
    energy_std: np.ndarray = None
    a1_std: np.ndarray = None
    b1_std: np.ndarray = None
    a2_std: np.ndarray = None
    b2_std: np.ndarray = None
    hs_std: float = math.nan
    # tilt response (eq. 22) when the tilt was given: band average, per frequency, coherence
    gamma: complex = complex('nan')
    gamma_std: float = math.nan
    gamma_f: np.ndarray = None
    coherence: np.ndarray = None  # magnitude-squared, tilt vs horizontal displacement
    gamma_coherence: float = math.nan  # its band average (the weights of gamma)
    directional_method: str = 'mem'
    horizontal: str = 'displacement'
    n_segments: int = 0
    vertical_path: str = 'material'  # the surface through its depth the platform follows (Fz = Fs or Fp)

    def stokes_profile(self, z):
        """Stokes drift (east, north) (m/s) at heights ``z`` (m, <= 0), eq. (72)."""
        z = np.asarray(z, dtype=float)
        if self.directional is None:
            return np.full(z.shape + (2,), np.nan)
        return self.directional.stokes_drift(z, depth=self.water_depth)


class SpectrumEstimator:
    """Windowed directional wave spectrum of the platform's wave displacement.

    ``window_s`` (600) of data per estimate, a new one every ``update_s`` (60);
    ``f_min``/``f_max`` (Hz) the band of the bulk parameters; ``platform_depth`` (m, positive
    down) and ``water_depth`` (m, None = deep) set the orbital transfer functions;
    ``segment_s`` the Welch segment (default ``window_s / 5``); ``sample_rate`` (Hz) the
    uniform grid the samples are interpolated onto; ``noise_floor`` the smallest transfer
    function kept; ``max_gap_s`` a longer gap between samples starts a new window;
    ``motion_response`` an optional callable ``f -> (H_horizontal, H_vertical)`` (complex) of
    the filter that produced the displacements; ``n_directions`` the direction grid of the
    rebuilt directional spectrum; ``vertical_path`` ('material' or 'isobar',
    `platform.VERTICAL_PATHS`) the surface through its depth the platform follows, which sets
    its vertical response (Fs or Fp; they differ in finite depth below the surface only). See
    the module docstring.

    >>> SpectrumEstimator(platform_depth=10.0, water_depth=30.0, vertical_path='isobar').vertical_path
    'isobar'
    """

    def __init__(self, window_s=1200.0, update_s=60.0, f_min=0.04, f_max=0.5, platform_depth=0.0,
                 water_depth=None, segment_s=None, sample_rate=2.0, noise_floor=0.1, max_gap_s=2.0,
                 motion_response=None, n_directions=72, stokes_tail_hz=None, gravity=GRAVITY,
                 directional_method='mem', horizontal='displacement', gamma_prior=-1.0, min_coherence=0.5,
                 min_hs=0.05, propulsion=None, smooth_bins=5, vertical_path='material'):
        for name, v in dict(window_s=window_s, update_s=update_s, f_max=f_max, sample_rate=sample_rate,
                            noise_floor=noise_floor, max_gap_s=max_gap_s, gravity=gravity).items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be a positive number, not {v!r}')
        if not (math.isfinite(f_min) and 0 <= f_min < f_max):
            raise ValueError('need 0 <= f_min < f_max')
        if not (math.isfinite(platform_depth) and platform_depth >= 0):
            raise ValueError('platform_depth must be >= 0 (m, positive down)')
        if water_depth is not None and (water_depth == 0 or water_depth == float('inf')):
            water_depth = None  # deep water
        if water_depth is not None and not (math.isfinite(water_depth) and water_depth > 0):
            raise ValueError('water_depth must be positive (or None / 0 for deep water)')
        if water_depth is not None and water_depth <= platform_depth:
            raise ValueError('the platform must be above the bottom (platform_depth < water_depth)')
        if f_max > sample_rate / 2:
            raise ValueError('f_max must not exceed the Nyquist frequency sample_rate / 2')
        if directional_method not in DIRECTIONAL_METHODS:
            raise ValueError(f'directional_method must be one of {DIRECTIONAL_METHODS}, not {directional_method!r}')
        if horizontal not in HORIZONTAL:
            raise ValueError(f'horizontal must be one of {HORIZONTAL}, not {horizontal!r}')
        if horizontal == 'tilt' and not abs(complex(gamma_prior)) > 1e-6:
            raise ValueError("horizontal='tilt' (pitch-roll-heave) needs gamma_prior != 0")
        if not (0.0 <= min_coherence <= 1.0):
            raise ValueError('min_coherence must lie in [0, 1]')
        if not (math.isfinite(min_hs) and min_hs >= 0):
            raise ValueError('min_hs must be >= 0')
        check_vertical_path(vertical_path)
        self.window_s = float(window_s)
        self.update_s = float(update_s)
        self.f_min = float(f_min)
        self.f_max = float(f_max)
        self.platform_depth = float(platform_depth)
        self.water_depth = None if water_depth is None else float(water_depth)
        self.segment_s = float(segment_s) if segment_s else self.window_s / 5.0
        if not 0 < self.segment_s <= self.window_s:
            raise ValueError('segment_s must lie in (0, window_s]')
        if self.segment_s * f_max < 2:
            raise ValueError('segment_s too short for the band (need segment_s * f_max >= 2)')
        self.sample_rate = float(sample_rate)
        self.noise_floor = float(noise_floor)
        self.max_gap_s = float(max_gap_s)
        self.motion_response = motion_response
        self.n_directions = int(n_directions)
        self.stokes_tail_hz = float(stokes_tail_hz) if stokes_tail_hz else self.f_max
        self.g = float(gravity)
        self.directional_method = directional_method
        self.horizontal = horizontal
        self.gamma_prior = complex(gamma_prior)
        self.min_coherence = float(min_coherence)
        self.min_hs = float(min_hs)
        self.propulsion = propulsion  # (east, north) m/s through the water, or None; may be updated
        self.smooth_bins = int(smooth_bins)
        self.vertical_path = vertical_path
        self.resets = 0
        self._cap = 4096
        self._t = np.empty(self._cap)
        self._x = np.full((self._cap, 5), np.nan)  # east, north, up, tilt east, tilt north
        self._n = 0
        self._last_estimate = None
        self._vt = []  # horizontal velocity stream (horizontal='velocity'): times, (east, north)
        self._vv = []

    # --- data -------------------------------------------------------------------------

    def reset(self):
        """Forget the collected samples (a new window starts with the next sample)."""
        self._n = 0
        self._last_estimate = None
        self.resets += 1

    def append(self, t, east, north, up, tilt_east=math.nan, tilt_north=math.nan):
        """Add samples (scalars or arrays) at increasing times ``t`` (s): the wave
        displacement (m) and, optionally, the tilt of the platform's up axis (its horizontal
        projection per unit vertical, east and north), for the tilt response.

        Raises ValueError for non-finite displacements or times that do not increase
        (nothing of that call is kept); a NaN tilt means not measured. A gap longer than
        ``max_gap_s`` starts a new window (`resets`).
        """
        if isinstance(t, (int, float)) and all(isinstance(v, (int, float))
                                               for v in (east, north, up, tilt_east, tilt_north)):
            return self._append_one(float(t), float(east), float(north), float(up), float(tilt_east),
                                    float(tilt_north))
        t = np.atleast_1d(np.asarray(t, dtype=float))
        x = np.stack([np.broadcast_to(np.asarray(v, dtype=float), t.shape)
                      for v in (east, north, up, tilt_east, tilt_north)], axis=1)
        if x.shape[0] != t.size:
            raise ValueError('t, east, north, up must have the same length')
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x[:, :3]))):
            raise ValueError('non-finite motion sample')
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise ValueError('sample times must increase')
        if self._n and t[0] <= self._t[self._n - 1]:
            raise ValueError(f'sample time {t[0]} does not increase (last {self._t[self._n - 1]})')
        gaps = np.flatnonzero(np.diff(np.r_[self._t[self._n - 1] if self._n else t[0], t]) > self.max_gap_s)
        if gaps.size:
            self.reset()
            t, x = t[gaps[-1]:], x[gaps[-1]:]
        self._reserve(t.size)
        self._t[self._n:self._n + t.size] = t
        self._x[self._n:self._n + t.size] = x
        self._n += t.size

    def _append_one(self, t, e, n, u, te, tn):
        if not math.isfinite(t + e + n + u):
            raise ValueError('non-finite motion sample')
        if self._n:
            last = self._t[self._n - 1]
            if t <= last:
                raise ValueError(f'sample time {t} does not increase (last {last})')
            if t - last > self.max_gap_s:
                self.reset()
        if self._n >= self._cap:
            self._reserve(1)
        i = self._n
        self._t[i] = t
        self._x[i, 0] = e
        self._x[i, 1] = n
        self._x[i, 2] = u
        self._x[i, 3] = te
        self._x[i, 4] = tn
        self._n = i + 1

    def append_velocity(self, t, east, north):
        """Add one horizontal velocity sample (m/s, e.g. GPS) for ``horizontal='velocity'``.
        Samples older than the window are dropped; times must increase."""
        t, east, north = float(t), float(east), float(north)
        if not math.isfinite(t + east + north):
            raise ValueError('non-finite velocity sample')
        if self._vt and t <= self._vt[-1]:
            raise ValueError(f'velocity time {t} does not increase (last {self._vt[-1]})')
        self._vt.append(t)
        self._vv.append((east, north))
        if len(self._vt) > 64 and self._vt[0] < t - 1.2 * self.window_s - 10.0:
            k = int(np.searchsorted(self._vt, t - 1.1 * self.window_s - 5.0))
            del self._vt[:k]
            del self._vv[:k]

    def _reserve(self, k):
        if self._n + k <= self._cap:
            return
        # drop what is older than one window (plus a margin) before growing
        if self._n:
            keep = self._t[:self._n] >= self._t[self._n - 1] - 1.1 * self.window_s - 1.0
            first = int(np.argmax(keep))
            if first:
                m = self._n - first
                self._t[:m] = self._t[first:self._n]
                self._x[:m] = self._x[first:self._n]
                self._n = m
        if self._n + k > self._cap:
            self._cap = max(2 * self._cap, self._n + k)
            t, x = self._t, self._x
            self._t = np.empty(self._cap)
            self._x = np.full((self._cap, 5), np.nan)
            self._t[:self._n] = t[:self._n]
            self._x[:self._n] = x[:self._n]

    @property
    def span(self):
        """Seconds covered by the collected samples."""
        return float(self._t[self._n - 1] - self._t[0]) if self._n > 1 else 0.0

    @property
    def last_time(self):
        return float(self._t[self._n - 1]) if self._n else None

    def ready(self):
        """True when a window is full and an estimate is due."""
        if self.span < self.window_s:
            return False
        return self._last_estimate is None or self.last_time - self._last_estimate >= self.update_s - 1e-9

    def snapshot(self):
        """(t, x (n, 5), velocity, propulsion) copies of the current window for `compute`,
        and mark the estimate as done (for a worker)."""
        t_end = self._t[self._n - 1]
        first = int(np.searchsorted(self._t[:self._n], t_end - self.window_s - 1e-9))
        first = max(first - 1, 0)
        self._last_estimate = float(t_end)
        velocity = None
        if self._vt:
            velocity = (np.array(self._vt), np.array(self._vv, dtype=float).reshape(-1, 2))
        propulsion = None if self.propulsion is None else np.array(self.propulsion, dtype=float)
        return self._t[first:self._n].copy(), self._x[first:self._n].copy(), velocity, propulsion

    def estimate(self):
        """Estimate from the current window now (see `ready`); returns a `WaveSpectrumEstimate`."""
        if self._n < 2:
            raise ValueError('no data')
        return self.compute(*self.snapshot())

    # --- the estimate -----------------------------------------------------------------

    def compute(self, t, x, velocity=None, propulsion=None):
        """A `WaveSpectrumEstimate` from samples ``t`` (n,), ``x`` (n, 3) (east, north, up)
        or (n, 5) (plus the tilt east, north; NaN: not measured), the optional velocity
        stream (t_v, v (m, 2)) and through-the-water velocity (east, north).

        Pure: uses only the configuration, so it can run in a worker thread."""
        x = np.asarray(x, dtype=float)
        tilt = x[:, 3:5] if x.shape[1] >= 5 and np.all(np.isfinite(x[:, 3:5])) else None
        return estimate_spectrum(t, x[:, :3], tilt=tilt, velocity=velocity, window_s=self.window_s,
                                 f_min=self.f_min, f_max=self.f_max,
                                 platform_depth=self.platform_depth, water_depth=self.water_depth,
                                 segment_s=self.segment_s, sample_rate=self.sample_rate,
                                 noise_floor=self.noise_floor, motion_response=self.motion_response,
                                 n_directions=self.n_directions, stokes_tail_hz=self.stokes_tail_hz,
                                 gravity=self.g, directional_method=self.directional_method,
                                 horizontal=self.horizontal, gamma_prior=self.gamma_prior,
                                 min_coherence=self.min_coherence, min_hs=self.min_hs, propulsion=propulsion,
                                 smooth_bins=self.smooth_bins, vertical_path=self.vertical_path)


HORIZONTAL = ('displacement', 'velocity', 'tilt')
DIRECTIONAL_METHODS = ('mem', 'mem_lk', 'dfm', 'cos2s')


def directional_distribution(a1, b1, a2, b2, direction, method='mem'):
    """D(theta) (1/deg) on the grid ``direction`` (deg, NDBC) from the first five Fourier
    coefficients, one row per frequency (arrays of shape (nf,) -> (nf, nd)).

    - ``'mem'``: the maximum entropy method in Shannon's sense (Kobune and Hashimoto 1986):
      of all distributions whose first two harmonics are the measured ones, the one of
      largest entropy -int D ln D, which is D = exp(l0 + l1 cos + l2 sin + l3 cos 2 + l4 sin 2);
      the four multipliers are found by Newton's method per frequency
      (`maximum_entropy_distribution`). Unimodal for a unimodal sea, resolves two systems.
    - ``'mem_lk'``: the maximum entropy method of Lygre and Krogstad (1986), which maximises
      Burg's entropy int ln D (an AR(2) form): with c1 = a1 + i b1, c2 = a2 + i b2,
      phi1 = (c1 - c2 conj(c1)) / (1 - |c1|^2), phi2 = c2 - c1 phi1,
      D = (1 - phi1 conj(c1) - phi2 conj(c2)) / (2 pi |1 - phi1 e^{-i theta} - phi2 e^{-2 i theta}|^2).
      Sharp, but it splits a single cos-2s peak into two (e.g. +-17 deg for a 20 deg spread).
    - ``'dfm'``: the weighted direct Fourier method (Longuet-Higgins et al. 1963),
      D = (1 + 2 (2/3 (a1 cos + b1 sin) + 1/6 (a2 cos 2 + b2 sin 2))) / 2 pi: never negative
      for a physical distribution, but broad.
    - ``'cos2s'``: a cos-2s distribution with the mean direction and spread of (a1, b1).

    Each row is normalised on the grid (sum D dtheta = 1); rows with NaN input are NaN.
    """
    if method not in DIRECTIONAL_METHODS:
        raise ValueError(f'directional method must be one of {DIRECTIONAL_METHODS}, not {method!r}')
    a1, b1, a2, b2 = (np.atleast_1d(np.asarray(v, dtype=float))[:, None] for v in (a1, b1, a2, b2))
    direction = np.asarray(direction, dtype=float)
    th = np.deg2rad(direction)[None, :]
    bad = ~np.isfinite(a1 + b1 + a2 + b2)[:, 0]
    a1, b1, a2, b2 = (np.where(np.isfinite(v), v, 0.0) for v in (a1, b1, a2, b2))
    if method == 'mem':
        dens = maximum_entropy_distribution(a1[:, 0], b1[:, 0], a2[:, 0], b2[:, 0], direction)
    elif method == 'cos2s':
        d, s = fourier_direction(a1[:, 0], b1[:, 0])
        dens = np.stack([cos2s_spreading(direction, d[i], float(np.clip(s[i], 2.0, 80.0)))
                         for i in range(d.size)])
    elif method == 'dfm':
        dens = (1.0 + 2.0 * (2.0 / 3.0 * (a1 * np.cos(th) + b1 * np.sin(th))
                             + 1.0 / 6.0 * (a2 * np.cos(2 * th) + b2 * np.sin(2 * th)))) / (2 * np.pi)
    else:
        c1 = a1 + 1j * b1
        r1 = np.abs(c1)
        c1 = np.where(r1 > 0.999, c1 * 0.999 / np.maximum(r1, 1e-12), c1)  # keep 1 - |c1|^2 > 0
        c2 = a2 + 1j * b2
        phi1 = (c1 - c2 * np.conj(c1)) / (1.0 - np.abs(c1) ** 2)
        phi2 = c2 - c1 * phi1
        num = np.real(1.0 - phi1 * np.conj(c1) - phi2 * np.conj(c2))
        den = np.abs(1.0 - phi1 * np.exp(-1j * th) - phi2 * np.exp(-2j * th)) ** 2
        dens = np.abs(num) / (2 * np.pi * np.maximum(den, 1e-12))
    dens = np.maximum(dens, 0.0)
    step = 360.0 / direction.size if direction.size > 1 else 360.0
    total = dens.sum(axis=1, keepdims=True) * step
    dens = np.where(total > 0, dens / np.where(total > 0, total, 1.0), 1.0 / 360.0)
    dens[bad] = np.nan
    return dens


def maximum_entropy_distribution(a1, b1, a2, b2, direction, max_iterations=40, tolerance=1e-6,
                                 max_r1=0.995):
    """Shannon maximum entropy D(theta) (1/deg) with the given first two harmonics.

    D = exp(l . B(theta)) / Z with B = (cos, sin, cos 2, sin 2); Newton's method on the
    multipliers l (the Jacobian of the moments is the covariance of B under D), with
    step halving so the moment error never grows. Moments that no distribution has (noise:
    r1 above ``max_r1``, or a second harmonic inconsistent with the first) cannot be matched;
    a frequency whose error a halved step no longer reduces stops at the closest distribution
    it reached. Vectorised over frequencies: arrays (nf,) -> (nf, nd).
    """
    target = np.stack([np.asarray(v, dtype=float).ravel() for v in (a1, b1, a2, b2)], axis=1)  # (nf, 4)
    r1 = np.hypot(target[:, 0], target[:, 1])
    shrink = np.where(r1 > max_r1, max_r1 / np.maximum(r1, 1e-12), 1.0)
    target[:, :2] *= shrink[:, None]
    th = np.deg2rad(np.asarray(direction, dtype=float))
    B = np.stack([np.cos(th), np.sin(th), np.cos(2 * th), np.sin(2 * th)])  # (4, nd)
    lam = np.zeros_like(target)

    def state(lam, tgt):
        e = lam @ B
        w = np.exp(e - e.max(axis=1, keepdims=True))
        p = w / w.sum(axis=1, keepdims=True)  # probabilities on the grid
        m = p @ B.T
        return p, m, np.sum((m - tgt) ** 2, axis=1)

    p, m, err = state(lam, target)
    eye = 1e-10 * np.eye(4)
    stalled = np.zeros(lam.shape[0], bool)
    for _ in range(max_iterations):
        active = (err > tolerance ** 2) & ~stalled
        if not np.any(active):
            break
        J = np.einsum('fd,id,jd->fij', p[active], B, B) - m[active, :, None] * m[active, None, :] + eye
        try:
            step = np.linalg.solve(J, (target[active] - m[active])[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        alpha = np.ones(step.shape[0])
        improved = np.zeros(step.shape[0], bool)
        idx = np.flatnonzero(active)
        lam_a, tgt_a, err_a = lam[idx], target[idx], err[idx]
        trial = lam_a.copy()
        for _ in range(8):  # halve the step until the error decreases (the active rows only)
            trial = np.where(improved[:, None], trial, lam_a + alpha[:, None] * step)
            _, _, err_t = state(trial, tgt_a)
            improved |= err_t < err_a
            if np.all(improved):
                break
            alpha = np.where(improved, alpha, alpha / 2.0)
        # rows that cannot get closer (moments no distribution has) stop here
        stalled[idx[~improved]] = True
        lam[idx[improved]] = trial[improved]
        p_a, m_a, err_new = state(lam[idx], tgt_a)
        p[idx], m[idx], err[idx] = p_a, m_a, err_new
    step_deg = 360.0 / th.size if th.size > 1 else 360.0
    return p / step_deg


def attitude_tilt(R):
    """The tilt `estimate_spectrum` takes, from ENU <- body attitudes ``R`` (n, 3, 3): the
    horizontal projection of the body's up axis per unit vertical, (R[:, 0, 2] / R[:, 2, 2],
    R[:, 1, 2] / R[:, 2, 2]), shape (n, 2). (The spectrum node reads the same from each motion
    message's quaternion.)"""
    R = np.asarray(R, dtype=float)
    return np.stack([R[:, 0, 2] / R[:, 2, 2], R[:, 1, 2] / R[:, 2, 2]], axis=1)


def clipped_samples(values, min_run=3):
    """Number of flat-topped samples in ``values`` (n, m): runs of at least ``min_run``
    consecutive identical samples of one axis at that axis's largest magnitude (a
    saturated sensor holds its full-scale value). Zero for a sensor that never repeats
    its extreme."""
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    count = 0
    for col in v.T:
        col = col[np.isfinite(col)]
        if col.size < min_run:
            continue
        peak = float(np.max(np.abs(col)))
        if peak == 0.0:
            continue
        at = np.abs(col) == peak
        same = np.r_[False, col[1:] == col[:-1]]
        run = at & (same | np.r_[col[:-1] == col[1:], False])
        # run lengths of consecutive True
        edges = np.diff(np.r_[0, run.astype(np.int8), 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        lengths = ends - starts
        count += int(np.sum(lengths[lengths >= min_run]))
    return count


def _segments_fft(x, fs, nper):
    """Welch's segments (Hann, 50% overlap, mean removed) of the channels ``x`` (n, c):
    returns (f, X (nseg, c, nf), scale) with the one-sided density of a segment
    ``scale * conj(X_i) X_j`` (m^2/Hz for metres), as scipy.signal.welch scales it."""
    step = max(1, nper // 2)
    nseg = 1 + (x.shape[0] - nper) // step
    frames = np.lib.stride_tricks.sliding_window_view(x, nper, axis=0)[::step][:nseg]  # (nseg, c, nper)
    frames = frames - frames.mean(axis=2, keepdims=True)
    win = signal.get_window('hann', nper)
    X = np.fft.rfft(frames * win, axis=2)
    f = np.fft.rfftfreq(nper, 1.0 / fs)
    scale = np.full(f.size, 2.0 / (fs * np.sum(win ** 2)))
    scale[0] /= 2.0
    if nper % 2 == 0:
        scale[-1] /= 2.0
    return f, X, scale


def _jackknife_std(full, leave_one_out):
    """Jackknife standard error from the leave-one-segment-out estimates (axis 0).

    Welch's half-overlapping segments are not independent, so this is an approximation
    (slightly low)."""
    n = leave_one_out.shape[0]
    if n < 2:
        return np.full(np.shape(full), np.nan)
    with np.errstate(invalid='ignore'):
        return np.sqrt((n - 1) / n * np.sum(np.abs(leave_one_out - np.mean(leave_one_out, axis=0)) ** 2, axis=0))


def estimate_spectrum(t, xyz, tilt=None, window_s=None, f_min=0.04, f_max=0.5, platform_depth=0.0,
                      water_depth=None, segment_s=None, sample_rate=2.0, noise_floor=0.1, motion_response=None,
                      n_directions=72, stokes_tail_hz=None, gravity=GRAVITY, directional_method='mem',
                      horizontal='displacement', velocity=None, gamma_prior=-1.0, min_coherence=0.5,
                      min_hs=0.05, propulsion=None, smooth_bins=5, vertical_path='material'):
    """The directional wave spectrum from motion arrays (the last ``window_s`` of them).

    The estimate of `SpectrumEstimator`, which calls this function: on the same samples and
    settings the spectrum node's spectrum is this one, bit for bit (test/test_array_api.py).
    The method is in the module docstring and docs/spectrum.md.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times (s).
    xyz : array_like, shape (n, 3)
        The wave displacement of the platform (east, north, up; m).
    tilt : array_like, shape (n, 2), optional
        The horizontal projection of the platform's up axis per unit vertical (R[0, 2] /
        R[2, 2], R[1, 2] / R[2, 2] of the ENU <- body rotation), for the tilt response gamma.
    velocity : tuple, optional
        ``(t_v (m,), v (m, 2))``: the horizontal velocity (east, north; m/s, e.g. GPS) for
        ``horizontal='velocity'``.
    propulsion : array_like, shape (2,), optional
        The platform's through-the-water velocity (east, north; m/s) for the
        encounter-frequency correction.
    vertical_path : {'material', 'isobar'}
        The surface through its depth the platform follows (`platform.VERTICAL_PATHS`): its
        heave is a Fs(k, z0) sin(phi) on the material surface, a Fp(k, z0) sin(phi) on the
        isobar (a vehicle holding its depth on a pressure sensor). One in deep water and at
        the surface.
    window_s, f_min, f_max, platform_depth, ...
        As the spectrum node's parameters (docs/parameters.md, ``spectrum_node``).

    Returns
    -------
    WaveSpectrumEstimate
        Per frequency the energy and the directional moments a1, b1, a2, b2 with their
        jackknife errors, the direction and spread; Hs, Tp, the Stokes drift, gamma and the
        quality flags.

    Examples
    --------
    >>> import numpy as np
    >>> from wavebias_ros.wave_spectrum import estimate_spectrum
    >>> t = np.arange(0.0, 600.0, 0.5)                  # 10 min at 2 Hz
    >>> w = 2 * np.pi / 10.0                            # a 10 s wave of 1 m amplitude
    >>> xyz = np.stack([np.cos(w * t), 0 * t, np.sin(w * t)], axis=1)
    >>> e = estimate_spectrum(t, xyz)
    >>> round(e.hs, 2), float(1.0 / e.frequency[np.nanargmax(e.energy)])   # Hs = 4 sqrt(a^2 / 2)
    (2.83, 10.0)
    """
    if horizontal not in HORIZONTAL:
        raise ValueError(f'horizontal must be one of {HORIZONTAL}, not {horizontal!r}')
    if directional_method not in DIRECTIONAL_METHODS:
        raise ValueError(f'directional_method must be one of {DIRECTIONAL_METHODS}, not {directional_method!r}')
    check_vertical_path(vertical_path)
    isobar = vertical_path == 'isobar'
    t = np.asarray(t, dtype=float)
    xyz = np.asarray(xyz, dtype=float)
    t_end = float(t[-1])
    window_s = float(window_s or (t_end - t[0]))
    segment_s = float(segment_s or window_s / 5.0)
    fs = float(sample_rate)
    n = int(math.floor(window_s * fs + 1e-9))
    grid = t_end - (np.arange(n)[::-1]) / fs
    flags = []
    if grid[0] < t[0] - 1e-9:
        grid = grid[grid >= t[0] - 1e-9]
        flags.append('short_window')
    coverage, n_samples = _coverage(t, grid, fs, window_s)
    if tilt is not None:
        tilt = np.asarray(tilt, dtype=float)
        if tilt.shape != (t.size, 2) or not np.all(np.isfinite(tilt[t >= grid[0] - 1e-9])):
            tilt = None  # not given for every sample of the window
    if horizontal == 'tilt' and tilt is None:
        raise ValueError("horizontal='tilt' needs the tilt series")
    channels = [xyz[:, 2], xyz[:, 0], xyz[:, 1]]
    if tilt is not None:
        channels += [tilt[:, 0], tilt[:, 1]]
    xi = np.stack([np.interp(grid, t, c) for c in channels], axis=1)
    if horizontal == 'velocity':
        if velocity is None or len(velocity[0]) < 2:
            raise ValueError("horizontal='velocity' needs the velocity series")
        tv, v = np.asarray(velocity[0], dtype=float), np.asarray(velocity[1], dtype=float)
        cov_v, _ = _coverage(tv, grid, fs, window_s)
        if tv[0] > grid[0] + 1.0 / fs or tv[-1] < grid[-1] - 1.0 / fs:
            cov_v = min(cov_v, max(0.0, (min(tv[-1], grid[-1]) - max(tv[0], grid[0])) / window_s))
        coverage = min(coverage, cov_v)
        xi = np.concatenate([xi, np.stack([np.interp(grid, tv, v[:, c]) for c in range(2)], axis=1)], axis=1)
    if coverage < 0.99:
        flags.append('gaps')
    # channel indices: Z, the horizontal source (HE, HN), tilt (TE, TN)
    iz = 0
    ih = {'displacement': (1, 2), 'velocity': (xi.shape[1] - 2, xi.shape[1] - 1), 'tilt': (3, 4)}[horizontal]
    it = (3, 4) if (tilt is not None and horizontal != 'tilt') else None

    nper = max(8, int(round(segment_s * fs)))
    nper = min(nper, xi.shape[0])
    f, X, scale = _segments_fft(xi, fs, nper)
    nseg = X.shape[0]
    df = f[1] - f[0] if f.size > 1 else 1.0

    # the motion filter's response (at the measured frequencies)
    hh = np.ones_like(f, dtype=complex)
    hz = np.ones_like(f, dtype=complex)
    if motion_response is not None:
        hh, hz = (np.asarray(h, dtype=complex) * np.ones_like(f) for h in motion_response(f))
    if horizontal == 'tilt' and abs(complex(gamma_prior)) < 1e-6:
        raise ValueError("horizontal='tilt' needs a tilt response gamma_prior != 0")

    # cross-spectral sums over segments: the estimate and its leave-one-segment-out copies
    pairs = {}

    def spec(i, j):
        if (i, j) not in pairs:
            seg = np.conj(X[:, i]) * X[:, j] * scale  # (nseg, nf)
            total = seg.sum(axis=0)
            loo = (total[None] - seg) / max(nseg - 1, 1)
            pairs[(i, j)] = np.concatenate([(total / nseg)[None], loo], axis=0)  # (1 + nseg, nf)
        return pairs[(i, j)]

    z0 = -float(platform_depth)
    e_, n_ = ih
    omega_e = 2 * np.pi * f

    def orbital(omega):
        """k, Fc, Fs and the vertical response Fz (Fs on the material surface, Fp on the isobar)
        at the platform for radian frequencies ``omega`` (0 where omega <= 0)."""
        with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
            k = wavenumber(np.where(omega > 0, omega, 1.0), water_depth, gravity)
            fc, fsp, fpp = depth_profiles(k, z0, water_depth)
        pos = omega > 0
        fz = fpp if isobar else fsp
        return np.where(pos, k, 0.0), np.where(pos, fc, 0.0), np.where(pos, fsp, 0.0), np.where(pos, fz, 0.0)

    def moments(k, fc, fsp, fz, gp, jacobian):
        """Per-bin estimates (rows: the estimate, then leave-one-out) for waves of wavenumber k
        met by a platform whose excursion is gp Fc horizontally and Fz vertically (``fz``: Fs
        or Fp) and whose tilt is gamma a k Fs (eq. 22, relative to the slope of the material
        line whatever the path: ``fsp``)."""
        # the measured horizontal series over the platform's horizontal excursion
        with np.errstate(divide='ignore', invalid='ignore'):
            if horizontal == 'displacement':
                hx = hh
            elif horizontal == 'velocity':
                hx = 1j * omega_e
            else:
                hx = complex(gamma_prior) * k * fsp / (gp * fc)  # eq. (22)
            czz = np.real(spec(iz, iz)) / np.abs(hz) ** 2
            cee = np.real(spec(e_, e_)) / np.abs(hx) ** 2
            cnn = np.real(spec(n_, n_)) / np.abs(hx) ** 2
            cen = np.real(spec(e_, n_)) / np.abs(hx) ** 2
            pze = spec(iz, e_) / (np.conj(hz) * hx)
            pzn = spec(iz, n_) / (np.conj(hz) * hx)
            chh = cee + cnn
            norm = np.sqrt(czz * chh)
            out = dict(energy=czz / fz ** 2 * jacobian, a1=np.imag(pzn) / norm, b1=np.imag(pze) / norm,
                       a2=(cnn - cee) / chh, b2=2 * cen / chh, check=np.sqrt(chh / czz) * fz / (gp * fc))
            if it is not None:
                # tilt response: gamma(f) = (sum_j P_{x_j tau_j} / sum_j P_{x_j x_j}) gp Fc / (k Fs)
                pxt = spec(e_, it[0]) + spec(n_, it[1])
                pxx = np.real(spec(e_, e_) + spec(n_, n_))
                ptt = np.real(spec(it[0], it[0]) + spec(it[1], it[1]))
                out['gamma'] = pxt / pxx * hx * gp * fc / (k * fsp)
                out['coherence'] = np.abs(pxt) ** 2 / (pxx * ptt)
        return out

    def usable(f_wave, fc, fz):
        ok = (f_wave >= f_min) & (f_wave <= f_max) & (fz >= noise_floor) & (fc >= noise_floor)
        ok &= np.abs(hz) >= noise_floor
        if horizontal == 'displacement':
            ok &= np.abs(hh) >= noise_floor
        return ok & (np.real(spec(iz, iz))[0] > 0)

    k, fc, fsp, fz = orbital(omega_e)
    ones = np.ones_like(f)
    est = moments(k, fc, fsp, fz, ones, ones)
    valid = usable(f, fc, fz)
    up = None if propulsion is None else np.asarray(propulsion, dtype=float).reshape(2)
    if up is not None and np.hypot(*up) > 0:
        # a self-propelled platform meets the waves at omega_e = omega - k . u_p (eq. 62).
        # (1) S(f) and the moments: every measured (encounter) bin's variance is spread over
        # directions with D(theta) of its own moments, each direction's share is moved to its own
        # intrinsic frequency and divided by Fz^2 there, and the shares are summed on the grid
        # (`_encounter_remap`; docs/spectrum.md). The measured band reaches as far as the band
        # [f_min, f_max] of intrinsic frequencies is met, up to 0.9 Nyquist.
        speed = float(np.hypot(*up))
        f_lo, f_hi = _encounter_band(f_min, f_max, speed, water_depth, gravity, 0.45 * fs)
        measured = ((f >= f_lo) & (f <= f_hi) & (np.abs(hz) >= noise_floor) & (np.real(spec(iz, iz))[0] > 0))
        if horizontal == 'displacement':
            measured &= np.abs(hh) >= noise_floor
        with np.errstate(divide='ignore', invalid='ignore'):
            heave = np.real(spec(iz, iz)) / np.abs(hz) ** 2
        remap, valid_r = _encounter_remap(f, np.where(measured[None], heave, 0.0),
                                          {m: est[m] for m in ('a1', 'b1', 'a2', 'b2')}, measured, up,
                                          f_min, f_max, z0, water_depth, gravity, noise_floor,
                                          excursion_weighted=horizontal != 'tilt', vertical_path=vertical_path)
        # (2) gamma, the check factor and the coherence (ratios, not densities): each bin mapped with
        # its mean direction, its k, Fc, Fs, Fz and gamma_p there, and put back on the grid
        th = np.arctan2(est['b1'][0], est['a1'][0])  # coming from, clockwise from North
        u_k = -(up[0] * np.sin(th) + up[1] * np.cos(th))  # along k_hat = -(sin, cos)(theta)
        omega, ok = _intrinsic_frequency(omega_e, np.where(np.isfinite(u_k), u_k, 0.0), water_depth, gravity)
        k, fc, fsp, fz = orbital(omega)
        with np.errstate(divide='ignore', invalid='ignore'):
            gp = np.where(ok, omega / omega_e, 1.0)
            jac = np.where(ok, 1.0 - u_k / group_speed(np.where(ok, omega, 1.0), water_depth, gravity), 1.0)
        est = moments(k, fc, fsp, fz, gp, jac)
        valid_i = measured & ok & usable(omega / (2 * np.pi), fc, fz) & np.isfinite(u_k)
        est, _ = _regrid(est, omega / (2 * np.pi), valid_i, f, extend=True)
        est.update(remap)
        valid = valid_r & np.all([np.isfinite(est[m][0]) for m in ('check',)], axis=0)
        flags.append('encounter_corrected')

    energy_all, coh_all, g_all = est['energy'], est.get('coherence'), est.get('gamma')
    nanv = lambda v: np.where(valid, v, np.nan)  # noqa: E731
    stds = {name: nanv(_jackknife_std(est[name][0], est[name][1:])) for name in ('energy', 'a1', 'b1', 'a2', 'b2')}
    m0_all = np.sum(np.where(valid, np.nan_to_num(energy_all), 0.0), axis=1) * df
    hs_all = 4.0 * np.sqrt(np.maximum(m0_all, 0.0))
    hs_std = float(_jackknife_std(hs_all[0], hs_all[1:]))
    energy, a1, b1, a2, b2, check = (nanv(est[name][0]) for name in ('energy', 'a1', 'b1', 'a2', 'b2', 'check'))
    direction, spread = fourier_direction(a1, b1)
    direction, spread = nanv(direction), nanv(spread)

    gamma_f = coherence = np.full(f.size, np.nan)
    gamma, gamma_std, coh_band = complex('nan'), math.nan, math.nan
    if it is not None:
        gamma_f, coherence = nanv(g_all[0]), nanv(coh_all[0])
        # band average weighted as the biases weight the spectrum (Stokes drift: omega k S ~ f^3 S)
        # and by the coherence
        w_all = np.where(valid, energy * f ** 3, 0.0)[None] * np.where(valid, np.nan_to_num(coh_all), 0.0)
        with np.errstate(invalid='ignore', divide='ignore'):
            g_band = np.nansum(w_all * np.where(valid, g_all, 0.0), axis=1) / np.sum(w_all, axis=1)
        gamma = complex(g_band[0])
        gamma_std = float(_jackknife_std(g_band[0], g_band[1:]))
        we = np.where(valid, energy * f ** 3, 0.0)
        coh_band = float(np.sum(we * np.nan_to_num(coherence)) / np.sum(we)) if np.sum(we) > 0 else math.nan
        if not (coh_band >= min_coherence):
            flags.append('low_coherence')

    fv = f[valid]
    ev = energy[valid]
    hs = tp = peak_dir = mean_dir = spread_bulk = check_bulk = math.nan
    directional = None
    stokes = np.full(2, np.nan)
    if fv.size and np.sum(ev) > 0:
        m0 = float(np.sum(ev) * df)
        hs = 4.0 * math.sqrt(m0)
        ip = int(np.argmax(ev))
        fp = float(fv[ip])
        if 0 < ip < fv.size - 1 and fv[ip + 1] - fv[ip - 1] < 2.5 * df:
            y0, y1, y2 = ev[ip - 1], ev[ip], ev[ip + 1]
            den = y0 - 2 * y1 + y2
            if den < 0:
                fp = fp + 0.5 * df * (y0 - y2) / den
        tp = 1.0 / fp
        peak_dir = float(direction[valid][ip])
        w = ev / np.sum(ev)
        a1m, b1m = float(np.sum(w * a1[valid])), float(np.sum(w * b1[valid]))
        d, s = fourier_direction(a1m, b1m)
        mean_dir, spread_bulk = float(d), float(s)
        check_bulk = float(np.sum(w * check[valid]))
        directional = _directional(fv, ev, a1[valid], b1[valid], a2[valid], b2[valid], df, n_directions,
                                   stokes_tail_hz or f_max, directional_method, smooth_bins)
        stokes = directional.stokes_drift(0.0, depth=water_depth, g=gravity)
    if not (fv.size and np.sum(ev) > 0):
        flags.append('no_valid_band')
    elif hs < min_hs:
        flags.append('motion_too_small')
    quality = coverage
    if math.isfinite(check_bulk):
        dev = abs(check_bulk - 1.0)
        if dev > 0.2:
            flags.append('check_factor')
        quality *= max(0.0, 1.0 - dev)
    else:
        quality = 0.0
    if grid.size < n:
        quality *= grid.size / n
    if 'motion_too_small' in flags:
        quality *= 0.5
    return WaveSpectrumEstimate(t_end, window_s, n_samples, f, energy, a1, b1, a2, b2, direction, spread, check,
                                valid, hs, tp, peak_dir, mean_dir, spread_bulk, check_bulk, np.asarray(stokes),
                                directional, float(quality), flags, water_depth,
                                energy_std=stds['energy'], a1_std=stds['a1'], b1_std=stds['b1'], a2_std=stds['a2'],
                                b2_std=stds['b2'], hs_std=hs_std if math.isfinite(hs) else math.nan,
                                gamma=gamma, gamma_std=gamma_std, gamma_f=gamma_f, coherence=coherence,
                                gamma_coherence=coh_band, directional_method=directional_method,
                                horizontal=horizontal, n_segments=nseg, vertical_path=vertical_path)


def _intrinsic_frequency(omega_e, u_k, depth, g, iterations=60):
    """(omega, ok): the intrinsic radian frequency of waves met at ``omega_e`` by a platform
    moving at ``u_k`` along their direction of travel, omega - k(omega) u_k = omega_e (eq. 62),
    by bisection on the branch that joins omega_e at u_k = 0: omega in (0, omega_e] against
    the waves, in [omega_e, g / (2 u_k)] (where the deep-water group speed falls to u_k)
    with them. ``ok`` is False where that branch has no solution (following waves too slow
    to be met at omega_e) or where the group speed there is below 1.1 u_k (the encounter
    frequency no longer tells one wave from another)."""
    omega_e = np.asarray(omega_e, dtype=float)
    u_k = np.broadcast_to(np.asarray(u_k, dtype=float), omega_e.shape)
    pos = omega_e > 0
    with_waves = u_k > 0
    lo = np.where(with_waves, omega_e, 0.0)
    hi = np.where(with_waves, g / (2.0 * np.where(with_waves, u_k, 1.0)), omega_e)
    hi = np.maximum(hi, lo)

    def F(w):
        w = np.where(pos & (w > 0), w, 1e-9)
        return w - wavenumber(w, depth, g) * u_k - omega_e

    exists = pos & (F(hi) >= -1e-12 * omega_e)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        up = F(mid) > 0
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    omega = 0.5 * (lo + hi)
    w = np.where(exists & (omega > 0), omega, 1.0)
    ok = exists & (omega > 0) & (u_k < group_speed(w, depth, g) / 1.1)
    return np.where(ok, omega, np.nan), ok


def _encounter_band(f_min, f_max, speed, depth, g, f_limit):
    """The encounter frequencies (f_lo, f_hi) at which a platform moving at ``speed`` meets the
    intrinsic band [f_min, f_max] in any direction: f_e = f -+ k(f) u / 2 pi (waves from astern
    / from ahead), f_lo not below 0, f_hi not above ``f_limit``."""
    k_lo = wavenumber(2 * np.pi * max(f_min, 1e-3), depth, g)
    k_hi = wavenumber(2 * np.pi * f_max, depth, g)
    return max(0.0, f_min - k_lo * speed / (2 * np.pi)), min(f_limit, f_max + k_hi * speed / (2 * np.pi))


def _encounter_remap(f, heave, moments, measured, up, f_min, f_max, z0, depth, g, noise_floor,
                     n_directions=72, excursion_weighted=True, vertical_path='material'):
    """S(f) and a1, b1, a2, b2 at intrinsic frequencies from those measured at encounter
    frequencies by a platform moving at ``up`` (east, north; m/s) through the water.

    Each measured bin i (``heave``: the heave auto-spectrum with the motion filter divided
    out, rows = the estimate and its leave-one-out copies) holds the variance
    heave_i df of waves from every direction. Its share from direction theta_j is
    heave_i D_i(theta_j) dtheta df, D_i the maximum-entropy distribution of the bin's own
    moments (which it reproduces exactly). Those waves have the intrinsic frequency omega_ij
    of omega - k(omega) u_k(theta_j) = 2 pi f_i (eq. 62; u_k = u_p . k_hat(theta_j)) and a
    heave attenuated by Fz(k_ij, z0) (Fs on the material surface through the platform's depth,
    Fp on the isobar: ``vertical_path``): their surface variance heave_i D_ij dtheta df / Fz_ij^2
    is added to the intrinsic grid at f_ij = omega_ij / 2 pi (split linearly between the two
    nearest bins), and so are its cos theta, sin theta, cos 2 theta, sin 2 theta multiples.
    Then S = sum / df and a1 = sum cos / sum, ... Variance is conserved (no Jacobian needed:
    the shares are moved, not densities), and a spread sea's directions are each shifted by
    their own Doppler shift. Shares whose waves cannot be met at f_i (following waves with
    c_g < 1.1 u_k, `_intrinsic_frequency`), whose intrinsic frequency is outside [f_min,
    f_max], or whose Fz or Fc is below ``noise_floor`` are dropped. The directional
    distribution of a measured bin weights its directions by the platform's horizontal
    excursion, amplified by gamma_p = omega / omega_e (eq. 62) in the moments' cross-spectra;
    gamma_p cancels from the normalised moments when it is the same for the directions of a
    bin, and differs between them by a few percent at most for u_p << c (docs/spectrum.md).

    Returns (dict of energy, a1, b1, a2, b2 rows on ``f``, valid mask of ``f``).
    """
    nrow, nf = heave.shape
    df = f[1] - f[0] if f.size > 1 else 1.0
    dirs = np.arange(n_directions) * 360.0 / n_directions
    th = np.deg2rad(dirs)
    u_k = -(up[0] * np.sin(th) + up[1] * np.cos(th))  # along k_hat = -(sin, cos)(theta)
    idx = np.flatnonzero(measured)
    out = {m: np.full((nrow, nf), np.nan) for m in ('energy', 'a1', 'b1', 'a2', 'b2')}
    if idx.size == 0:
        return out, np.zeros(nf, bool)
    omega_e, u_k = np.broadcast_arrays(2 * np.pi * f[idx][:, None], u_k[None, :])
    omega, ok = _intrinsic_frequency(omega_e, u_k, depth, g)  # (ni, nd)
    w = np.where(ok, omega, 1.0)
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        k = wavenumber(w, depth, g)
        fc, fsp, fpp = depth_profiles(k, z0, depth)
    fz = fpp if vertical_path == 'isobar' else fsp  # the heave's response on the path the platform follows
    fi = w / (2 * np.pi)
    keep = ok & (fi >= f_min) & (fi <= f_max) & (fz >= noise_floor) & (fc >= noise_floor)
    pos = np.where(keep, (fi - f[0]) / df, 0.0)
    lo = np.clip(np.floor(pos).astype(int), 0, nf - 2) if nf > 1 else np.zeros_like(pos, int)
    frac = np.clip(pos - lo, 0.0, 1.0)
    measured_m = np.stack([np.nan_to_num(moments[m][:, idx]) for m in ('a1', 'b1', 'a2', 'b2')])  # (4, nrow, ni)
    # the horizontal series weights direction j by G_j = gamma_p Fc / Fz (its excursion over its heave):
    # a1 = sum H G cos / sqrt(sum H G^2), a2 = sum H G^2 cos 2 / sum H G^2 for the heave shares H. The
    # plain moments of H are found by correcting the target until the weighted moments of the
    # distribution match the measured ones (a fixed-point iteration; G = 1 for a drifting platform)
    G = np.ones_like(w) if not excursion_weighted else np.where(
        ok & (fz > 0), (w / np.maximum(omega_e, 1e-12)) * fc / np.where(fz > 0, fz, 1.0), 1.0)
    basis = (np.ones_like(th), np.cos(th), np.sin(th), np.cos(2 * th), np.sin(2 * th))
    target = measured_m.copy()
    for it in range(4 if excursion_weighted else 1):
        D = directional_distribution(*(v.ravel() for v in target), dirs, 'mem').reshape(nrow, idx.size, n_directions)
        D = D * (360.0 / n_directions)  # the share of each direction
        if it == 3 or not excursion_weighted:
            break
        g1, g2 = D * G[None], D * G[None] ** 2
        n1 = np.sqrt(np.sum(g2, axis=2))
        n2 = np.sum(g2, axis=2)
        with np.errstate(divide='ignore', invalid='ignore'):
            weighted = np.stack([g1 @ basis[1] / n1, g1 @ basis[2] / n1, g2 @ basis[3] / n2, g2 @ basis[4] / n2])
        target = np.nan_to_num(target + (measured_m - weighted))
    share = np.where(keep[None], np.nan_to_num(heave[:, idx])[:, :, None] * D * df
                     / np.where(keep, fz, 1.0)[None] ** 2, 0.0)  # (nrow, ni, nd) variance
    sums = np.zeros((5, nrow, nf))
    for c, b in enumerate(basis):
        v = share * b[None, None, :]
        for r in range(nrow):
            sums[c, r] = (np.bincount(lo.ravel(), (v[r] * (1 - frac)).ravel(), minlength=nf)
                          + np.bincount(lo.ravel() + 1, (v[r] * frac).ravel(), minlength=nf + 1)[:nf])
    covered = (sums[0, 0] > 0) & (f >= f_min - 1e-12) & (f <= f_max + 1e-12)
    with np.errstate(divide='ignore', invalid='ignore'):
        out['energy'] = np.where(covered[None], sums[0] / df, np.nan)
        for c, m in enumerate(('a1', 'b1', 'a2', 'b2'), start=1):
            out[m] = np.where(covered[None], sums[c] / sums[0], np.nan)
    return out, covered


def _regrid(est, f_from, valid_from, f, extend=False):
    """Each (rows, nf) array of ``est`` from its bins at frequencies ``f_from`` (the valid
    ones) onto the grid ``f``, linearly; NaN outside the range of the valid bins (``extend``:
    the nearest valid bin's value there)."""
    idx = np.flatnonzero(valid_from)
    if idx.size < 2:
        return {k: np.full_like(v, np.nan) for k, v in est.items()}, np.zeros(f.size, bool)
    idx = idx[np.argsort(f_from[idx])]
    x = f_from[idx]
    inside = (f >= x[0]) & (f <= x[-1])
    if extend:
        inside = np.ones(f.size, bool)
    out = {}
    for name, v in est.items():
        rows = np.empty(v.shape, dtype=v.dtype)
        for r in range(v.shape[0]):
            if np.iscomplexobj(v):
                rows[r] = np.interp(f, x, v[r, idx].real) + 1j * np.interp(f, x, v[r, idx].imag)
            else:
                rows[r] = np.interp(f, x, v[r, idx])
        out[name] = np.where(inside[None], rows, np.nan)
    return out, inside


def _coverage(t, grid, fs, window_s):
    """(coverage, n_samples): the fraction of the window ``grid`` not in gaps longer than 2.5
    native sample periods, and the number of samples ``t`` inside it."""
    inside = (t >= grid[0] - 1e-9)
    n_samples = int(np.count_nonzero(inside))
    dt_native = float(np.median(np.diff(t[inside]))) if n_samples > 2 else 1.0 / fs
    gaps = np.diff(t[inside])
    missing = float(np.sum(np.maximum(gaps - 2.5 * dt_native, 0.0)))
    return max(0.0, 1.0 - missing / max(window_s, 1e-9)), n_samples


def smooth_moments(energy, a1, b1, a2, b2, bins=3):
    """The moments averaged over ``bins`` neighbouring frequencies, weighted by the energy
    (the average of the cross-spectra they come from): more degrees of freedom for the
    directional distribution at the price of resolution in frequency. ``bins`` <= 1: as
    given."""
    m = [np.asarray(v, dtype=float) for v in (a1, b1, a2, b2)]
    if bins <= 1 or np.size(energy) < 2:
        return m
    e = np.where(np.isfinite(energy), np.asarray(energy, dtype=float), 0.0)
    k = np.ones(int(bins))
    start = (k.size - 1) // 2     # np.convolve's 'same' centring, kept to len(e) when it is shorter than k

    def same(x):
        return np.convolve(x, k, mode='full')[start:start + e.size]
    wsum = same(e)
    with np.errstate(invalid='ignore', divide='ignore'):
        return [np.where(wsum > 0, same(e * np.nan_to_num(v)) / wsum, v) for v in m]


def _directional(f, energy, a1, b1, a2, b2, df, n_directions, tail_hz, method, smooth_bins=3):
    """S(f, theta) = S(f) D(f, theta) with D from `directional_distribution` (``method``) of the
    moments smoothed over ``smooth_bins`` frequencies (`smooth_moments`), plus an f^-5 tail
    (cos-2s, the mean direction and spread of the last bins) from the last valid frequency up
    to ``tail_hz``."""
    dirs = np.arange(n_directions) * 360.0 / n_directions
    sa1, sb1, sa2, sb2 = smooth_moments(energy, a1, b1, a2, b2, smooth_bins)
    dens = energy[:, None] * directional_distribution(sa1, sb1, sa2, sb2, dirs, method)
    dens = np.where(np.isfinite(dens), dens, energy[:, None] / 360.0)
    if f[-1] + 0.5 * df < tail_hz and f.size >= 3:
        ft = np.arange(f[-1] + df, tail_hz + 0.5 * df, df)
        above = f.size - int(np.argmax(energy)) - 1
        last = slice(f.size - max(3, above // 2), f.size)
        level = float(np.median(energy[last] * f[last] ** 5))
        w = energy[last] / np.sum(energy[last])
        d, s = fourier_direction(np.sum(w * a1[last]), np.sum(w * b1[last]))
        s = float(np.clip(s, 2.0, 80.0)) if math.isfinite(s) else 80.0
        d = float(d) if math.isfinite(d) else 0.0
        tail = (level * ft ** -5.0)[:, None] * cos2s_spreading(dirs, d, s)[None, :]
        f = np.r_[f, ft]
        dens = np.concatenate([dens, tail], axis=0)
    return DirectionalSpectrum(f, dirs, np.maximum(dens, 0.0))
