"""Directional wave spectrum from the platform's own wave motion (no ROS).

`SpectrumEstimator` collects the wave displacement of the platform (east, north, up; m) and,
once a window of ``window_s`` is full and then every ``update_s``, estimates the spectrum of
the surface elevation by the "xyz" (displacement) method of Datawell directional buoys and
the SWIFT drifters:

- Welch cross-spectra (scipy.signal.csd, Hann segments of ``segment_s``, 50% overlap) of the
  three displacements resampled onto a uniform grid at ``sample_rate``;
- the known response of the motion filter that produced the displacements
  (``motion_response(f) -> (H_horizontal, H_vertical)``, e.g. `wave_ahrs.WaveAHRS.motion_response`)
  is divided out: ``P_ij / (conj(H_i) H_j)``;
- a platform at depth z0 = -``platform_depth`` moves with the orbital excursion, vertically
  ``a Fs(k, z0) sin(phi)`` and horizontally ``a Fc(k, z0) cos(phi) k_hat``
  (`wave_kinematics.depth_profiles`), so the surface elevation spectrum is
  ``S(f) = C_zz / Fs^2``; frequencies where Fs (or the motion filter's response) falls below
  ``noise_floor`` are cut (NaN);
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
- per frequency: mean direction ``atan2(b1, a1)``, spread ``sqrt(2 (1 - r1))``
  (r1 = hypot(a1, b1), Kuik et al. 1988), check factor ``sqrt((C_EE + C_NN) / C_zz) Fs / Fc``
  (1 for linear waves followed by a Lagrangian platform);
- bulk: Hs = 4 sqrt(m0), Tp (parabolic interpolation of the spectral peak), peak direction,
  energy-weighted mean direction and spread, mean check factor, and a quality score;
- surface Stokes drift and its profile (eq. 72) from a directional spectrum rebuilt from the
  moments: at each frequency a cos-2s distribution with the measured mean direction and
  spread (`spectra.DirectionalSpectrum`). The Stokes drift weights the spectrum by f^3, so
  frequencies cut between the last valid one and ``stokes_tail_hz`` (default ``f_max``; a
  deep platform loses the high frequencies to the depth attenuation) are filled with an
  f^-5 tail whose level is the median of f^5 S over the upper half of the valid bins above
  the peak (at least three), with their mean direction and spread. The tail beyond
  ``stokes_tail_hz`` is not included.

Limitation: a self-propelled platform (or one towed, or a drifter in a current) meets the
waves at the encounter frequency ``omega - k . u_p``, not at their frequency, and its
horizontal excursion is amplified by gamma_p (eq. 62). The estimator treats the measured
frequencies as intrinsic ones: Hs is unaffected, Tp is shifted (longer when moving with the
waves), the direction is kept, and the check factor departs from 1. Correcting for the
encounter frequency is left to a later version.
"""
from dataclasses import dataclass, field
import math

import numpy as np
from scipy import signal

from .dispersion import GRAVITY, wavenumber
from .spectra import DirectionalSpectrum, cos2s_spreading
from .wave_kinematics import depth_profiles

__all__ = ['SpectrumEstimator', 'WaveSpectrumEstimate', 'estimate_spectrum', 'fourier_direction']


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
    rebuilt directional spectrum. See the module docstring.
    """

    def __init__(self, window_s=600.0, update_s=60.0, f_min=0.04, f_max=0.5, platform_depth=0.0,
                 water_depth=None, segment_s=None, sample_rate=2.0, noise_floor=0.1, max_gap_s=2.0,
                 motion_response=None, n_directions=72, stokes_tail_hz=None, gravity=GRAVITY):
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
        self.resets = 0
        self._cap = 4096
        self._t = np.empty(self._cap)
        self._x = np.empty((self._cap, 3))
        self._n = 0
        self._last_estimate = None

    # --- data -------------------------------------------------------------------------

    def reset(self):
        """Forget the collected samples (a new window starts with the next sample)."""
        self._n = 0
        self._last_estimate = None
        self.resets += 1

    def append(self, t, east, north, up):
        """Add samples (scalars or arrays) at increasing times ``t`` (s).

        Raises ValueError for non-finite values or times that do not increase (nothing of
        that call is kept). A gap longer than ``max_gap_s`` starts a new window (`resets`).
        """
        if isinstance(t, (int, float)) and all(isinstance(v, (int, float)) for v in (east, north, up)):
            return self._append_one(float(t), float(east), float(north), float(up))
        t = np.atleast_1d(np.asarray(t, dtype=float))
        x = np.stack([np.atleast_1d(np.asarray(v, dtype=float)) for v in (east, north, up)], axis=1)
        if x.shape[0] != t.size:
            raise ValueError('t, east, north, up must have the same length')
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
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

    def _append_one(self, t, e, n, u):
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
        self._n = i + 1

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
            self._x = np.empty((self._cap, 3))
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
        """(t, xyz) copies of the current window, and mark the estimate as done (for a worker)."""
        t_end = self._t[self._n - 1]
        first = int(np.searchsorted(self._t[:self._n], t_end - self.window_s - 1e-9))
        first = max(first - 1, 0)
        self._last_estimate = float(t_end)
        return self._t[first:self._n].copy(), self._x[first:self._n].copy()

    def estimate(self):
        """Estimate from the current window now (see `ready`); returns a `WaveSpectrumEstimate`."""
        if self._n < 2:
            raise ValueError('no data')
        return self.compute(*self.snapshot())

    # --- the estimate -----------------------------------------------------------------

    def compute(self, t, xyz):
        """A `WaveSpectrumEstimate` from samples ``t`` (n,), ``xyz`` (n, 3) (east, north, up).

        Pure: uses only the configuration, so it can run in a worker thread."""
        return estimate_spectrum(t, xyz, window_s=self.window_s, f_min=self.f_min, f_max=self.f_max,
                                 platform_depth=self.platform_depth, water_depth=self.water_depth,
                                 segment_s=self.segment_s, sample_rate=self.sample_rate,
                                 noise_floor=self.noise_floor, motion_response=self.motion_response,
                                 n_directions=self.n_directions, stokes_tail_hz=self.stokes_tail_hz,
                                 gravity=self.g)


def estimate_spectrum(t, xyz, window_s=None, f_min=0.04, f_max=0.5, platform_depth=0.0, water_depth=None,
                      segment_s=None, sample_rate=2.0, noise_floor=0.1, motion_response=None,
                      n_directions=72, stokes_tail_hz=None, gravity=GRAVITY):
    """The estimate of `SpectrumEstimator` from arrays (the last ``window_s`` of them)."""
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
    xi = np.stack([np.interp(grid, t, xyz[:, c]) for c in range(3)], axis=1)
    inside = (t >= grid[0] - 1e-9)
    n_samples = int(np.count_nonzero(inside))
    # coverage: fraction of grid intervals that have a sample within one native sample period
    dt_native = float(np.median(np.diff(t[inside]))) if n_samples > 2 else 1.0 / fs
    gaps = np.diff(t[inside])
    missing = float(np.sum(np.maximum(gaps - 2.5 * dt_native, 0.0)))
    coverage = max(0.0, 1.0 - missing / max(window_s, 1e-9))
    if coverage < 0.99:
        flags.append('gaps')

    nper = max(8, int(round(segment_s * fs)))
    nper = min(nper, xi.shape[0])
    kw = dict(fs=fs, window='hann', nperseg=nper, noverlap=nper // 2, detrend='constant')
    E, N, Z = xi[:, 0], xi[:, 1], xi[:, 2]
    f, Czz = signal.welch(Z, **kw)
    _, Cee = signal.welch(E, **kw)
    _, Cnn = signal.welch(N, **kw)
    _, Pen = signal.csd(E, N, **kw)
    _, Pze = signal.csd(Z, E, **kw)
    _, Pzn = signal.csd(Z, N, **kw)

    # transfer functions: orbital (depth) and the motion filter
    z0 = -float(platform_depth)
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        k = wavenumber(2 * np.pi * f, water_depth, gravity)
        fc, fs_prof, _ = depth_profiles(k, z0, water_depth)
    fc = np.where(f > 0, fc, 0.0)
    fs_prof = np.where(f > 0, fs_prof, 0.0)
    hh = np.ones_like(f, dtype=complex)
    hz = np.ones_like(f, dtype=complex)
    if motion_response is not None:
        hh, hz = (np.asarray(h, dtype=complex) * np.ones_like(f) for h in motion_response(f))
    valid = ((f >= f_min) & (f <= f_max) & (fs_prof >= noise_floor) & (fc >= noise_floor)
             & (np.abs(hh) >= noise_floor) & (np.abs(hz) >= noise_floor) & (Czz > 0))
    with np.errstate(divide='ignore', invalid='ignore'):
        czz = Czz / np.abs(hz) ** 2
        cee = Cee / np.abs(hh) ** 2
        cnn = Cnn / np.abs(hh) ** 2
        cen = np.real(Pen) / np.abs(hh) ** 2
        pze = Pze / (np.conj(hz) * hh)
        pzn = Pzn / (np.conj(hz) * hh)
        chh = cee + cnn
        norm = np.sqrt(czz * chh)
        energy = czz / fs_prof ** 2
        a1 = np.imag(pzn) / norm
        b1 = np.imag(pze) / norm
        a2 = (cnn - cee) / chh
        b2 = 2 * cen / chh
        check = np.sqrt(chh / czz) * fs_prof / fc
    nanv = lambda v: np.where(valid, v, np.nan)  # noqa: E731
    energy, a1, b1, a2, b2, check = (nanv(v) for v in (energy, a1, b1, a2, b2, check))
    direction, spread = fourier_direction(a1, b1)
    direction, spread = nanv(direction), nanv(spread)

    fv = f[valid]
    ev = energy[valid]
    df = f[1] - f[0] if f.size > 1 else 1.0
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
        directional = _directional(fv, ev, a1[valid], b1[valid], df, n_directions,
                                   stokes_tail_hz or f_max)
        stokes = directional.stokes_drift(0.0, depth=water_depth, g=gravity)
    if not (fv.size and np.sum(ev) > 0):
        flags.append('no_valid_band')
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
    return WaveSpectrumEstimate(t_end, window_s, n_samples, f, energy, a1, b1, a2, b2, direction, spread, check,
                                valid, hs, tp, peak_dir, mean_dir, spread_bulk, check_bulk, np.asarray(stokes),
                                directional, float(quality), flags, water_depth)


def _directional(f, energy, a1, b1, df, n_directions, tail_hz):
    """S(f, theta) = S(f) D(theta) with a cos-2s D per frequency fitted to (a1, b1), plus an
    f^-5 tail from the last valid frequency up to ``tail_hz``."""
    direction, spread = fourier_direction(a1, b1)
    if f[-1] + 0.5 * df < tail_hz and f.size >= 3:
        ft = np.arange(f[-1] + df, tail_hz + 0.5 * df, df)
        above = f.size - int(np.argmax(energy)) - 1
        last = slice(f.size - max(3, above // 2), f.size)
        level = float(np.median(energy[last] * f[last] ** 5))
        w = energy[last] / np.sum(energy[last])
        d, s = fourier_direction(np.sum(w * a1[last]), np.sum(w * b1[last]))
        f = np.r_[f, ft]
        energy = np.r_[energy, level * ft ** -5.0]
        direction = np.r_[direction, np.full(ft.size, float(d))]
        spread = np.r_[spread, np.full(ft.size, float(s))]
    dirs = np.arange(n_directions) * 360.0 / n_directions
    dens = np.zeros((f.size, n_directions))
    for i in range(f.size):
        s = float(np.clip(spread[i], 2.0, 80.0)) if math.isfinite(spread[i]) else 80.0
        d = float(direction[i]) if math.isfinite(direction[i]) else 0.0
        dens[i] = energy[i] * cos2s_spreading(dirs, d, s)
    return DirectionalSpectrum(f, dirs, np.maximum(dens, 0.0))
