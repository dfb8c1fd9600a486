"""ADCP data-quality screening as the field does it, one ping at a time (numpy only, no ROS).

Every rule says which cells (or which beams of a cell) it rejects and sets its bit in a
per-cell flag mask (uint8, `FLAGS`), which the correction node publishes as the ``flags``
field of its profiles (docs/interfaces.md) and counts in its diagnostics:

==========================  ===  =======================================================
rule                        bit  rejects
==========================  ===  =======================================================
``surface_side_lobe``       1    cells of an upward head within reach of the surface's
                                 side-lobe echo: along-axis range r > D cos(beta) - m dr
``bottom_side_lobe``        2    the same for a downward head and the bottom (D from the
                                 bottom-track range, or the water depth minus the depth)
``low_correlation``         4    beams whose correlation is below the threshold
``low_amplitude``           8    beams whose echo amplitude is below the threshold (dB)
``error_velocity``          16   cells whose |error velocity| exceeds the threshold
``fish``                    32   the beam with the strongest echo where the beams' echo
                                 intensities spread more than the threshold (RDI's WA
                                 false-target filter)
``outlier``                 64   beams more than k robust standard deviations from the
                                 median of the last pings of that beam and cell (spikes:
                                 fish, bubbles, interference)
==========================  ===  =======================================================

Beam rules (correlation, amplitude, fish, outlier) drop the beam: a 4-beam cell that keeps
three beams gets a 3-beam solution and stays valid (its flag says why a beam is missing); a
cell left with too few beams is invalid. Cell rules (side lobes, error velocity) reject the
cell. Rejected cells are invalid in the published profiles (``valid`` = 0, NaN velocities) and
so are left out of the averaged profile; every ping still gives all its outputs.

Sources of the rules:

- side lobes: the main lobe of a beam at angle beta meets the echo of the side lobe that goes
  straight to the boundary at the slant range D (the shortest, vertical distance to the
  boundary), i.e. at the along-axis range D cos(beta) (Nortek, "Sidelobe interference",
  support article 21751588198428; Teledyne RDI, "Acoustic Doppler Current Profiler Principles
  of Operation: A Practical Primer", sec. 1.1). The range gating spreads the echo over
  neighbouring cells: RDI, Nortek and dolfyn (`mhkit.dolfyn.adp.clean.remove_surface_interference`:
  r > D cos(beta) - cell size) take one cell off; Lentz et al. (2022, J. Atmos. Oceanic Technol.
  39, 31-35, doi:10.1175/JTECH-D-21-0075.1) observed contamination 1.5 cells deeper:
  ``margin_cells`` (default 1). The slant range at which contamination starts does not
  depend on the tilt, so in along-axis range the limit holds for a tilted head too (the
  tilt lowers only the height at which it starts, on the beam tilted most);
- correlation: RDI's WC command (low correlation threshold, default 64 counts of 255); Nortek
  recommends 50 % (and dolfyn's `correlation_filter` defaults to 50 in the instrument's units);
- error velocity: RDI's WE command (error velocity threshold) and the error velocity of RDI's
  "ADCP Coordinate Transformation" (the difference of the two beam pairs' vertical velocities);
- fish: RDI's WA command ("false target threshold", default 50 counts = 22.5 dB at 0.45 dB per
  count): where the highest and lowest echo intensity of a cell's beams differ by more than it,
  the beam with the highest intensity is rejected (and a 3-beam solution used);
- outliers: the Hampel identifier (a running median and the median absolute deviation, MAD,
  scaled by 1.4826 to a standard deviation; e.g. Pearson et al. 2016, EURASIP J. Adv. Signal
  Process. 2016:87), here over the last ``window`` pings of every beam and cell.

Example
-------
>>> import numpy as np
>>> side_lobe_contaminated(np.arange(1.0, 21.0), distance=20.0, beam_angle_deg=20.0).nonzero()[0].tolist()
[17, 18, 19]
>>> describe_flags(FLAGS['surface_side_lobe'] | FLAGS['fish'])
['surface_side_lobe', 'fish']
"""
from dataclasses import dataclass, replace

import numpy as np

__all__ = ['FLAGS', 'CELL_RULES', 'BEAM_RULES', 'QCThresholds', 'INSTRUMENT_DEFAULTS', 'thresholds_for',
           'describe_flags', 'side_lobe_limit', 'side_lobe_contaminated', 'cell_size', 'below_threshold',
           'fish_beams', 'OutlierDetector', 'beam_flags', 'cell_flags', 'screen_ensemble', 'rejected_fraction',
           'THRESHOLD_PARAMETERS', 'thresholds_from_parameters', 'head_outlier_detector', 'screen_cells',
           'new_counts', 'count_flags']

FLAGS = {
    'surface_side_lobe': 1,
    'bottom_side_lobe': 2,
    'low_correlation': 4,
    'low_amplitude': 8,
    'error_velocity': 16,
    'fish': 32,
    'outlier': 64,
}
CELL_RULES = ('surface_side_lobe', 'bottom_side_lobe', 'error_velocity')
BEAM_RULES = ('low_correlation', 'low_amplitude', 'fish', 'outlier')


def describe_flags(mask):
    """The rule names whose bits are set in ``mask`` (an int), in bit order."""
    return [name for name, bit in FLAGS.items() if int(mask) & bit]


@dataclass(frozen=True)
class QCThresholds:
    """The screening's thresholds; 0 disables a rule (``outlier_k`` 0: no outlier test).

    ``correlation_min`` in the units of the ping's ``correlation`` field (0..1 as the drivers
    publish it: RDI counts / 255, Nortek % / 100); ``amplitude_min_db`` and ``fish_db`` in dB
    (the ``amplitude`` field); ``error_velocity_max`` in m/s; ``side_lobe_margin_cells`` in
    cells; ``outlier_k`` robust standard deviations over ``outlier_window`` pings, with
    ``outlier_floor`` (m/s) as the smallest standard deviation believed (a quiet record has a
    MAD near the velocity resolution)."""
    correlation_min: float = 0.0
    amplitude_min_db: float = 0.0
    error_velocity_max: float = 0.0
    fish_db: float = 0.0
    side_lobe_margin_cells: float = 1.0
    outlier_k: float = 0.0
    outlier_window: int = 121
    outlier_floor: float = 0.01


# Per-instrument defaults (docs/parameters.md). RDI: WC 64 counts, WA 50 counts x 0.45 dB; Nortek:
# correlation 50 %, no fish filter of its own. Amplitude: 3 dB above the noise floors measured on the
# shared recordings (RDI: the median echo of the middle and far cells of the in-air RDI_7f79.000,
# 18.9 dB, as the far cells of sentinelv_b5.pd0, 18.0 dB; Nortek: the far cells of Sig100_avg.ad2cp,
# 23 dB), 0 (off) for a generic head, whose units are not known.
# Error velocity: 1.0 m/s. On a wave platform the error velocity of one ping is mostly the
# waves' inhomogeneity across the beam pairs, not a fault: in the simulated bags |e| reaches
# 0.27 m/s (asv_down) and 0.74 m/s (float_up, the cells 15 m above the float at Hs 2.5 m), and
# 0.5 m/s would reject 43 of float_up's 24000 cells. The outlier test at 6 robust standard
# deviations over 121 pings: on the beam velocities of the three simulated bags (1500-3000 pings
# each) it flags none at k = 6 with 121 pings, 1-2 per head with 61 pings at k = 5.
INSTRUMENT_DEFAULTS = {
    'none': QCThresholds(side_lobe_margin_cells=1.0),
    'generic': QCThresholds(correlation_min=64.0 / 255.0, error_velocity_max=1.0, fish_db=50 * 0.45,
                            outlier_k=6.0),
    'rdi': QCThresholds(correlation_min=64.0 / 255.0, amplitude_min_db=22.0, error_velocity_max=1.0,
                        fish_db=50 * 0.45, outlier_k=6.0),
    'nortek': QCThresholds(correlation_min=0.5, amplitude_min_db=26.0, error_velocity_max=1.0, outlier_k=6.0),
}


def thresholds_for(instrument, **overrides):
    """The `QCThresholds` of ``instrument`` ('none', 'generic', 'rdi', 'nortek') with the
    given fields replaced (a value of None keeps the default)."""
    if instrument not in INSTRUMENT_DEFAULTS:
        raise ValueError(f'unknown instrument {instrument!r}; choose from {sorted(INSTRUMENT_DEFAULTS)}')
    return replace(INSTRUMENT_DEFAULTS[instrument], **{k: v for k, v in overrides.items() if v is not None})


# The correction node's screening parameters (docs/parameters.md) -> the `QCThresholds` fields they
# override; -1 (or None) keeps the instrument's default, 0 disables the rule.
THRESHOLD_PARAMETERS = {
    'correlation_threshold': 'correlation_min',
    'amplitude_threshold_db': 'amplitude_min_db',
    'error_velocity_max_mps': 'error_velocity_max',
    'fish_threshold_db': 'fish_db',
    'outlier_k': 'outlier_k',
}


def thresholds_from_parameters(qc_instrument, side_lobe_margin_cells=1.0, outlier_window=121, **parameters):
    """The `QCThresholds` the correction node screens with, from its parameters: ``qc_instrument``
    ('none', 'generic', 'rdi', 'nortek') and the overrides of `THRESHOLD_PARAMETERS` (a number
    >= 0, 0: off; -1 or None: the instrument's default), ``side_lobe_margin_cells`` (>= 0) and
    ``outlier_window`` (pings, >= 3). A bad value raises ValueError naming the parameter.

    >>> thresholds_from_parameters('nortek', correlation_threshold=-1).correlation_min
    0.5
    >>> thresholds_from_parameters('rdi', amplitude_threshold_db=0).amplitude_min_db
    0.0
    """
    if qc_instrument not in INSTRUMENT_DEFAULTS:
        raise ValueError(f'qc_instrument must be one of {sorted(INSTRUMENT_DEFAULTS)}, not {qc_instrument!r}')
    overrides = {}
    for name, value in parameters.items():
        if name not in THRESHOLD_PARAMETERS:
            raise ValueError(f'unknown screening parameter {name!r}; choose from {sorted(THRESHOLD_PARAMETERS)}')
        if value is None or (_is_real(value) and value == -1):
            continue
        if not _is_real(value) or not np.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a number >= 0 (0: off) or -1 (qc_instrument's default), not {value!r}")
        overrides[THRESHOLD_PARAMETERS[name]] = float(value)
    if not _is_real(side_lobe_margin_cells) or not np.isfinite(side_lobe_margin_cells) or side_lobe_margin_cells < 0:
        raise ValueError(f'side_lobe_margin_cells must be a number >= 0, not {side_lobe_margin_cells!r}')
    if isinstance(outlier_window, bool) or not isinstance(outlier_window, (int, np.integer)) or outlier_window < 3:
        raise ValueError(f'outlier_window must be an integer >= 3, not {outlier_window!r}')
    return thresholds_for(qc_instrument, side_lobe_margin_cells=float(side_lobe_margin_cells),
                          outlier_window=int(outlier_window), **overrides)


def _is_real(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def head_outlier_detector(thresholds):
    """The `OutlierDetector` of one head for ``thresholds`` (its k, window and floor; k 6 when
    the test is off, so that the detector exists whatever the thresholds)."""
    return OutlierDetector(k=thresholds.outlier_k or 6.0, window=thresholds.outlier_window,
                           floor=thresholds.outlier_floor)


# --------------------------------------------------------------------------- side lobes

def cell_size(ranges):
    """The along-axis cell size (m): the median spacing of the cell ranges (NaN for one cell)."""
    r = np.asarray(ranges, float)
    return float(np.median(np.diff(r))) if r.size > 1 else float('nan')


def side_lobe_limit(distance, beam_angle_deg, cell_size_m, margin_cells=1.0):
    """The farthest uncontaminated along-axis range, r_max = D cos(beta) - margin x dr (m).

    ``distance`` D: the vertical distance from the transducer to the boundary (the surface
    for an upward head, the bottom for a downward one, m); ``beam_angle_deg`` beta: the slanted
    beams' angle from the head axis; ``cell_size_m`` dr (NaN: no margin)."""
    dr = 0.0 if not np.isfinite(cell_size_m) else float(cell_size_m)
    return float(distance) * np.cos(np.deg2rad(beam_angle_deg)) - margin_cells * dr


def side_lobe_contaminated(ranges, distance, beam_angle_deg, cell_size_m=None, margin_cells=1.0):
    """Cells (bool, (nc,)) beyond `side_lobe_limit` (all False when D is unknown: NaN or None).

    ``ranges`` (nc,) the cells' along-axis ranges (m); ``cell_size_m`` defaults to their spacing.
    """
    r = np.asarray(ranges, float)
    if distance is None or not np.isfinite(distance):
        return np.zeros(r.shape, bool)
    dr = cell_size(r) if cell_size_m is None else cell_size_m
    return r > side_lobe_limit(distance, beam_angle_deg, dr, margin_cells)


# --------------------------------------------------------------------------- beam rules

def below_threshold(values, threshold):
    """Beams (bool, same shape) whose value is below ``threshold``; NaN counts as below. None
    (no such field) or a threshold <= 0 rejects nothing."""
    if values is None or not threshold or threshold <= 0:
        return None
    v = np.asarray(values, float)
    with np.errstate(invalid='ignore'):
        return ~(v >= threshold)


def fish_beams(amplitude, threshold_db, beams=None):
    """RDI's false-target (fish) filter: in every cell whose beams' echo intensities spread
    (max - min) more than ``threshold_db``, the beam with the highest intensity is rejected.

    ``amplitude`` (nb, nc) dB; ``beams`` (nb,) bool: the beams compared (default all; e.g. the
    slanted ones of a 5-beam head, whose vertical beam has another range). Returns (nb, nc)
    bool, or None when there is no amplitude or the threshold is <= 0."""
    if amplitude is None or not threshold_db or threshold_db <= 0:
        return None
    a = np.asarray(amplitude, float)
    use = np.ones(a.shape[0], bool) if beams is None else np.asarray(beams, bool)
    out = np.zeros(a.shape, bool)
    sub = a[use]
    if sub.shape[0] < 2:
        return out
    finite = np.isfinite(sub)
    hi = np.where(finite, sub, -np.inf)
    lo = np.where(finite, sub, np.inf)
    spread = hi.max(0) - lo.min(0)
    cells = np.flatnonzero((finite.sum(0) >= 2) & (spread > threshold_db))
    if cells.size:
        rows = np.flatnonzero(use)[np.argmax(hi[:, cells], axis=0)]
        out[rows, cells] = True
    return out


class OutlierDetector:
    """Spikes in one head's beam velocities: a Hampel identifier per beam and cell on what the
    waves leave.

    The wave orbital velocity dominates a beam's velocity from ping to ping (tenths of m/s to
    m/s), but it is smooth along the beam (it decays over a wavelength / 2 pi), while a fish
    or a bubble cloud fills a cell or two. So the test works on the deviation of each cell
    from the median of its beam's ``cells`` - 1 neighbouring cells of the same ping (the cell
    itself left out), d = b - median_neighbours(b), which keeps the spike and removes the waves; d is an outlier when
    |d - median| > k 1.4826 MAD, the median and the MAD (median absolute deviation) of d taken
    over the last ``window`` pings of that beam and cell (before this one). ``floor`` (m/s)
    bounds the standard deviation from below. Tests start once ``min_pings`` (default half the
    window) are in the window; a change of the ping's shape restarts the window. With
    ``cells`` < 3 (or a profile shorter than that) d = b: the waves then stay in the spread.

    >>> det = OutlierDetector(window=11)
    >>> rng = np.random.default_rng(1)
    >>> for _ in range(11):
    ...     _ = det.update(rng.normal(0, 0.03, (4, 8)))
    >>> b = rng.normal(0, 0.03, (4, 8)); b[2, 3] = 1.0
    >>> det.update(b).nonzero()
    (array([2]), array([3]))
    """

    def __init__(self, k=6.0, window=121, floor=0.01, min_pings=None, cells=5):
        if window < 3:
            raise ValueError('the outlier window needs at least 3 pings')
        self.k = float(k)
        self.window = int(window)
        self.floor = float(floor)
        self.cells = int(cells)
        self.min_pings = max(3, self.window // 2) if min_pings is None else int(min_pings)
        self._buf = None
        self._n = 0
        self._i = 0

    def deviation(self, b):
        """d = b - the median of each cell's ``cells`` - 1 neighbours along its beam (NaN ignored)."""
        b = np.asarray(b, float)
        n = self.cells
        if n < 3 or b.shape[-1] < n:
            return b
        h = n // 2
        pad = np.pad(b, [(0, 0)] * (b.ndim - 1) + [(h, h)], constant_values=np.nan)
        win = np.lib.stride_tricks.sliding_window_view(pad, n, axis=-1)
        win = np.delete(win, h, axis=-1)  # without the cell itself (else d = 0 whenever it is the median)
        with np.errstate(invalid='ignore'), _quiet():
            return b - np.nanmedian(win, axis=-1)

    def update(self, b):
        """Test the beam velocities ``b`` (nb, nc) of one ping against the window, then add them.
        Returns (nb, nc) bool: the outliers (never NaN entries)."""
        d = self.deviation(b)
        if self._buf is None or self._buf.shape[1:] != d.shape:
            self._buf = np.full((self.window,) + d.shape, np.nan)
            self._n = self._i = 0
        out = np.zeros(d.shape, bool)
        if self.k > 0 and self._n >= self.min_pings:
            past = self._buf[:self._n]
            with np.errstate(invalid='ignore'):
                med = _nanmedian0(past)
                mad = _nanmedian0(np.abs(past - med))
                enough = np.isfinite(past).sum(0) >= self.min_pings
                sigma = np.maximum(1.4826 * mad, self.floor)
                out = enough & (np.abs(d - med) > self.k * sigma)
        self._buf[self._i] = d
        self._i = (self._i + 1) % self.window
        self._n = min(self._n + 1, self.window)
        return out


def _nanmedian0(a):
    """The median over axis 0 ignoring NaN (NaN where all are NaN); np.nanmedian's result,
    without its per-column Python loop on arrays that hold NaN."""
    n = np.isfinite(a).sum(0)
    srt = np.sort(a, axis=0)  # NaN last
    lo = np.take_along_axis(srt, np.maximum((n - 1) // 2, 0)[None], 0)[0]
    hi = np.take_along_axis(srt, np.maximum(n // 2, 0)[None], 0)[0]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan)


class _quiet:
    """Silence numpy's 'All-NaN slice' warnings of nanmedian (a cell that was never valid)."""

    def __enter__(self):
        import warnings
        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter('ignore', RuntimeWarning)

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


def beam_flags(beam_velocity, thresholds, correlation=None, amplitude=None, outliers=None, slanted=None):
    """The beam rules on one ping: ``(masked beam velocities, per-cell flags (nc,) uint8,
    per-rule beam masks)``.

    ``beam_velocity``, ``correlation``, ``amplitude``: (nb, nc) as the ping carries them (either
    of the last two may be None); ``thresholds`` a `QCThresholds`; ``outliers`` an
    `OutlierDetector` of this head (None: no outlier test; it sees the velocities left after
    the other rules); ``slanted`` (nb,) bool: the beams the fish filter compares. A beam
    rejected by any rule is NaN in the returned velocities; a cell's bit is set when the rule
    rejected at least one of its beams that had a velocity."""
    b = np.array(beam_velocity, dtype=float, copy=True)
    had = np.isfinite(b)
    flags = np.zeros(b.shape[1], np.uint8)
    masks = {}
    th = thresholds
    for name, mask in (('low_correlation', below_threshold(correlation, th.correlation_min)),
                       ('low_amplitude', below_threshold(amplitude, th.amplitude_min_db)),
                       ('fish', fish_beams(amplitude, th.fish_db, slanted))):
        if mask is None or mask.shape != b.shape:
            continue
        hit = mask & had
        masks[name] = hit
        flags[hit.any(0)] |= FLAGS[name]
        b[mask] = np.nan
    if outliers is not None and th.outlier_k > 0:
        hit = outliers.update(b) & np.isfinite(b)
        masks['outlier'] = hit
        flags[hit.any(0)] |= FLAGS['outlier']
        b[hit] = np.nan
    return b, flags, masks


def cell_flags(ranges, beam_angle_deg, error, thresholds, surface_distance=None, bottom_distance=None):
    """The cell rules on one ping: ``(flags (nc,) uint8, rejected (nc,) bool)``.

    ``ranges`` (nc,) along-axis cell ranges (m); ``beam_angle_deg`` the slanted beams' angle;
    ``error`` (nc,) the error velocity (m/s, NaN: none) or None; ``surface_distance`` (upward
    head) / ``bottom_distance`` (downward head): the vertical distance to the boundary (m),
    None or NaN when unknown (that side-lobe rule is then not applied)."""
    r = np.asarray(ranges, float)
    flags = np.zeros(r.size, np.uint8)
    rejected = np.zeros(r.size, bool)
    for rule, distance in (('surface_side_lobe', surface_distance), ('bottom_side_lobe', bottom_distance)):
        if distance is None:
            continue
        hit = side_lobe_contaminated(r, distance, beam_angle_deg, margin_cells=thresholds.side_lobe_margin_cells)
        flags[hit] |= FLAGS[rule]
        rejected |= hit
    if error is not None and thresholds.error_velocity_max > 0:
        with np.errstate(invalid='ignore'):
            hit = np.abs(np.asarray(error, float)) > thresholds.error_velocity_max
        flags[hit] |= FLAGS['error_velocity']
        rejected |= hit
    return flags, rejected


def screen_ensemble(ens, thresholds, outliers=None, water_density=1025.0, gravity=9.81):
    """Every rule on one `adcp_ensemble.Ensemble` (as the drivers deliver it), offline.

    The surface distance of an upward head is its depth from the ensemble's gauge pressure
    (p / (rho g); none when p <= 0: in air, on a bench, or no sensor); the bottom distance of a downward head the smallest of its beams' bottom-track
    ranges. Returns ``(flags (nc,) uint8, valid (nc,) bool, masks)``: ``valid`` the cells that
    keep a velocity solution (`adcp_processing.beam_to_instrument`) after the screening,
    ``masks`` the beam masks per beam rule plus ``'cells'``: the cells the cell rules reject."""
    from .adcp_processing import beam_to_instrument
    e = np.asarray(ens.beam_vectors, float)
    axial = np.abs(e[:, 2])
    slanted = axial < np.cos(np.deg2rad(1.0))
    b, flags, masks = beam_flags(ens.beam_velocity, thresholds, ens.correlation, ens.amplitude, outliers,
                                 slanted if slanted.sum() >= 2 else None)
    _, err, valid = beam_to_instrument(b, e)
    surface = bottom = None
    if ens.orientation == 'up' and np.isfinite(ens.pressure_pa) and ens.pressure_pa > 0:
        surface = float(ens.pressure_pa) / (water_density * gravity)
    if ens.orientation == 'down' and ens.bottom_range is not None:
        br = np.asarray(ens.bottom_range, float)
        br = br[np.isfinite(br) & (br > 0)]
        bottom = float(br.min()) if br.size else None
    angle = float(np.rad2deg(np.arccos(np.mean(axial[slanted])))) if slanted.any() else 0.0
    cf, rejected = cell_flags(ens.ranges, angle, err, thresholds, surface, bottom)
    masks['cells'] = rejected
    return flags | cf, valid & ~rejected, masks


def rejected_fraction(flags, rule):
    """The fraction of cells whose ``flags`` (any shape) have ``rule``'s bit set."""
    f = np.asarray(flags)
    return float(np.mean((f & FLAGS[rule]) != 0)) if f.size else 0.0


def screen_cells(geom, z_offset, R_head, depth, error, flags, valid, thresholds, *, velocities=(),
                 bin_mapping='none', bottom_range=None, water_depth=0.0):
    """The cell rules of one ping as the correction node applies them: side lobes and error velocity.

    ``geom`` the head's `adcp_processing.HeadGeometry` (ranges, beam_angle, beam_vectors, slanted,
    orientation); ``z_offset`` (nc,) the cells' heights above the head in the body frame (its
    mean > 0: an upward head); ``R_head`` ENU <- head at the ping; ``depth`` the head's depth (m):
    the surface's distance for an upward head when > 0 (<= 0: in air, on a bench, or not known);
    a downward head's bottom distance is ``bottom_range`` (the ping's bottom track), else
    ``water_depth`` - ``depth`` when ``water_depth`` > 0. With ``bin_mapping`` the beam angle is
    that of the beam tilted most at the ping (its mapped cells reach the boundary's slant range
    first). Rejected cells become invalid in ``valid`` and NaN in each of ``velocities`` (arrays
    (nc, ...) changed in place); their bits are set in ``flags`` (changed in place)."""
    g = geom
    up = float(np.nanmean(z_offset)) > 0 if np.isfinite(z_offset).any() else g.orientation == 'up'
    if up:
        rule, distance = 'surface_distance', depth if depth > 0 else None
    else:
        rule, distance = 'bottom_distance', bottom_range
        if distance is None and water_depth > 0:
            distance = water_depth - depth
    beam_angle = g.beam_angle
    if bin_mapping != 'none' and g.slanted.any():
        cos_min = float(np.min(np.abs((g.beam_vectors[g.slanted] @ R_head.T)[:, 2])))
        beam_angle = float(np.rad2deg(np.arccos(np.clip(cos_min, 0.0, 1.0))))
    cf, rejected = cell_flags(g.ranges, beam_angle, error, thresholds, **{rule: distance})
    flags |= cf
    rejected &= valid
    for v in velocities:
        v[rejected] = np.nan
    valid &= ~rejected
    return rejected


def new_counts():
    """The screening's counts (the node's ``qc_*`` diagnostics): cells screened, cells each rule
    flagged, cells the screening left invalid."""
    return {'cells': 0, **{rule: 0 for rule in FLAGS}, 'rejected': 0}


def count_flags(counts, flags, valid):
    """Add one ping's ``flags`` (nc,) and ``valid`` (nc,) (after `screen_cells`) to ``counts``;
    rejected: flagged cells left invalid (a cell rule, or beam rules that left too few beams)."""
    counts['cells'] += int(flags.size)
    for name, bit in FLAGS.items():
        counts[name] += int(np.count_nonzero(flags & bit))
    counts['rejected'] += int(np.count_nonzero((flags != 0) & ~valid))
    return counts
