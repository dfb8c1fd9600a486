"""Wave spectra: frequency spectra, directional spreading and the directional spectrum S(f, theta).

Units: frequency f in Hz, direction theta in degrees (NDBC: clockwise from North, the
direction waves come FROM), density S in m^2 / Hz / deg, so that
<eta^2> = int int S df dtheta (eq. 68) and each discrete component carries
a^2 = 2 S df dtheta (eq. 69).
"""
import numpy as np

from .dispersion import GRAVITY, wavenumber
from .directions import direction_from_vector, propagation_vector
from .wave_kinematics import WaveField, depth_profiles


def jonswap(frequency, hs, tp, peak_enhancement=3.3):
    """JONSWAP frequency spectrum S(f) (m^2/Hz) scaled to significant wave height ``hs`` (m).

    Hasselmann et al. (1973) shape with sigma = 0.07 below and 0.09 above the peak
    frequency 1/tp; the level is set so that 4 sqrt(m0) = hs over the given frequencies
    (so pass a grid that covers the spectrum).
    """
    f = np.asarray(frequency, dtype=float)
    if hs < 0 or tp <= 0:
        raise ValueError('need hs >= 0 and tp > 0')
    fp = 1.0 / tp
    sigma = np.where(f <= fp, 0.07, 0.09)
    with np.errstate(divide='ignore', over='ignore', invalid='ignore'):
        shape = f ** -5.0 * np.exp(-1.25 * (fp / f) ** 4)
        shape = shape * peak_enhancement ** np.exp(-((f - fp) ** 2) / (2 * sigma ** 2 * fp ** 2))
    shape = np.where(f > 0, shape, 0.0)
    m0 = np.trapezoid(shape, f)
    return shape * (hs / 4.0) ** 2 / m0 if m0 > 0 else shape


def spreading_exponent(spread_deg):
    """The cos^{2s} exponent s whose circular spread sqrt(2 (1 - m1)) is ``spread_deg`` (Kuik et al. 1988).

    For D ~ cos^{2s}((theta - theta0)/2), m1 = s / (s + 1), so spread^2 = 2 / (s + 1).
    """
    sig = np.deg2rad(np.asarray(spread_deg, dtype=float))
    if np.any(sig <= 0) or np.any(sig >= np.sqrt(2.0)):
        raise ValueError('directional spread must lie in (0, 81) deg: a cos-2s distribution '
                         'cannot spread further (81 deg is the isotropic limit)')
    return 2.0 / sig ** 2 - 1.0


def cos2s_spreading(direction, mean_direction, spread_deg):
    """Normalised directional distribution D(theta) (1/deg) ~ cos^{2s}((theta - theta0)/2)."""
    s = spreading_exponent(spread_deg)
    th = np.deg2rad(np.asarray(direction, dtype=float) - mean_direction)
    d = np.abs(np.cos(th / 2.0)) ** (2.0 * s)
    dth = _direction_step(np.asarray(direction, dtype=float))
    return d / (d.sum() * dth)


def _direction_step(direction):
    direction = np.asarray(direction, dtype=float)
    if direction.size < 2:
        return 360.0
    return 360.0 / direction.size


class DirectionalSpectrum:
    """A directional wave spectrum S(f, theta) on a grid.

    frequency: (nf,) Hz, increasing; direction: (nd,) deg, a uniform circular grid
    (nd = 1 for a unidirectional sea); density: (nf, nd) m^2/Hz/deg (for nd = 1 the
    column is S(f) in m^2/Hz, the direction being a delta).
    """

    def __init__(self, frequency, direction, density):
        self.frequency = np.atleast_1d(np.asarray(frequency, dtype=float))
        self.direction = np.atleast_1d(np.asarray(direction, dtype=float))
        self.density = np.asarray(density, dtype=float).reshape(self.frequency.size, self.direction.size)
        if np.any(self.frequency <= 0) or np.any(np.diff(self.frequency) <= 0):
            raise ValueError('spectrum frequencies must be positive and increasing')
        if np.any(self.density < 0) or not np.all(np.isfinite(self.density)):
            raise ValueError('spectral densities must be finite and non-negative')

    @classmethod
    def from_frequency_spectrum(cls, frequency, energy, mean_direction, spread_deg=None, n_directions=72):
        """S(f, theta) = S(f) D(theta) with cos-2s spreading, or unidirectional if spread_deg is None."""
        if spread_deg is None:
            return cls(frequency, [mean_direction], np.asarray(energy)[:, None])
        direction = np.arange(n_directions) * 360.0 / n_directions
        d = cos2s_spreading(direction, mean_direction, spread_deg)
        return cls(frequency, direction, np.outer(energy, d))

    @property
    def direction_step(self):
        return 1.0 if self.direction.size == 1 else _direction_step(self.direction)

    def frequency_weights(self):
        """Trapezoidal integration weights in f (Hz)."""
        f = self.frequency
        if f.size == 1:
            return np.ones(1)
        w = np.zeros_like(f)
        df = np.diff(f)
        w[:-1] += df / 2
        w[1:] += df / 2
        return w

    def variance_per_cell(self):
        """S df dtheta (m^2) per grid cell, shape (nf, nd)."""
        return self.density * self.frequency_weights()[:, None] * self.direction_step

    def frequency_spectrum(self):
        """S(f) (m^2/Hz) integrated over direction."""
        return self.density.sum(1) * self.direction_step

    def hs(self):
        """Significant wave height 4 sqrt(m0) (m)."""
        return 4.0 * np.sqrt(self.variance_per_cell().sum())

    def peak_period(self):
        """Tp (s): the period of the peak of S(f)."""
        return 1.0 / self.frequency[np.argmax(self.frequency_spectrum())]

    def mean_direction(self):
        """Energy-weighted mean direction (deg, NDBC, coming from)."""
        v = self.variance_per_cell().sum(0)
        e = propagation_vector(self.direction)
        return float(direction_from_vector((v * e[:, 0]).sum(), (v * e[:, 1]).sum()))

    def to_wavefield(self, depth=None, g=GRAVITY, rng=None, phases=None, min_variance=0.0):
        """Discrete components with a^2 = 2 S df dtheta (eq. 69), one per grid cell.

        Phases are uniform random from ``rng`` (a numpy Generator or seed) unless given.
        Cells with variance <= ``min_variance`` are dropped.
        """
        var = self.variance_per_cell()
        ff, dd = np.meshgrid(self.frequency, self.direction, indexing='ij')
        keep = var.ravel() > min_variance
        a = np.sqrt(2.0 * var.ravel()[keep])
        omega = 2 * np.pi * ff.ravel()[keep]
        if phases is None:
            rng = np.random.default_rng(rng)
            phases = rng.uniform(0, 2 * np.pi, a.size)
        return WaveField(a, omega, dd.ravel()[keep], phases, depth, g)

    def stokes_drift(self, z, depth=None, g=GRAVITY):
        """Stokes drift profile (east, north) (m/s), eq. (72) (finite depth: section 6)."""
        z = np.asarray(z, dtype=float)
        omega = 2 * np.pi * self.frequency
        k = wavenumber(omega, depth, g)
        fc, fs, _ = depth_profiles(k, z[..., None], depth)  # (..., nf)
        # a^2 omega k (Fc^2 + Fs^2)/2 with a^2 = 2 S df dtheta, summed over direction
        var = self.variance_per_cell()  # (nf, nd)
        e = propagation_vector(self.direction)  # (nd, 2)
        per_f = 2.0 * (var[:, :, None] * e[None]).sum(1)  # (nf, 2)
        mag = omega * k * 0.5 * (fc ** 2 + fs ** 2)  # (..., nf)
        return np.einsum('...f,fc->...c', mag, per_f)


def extend_tail(frequency, energy, a1, b1, a2=None, b2=None, f_to=None, power=5.0, n_last=3):
    """A buoy-style spectrum with an f^-power tail above its last valid frequency, up to ``f_to``.

    A platform below the surface measures the waves only where their heave reaches it,
    Fs(k, z0) above the estimator's noise floor (at 20 m, f below 0.17 Hz): above, its spectrum
    is NaN. The biases of the cells near the surface still feel those waves, so a prediction
    from the measured band alone is low (10% for a float at 20 m under a Tp 10 s sea). This
    fills the bins of the given grid above the last valid one (finite, positive energy), up to
    ``f_to``, with the saturation range S(f) = L f^-power, L the median of S f^power over the
    last ``n_last`` valid bins, and their energy-weighted mean moments a1, b1, a2, b2 -- the
    tail the spectrum estimate's own directional spectrum carries (`wave_spectrum`). Bins
    inside the band and below ``f_to`` only are touched; nothing happens when the band already
    reaches ``f_to``. Returns (frequency, energy, a1, b1, a2, b2) as new arrays (a2, b2 None
    when not given).

    >>> import numpy as np
    >>> f = np.array([0.1, 0.2, 0.3, 0.4])
    >>> _, e, a1, *_ = extend_tail(f, [1.0, 1.0 / 32, np.nan, np.nan], [0.5, 0.5, np.nan, np.nan],
    ...                            [0.0, 0.0, np.nan, np.nan], f_to=0.35)
    >>> np.round(e, 4).tolist(), a1.tolist()     # S(0.3) = S(0.2) (0.2 / 0.3)^5; 0.4 > f_to
    ([1.0, 0.0312, 0.0041, nan], [0.5, 0.5, 0.5, nan])
    """
    f = np.asarray(frequency, float).ravel()
    out = [np.array(energy, float).ravel(), np.array(a1, float).ravel(), np.array(b1, float).ravel()]
    out += [None if m is None else np.array(m, float).ravel() for m in (a2, b2)]
    e = out[0]
    valid = np.isfinite(e) & (e > 0) & np.isfinite(f) & np.isfinite(out[1]) & np.isfinite(out[2])
    if f_to is None or not valid.any():
        return (f.copy(), *out)
    last = np.flatnonzero(valid)[-n_last:]
    above = np.isfinite(f) & (f > f[last[-1]]) & (f <= float(f_to) + 1e-12)
    if not above.any():
        return (f.copy(), *out)
    level = float(np.median(e[last] * f[last] ** power))
    w = e[last] / np.sum(e[last])
    e[above] = level * f[above] ** -power
    for m in out[1:]:
        if m is not None:
            good = np.isfinite(m[last])
            m[above] = float(np.sum(w[good] * m[last][good]) / np.sum(w[good])) if good.any() else 0.0
    return (f.copy(), *out)


def power_law_modes(a0, omega0, n_modes=5, omega_max_ratio=1.8, exponent=-2.0):
    """The discrete omega^-4 wave field of section 7 / Fig. 14: a_n = a0 (omega_n/omega0)^-2 (eq. 76).

    Frequencies omega_n = omega0 (1 + n (r - 1)/(N - 1)), n = 0..N-1, i.e. equally spaced
    from the peak omega0 to r omega0; they are commensurate, so a record of
    (N - 1)/(r - 1) peak periods averages every cross-mode product to zero exactly. With
    r < 2 no two modes add up to a third (no triad omega_a + omega_b = omega_c), so no
    third-order product survives the average either. Returns (amplitudes, omegas).
    """
    omega = omega0 * (1.0 + np.arange(n_modes) * (omega_max_ratio - 1.0) / max(n_modes - 1, 1))
    return a0 * (omega / omega0) ** exponent, omega


def read_spectrum_file(path):
    """Read a spectrum file for the planning tool.

    Two layouts, comma- or whitespace-separated, '#' comments, an optional header line:
    - two columns ``frequency_hz, energy_m2_per_hz``: a frequency spectrum S(f)
      (its direction comes from --direction, spreading from --spread);
    - three columns ``frequency_hz, direction_deg_from, density_m2_per_hz_per_deg``:
      a directional spectrum on a (frequency x direction) grid, in any row order.
    Returns (frequency, energy) for the first layout, a `DirectionalSpectrum` for the second.
    """
    rows = []
    seen_header = False
    with open(path) as fh:
        for number, line in enumerate(fh, 1):
            line = line.split('#', 1)[0].strip()
            if not line:
                continue
            parts = line.replace(',', ' ').split()
            try:
                rows.append([float(p) for p in parts])
            except ValueError:
                if rows or seen_header:
                    raise ValueError(f'{path}, line {number}: cannot read {line!r} as numbers')
                seen_header = True  # one header line before the data
    if not rows:
        raise ValueError(f'{path}: no spectrum rows found')
    ncol = {len(r) for r in rows}
    if len(ncol) != 1 or ncol.pop() not in (2, 3):
        raise ValueError(f'{path}: expected 2 columns (f, S) or 3 columns (f, theta, S) on every row')
    data = np.array(rows)
    if data.shape[1] == 2:
        order = np.argsort(data[:, 0])
        return data[order, 0], data[order, 1]
    freqs = np.unique(data[:, 0])
    dirs = np.unique(data[:, 1])
    dens = np.full((freqs.size, dirs.size), np.nan)
    dens[np.searchsorted(freqs, data[:, 0]), np.searchsorted(dirs, data[:, 1])] = data[:, 2]
    if np.isnan(dens).any():
        raise ValueError(f'{path}: the (frequency, direction) grid is incomplete')
    if dirs.size > 1 and not np.allclose(np.diff(dirs), 360.0 / dirs.size):
        raise ValueError(f'{path}: directions must be a uniform grid covering 360 deg')
    return DirectionalSpectrum(freqs, dirs, dens)
