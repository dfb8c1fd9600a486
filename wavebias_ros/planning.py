"""Experiment planning: the per-cell table of predicted wave-induced ADCP biases.

Pure functions over the physics core (`wave_kinematics`, `platform`, `beam_geometry`,
`bias_kernels`, `semi_analytical_model`, `spectra`, `stokes_drift`): no printing, no
argument parsing, no ROS. `plan` takes a `PlanInputs` and returns one JSON-ready dict
(what ``wavebias bias --json`` prints); the table and the figure are drawn from it by
`wavebias_ros.cli.bias` and `wavebias_ros.plotting`.

Input errors raise `PlanningError`, whose ``option`` is the command-line spelling of
the offending setting (e.g. ``'--period'``) and whose message names it too.

Conventions: heights z in m, positive up from the mean sea surface; velocities ENU
(u east, v north) in m/s; wave directions in degrees NDBC (coming from, clockwise from
North); platform depth positive down.
"""
from dataclasses import dataclass, fields
import math

import numpy as np

from .beam_geometry import ADCPHead
from .bias_kernels import predict
from .dispersion import wavenumber
from .platform import VERTICAL_PATHS, Platform, describe_tilt_law, encounter_factor
from .semi_analytical_model import simulate
from .spectra import DirectionalSpectrum, jonswap, read_spectrum_file
from .stokes_drift import profile as stokes_profile
from .wave_kinematics import WaveField, depth_profiles

DEFAULT_DIRECTION = 270.0
DEFAULT_RANGES = tuple(float(r) for r in range(1, 21))  # 1 .. 20 m every 1 m
#: JONSWAP frequency grid: geometric, from JONSWAP_BAND[0] to JONSWAP_BAND[1] times the peak frequency.
JONSWAP_BAND = (0.5, 4.0)
JONSWAP_POINTS = 40
#: number of directions of the cos-2s spreading grid (every 5 deg)
SPREAD_DIRECTIONS = 72
#: the weakest spectral components, together carrying at most this fraction of the surface
#: Stokes drift, are dropped (`WaveField.strongest`; the prediction moves by about as much)
DROP_FRACTION = 1e-4
#: time steps per (encounter) period for a monochromatic simulation (exact average)
MONOCHROMATIC_STEPS = 400
#: the largest directional spread for which cos^{2s} spreading exists (s > 0): sqrt(2) rad
MAX_SPREAD_DEG = math.degrees(math.sqrt(2.0))
#: relative threshold below which a velocity component is called negligible
NEGLIGIBLE = 1e-3



class PlanningError(ValueError):
    """An impossible or inconsistent input; ``option`` is the offending command-line option."""

    def __init__(self, option, message):
        self.option = option
        super().__init__(message if option in message else f'{option}: {message}')


@dataclass
class PlanInputs:
    """All settings of a planning run (the ``wavebias bias`` options, same names).

    Wave: ``amplitude`` (m) or ``hs`` (m; a monochromatic wave of the same variance,
    a = hs / (2 sqrt 2), or a JONSWAP spectrum with ``jonswap``), ``period`` (s; the peak
    period for JONSWAP), ``direction`` (deg, coming from; None = 270), or ``spectrum``
    (a file for `read_spectrum_file`), ``spread`` (deg, cos-2s spreading of a frequency
    spectrum). Platform: ``depth`` (m, positive down), ``tilt`` or ``gamma``,
    ``propulsion`` (m/s), ``heading`` (deg), ``water_depth`` (m; None = deep),
    ``vertical_path`` ('material' or 'isobar': the surface through its depth the platform follows).
    ADCP: ``beams``, ``beam_angle``, ``orientation``, ``ranges`` (None = the default
    1..20 m clipped to the water column). Processing: ``vector``, ``attitude_corrected``,
    ``simulate``, ``seed``, ``duration`` (s).
    """
    amplitude: float = None
    hs: float = None
    period: float = None
    direction: float = None
    spectrum: str = None
    spread: float = None
    jonswap: bool = False
    depth: float = 0.0
    tilt: str = None
    gamma: object = None
    propulsion: float = 0.0
    heading: float = 0.0
    water_depth: float = None
    vertical_path: str = 'material'
    beams: int = 4
    beam_angle: float = 20.0
    orientation: str = 'down'
    ranges: object = None
    vector: bool = False
    attitude_corrected: bool = False
    simulate: bool = False
    seed: int = 1
    duration: float = 1800.0


# --- parsing helpers (shared with the CLI) ----------------------------------------------

def parse_ranges(text, option='--ranges'):
    """Cell ranges from ``'R1,R2,...'`` or ``'START:STOP:STEP'`` (STOP included) -> tuple of floats."""
    text = str(text).strip()
    try:
        if ':' in text:
            parts = [float(p) for p in text.split(':')]
            if len(parts) not in (2, 3):
                raise ValueError
            start, stop = parts[0], parts[1]
            step = parts[2] if len(parts) == 3 else 1.0
            if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step)) or step <= 0 or stop < start:
                raise PlanningError(option, f'{option} START:STOP:STEP needs STEP > 0 and STOP >= START, '
                                            f'not {text!r}')
            n = int(math.floor((stop - start) / step + 1e-9)) + 1
            if n > 10000:
                raise PlanningError(option, f'{option} {text!r} gives {n} cells; at most 10000')
            values = tuple(start + i * step for i in range(n))
        else:
            values = tuple(float(p) for p in text.replace(' ', '').split(',') if p != '')
    except PlanningError:
        raise
    except ValueError:
        raise PlanningError(option, f"{option} must be comma-separated numbers 'R1,R2,...' or "
                                    f"'START:STOP:STEP' (m), not {text!r}")
    if not values:
        raise PlanningError(option, f'{option} is empty')
    for r in values:
        if not math.isfinite(r) or r <= 0:
            raise PlanningError(option, f'{option} must be positive distances along the axis from '
                                        f'the head (m), not {r:g}')
    return values


def parse_gamma(text, option='--gamma'):
    """A tilt response gamma from a number string (complex allowed: ``0.5+0.2j``, ``-1``, ``0.3i``)."""
    if isinstance(text, (int, float, complex)) and not isinstance(text, bool):
        g = complex(text)
    else:
        s = str(text).strip().replace(' ', '').lower().replace('i', 'j')
        try:
            g = complex(s)
        except ValueError:
            raise PlanningError(option, f'{option} must be a number, complex allowed (e.g. -1, 0.5, '
                                        f'0.5+0.2j), not {text!r}')
    if not (math.isfinite(g.real) and math.isfinite(g.imag)):
        raise PlanningError(option, f'{option} must be finite, not {text!r}')
    return g


def format_gamma(g):
    """A gamma as a short string that `complex` reads back: '-1', '0.5+0.2j'."""
    g = complex(g)
    if g.imag == 0:
        return f'{g.real:g}'
    return f'{g.real:g}{g.imag:+g}j'


# --- building the physics objects --------------------------------------------------------

def _finite(option, value, positive=False, nonnegative=False, what=''):
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PlanningError(option, f'{option} must be a number, not {value!r}')
    if not math.isfinite(v):
        raise PlanningError(option, f'{option} must be finite, not {value!r}')
    if positive and v <= 0:
        raise PlanningError(option, f'{option} must be positive{what}, not {v:g}')
    if nonnegative and v < 0:
        raise PlanningError(option, f'{option} must not be negative{what}, not {v:g}')
    return v


def _check_spread(spread):
    s = _finite('--spread', spread, positive=True, what=' (deg)')
    if s is not None and s >= MAX_SPREAD_DEG:
        raise PlanningError('--spread', f'--spread must be below {MAX_SPREAD_DEG:.1f} deg (the widest '
                                        f'cos-2s spreading), not {s:g}')
    return s


def _spectrum_to_field(spec, water_depth, seed):
    var = spec.variance_per_cell()
    total = float(var.sum())
    if total <= 0:
        return None
    return spec.to_wavefield(water_depth, rng=seed).strongest(DROP_FRACTION)


def build_wave(inp):
    """(WaveField, wave-description dict, DirectionalSpectrum or None) for the wave settings."""
    water_depth = _finite('--water-depth', inp.water_depth, positive=True, what=' (m)')
    direction = _finite('--direction', inp.direction)
    spread = _check_spread(inp.spread)
    have_mono = inp.amplitude is not None or inp.hs is not None
    if inp.amplitude is not None and inp.hs is not None:
        raise PlanningError('--hs', '--amplitude and --hs are alternatives; give one')
    if inp.spectrum is not None:
        for opt, val in (('--amplitude', inp.amplitude), ('--hs', inp.hs), ('--period', inp.period)):
            if val is not None:
                raise PlanningError(opt, f'{opt} cannot be combined with --spectrum (the spectrum sets '
                                         f'the wave heights and periods)')
        if inp.jonswap:
            raise PlanningError('--jonswap', '--jonswap cannot be combined with --spectrum')
        return _wave_from_file(inp.spectrum, direction, spread, water_depth, inp.seed)
    if not have_mono:
        raise PlanningError('--amplitude', 'no wave given: use --amplitude A or --hs HS with '
                                           '--period T, or --spectrum FILE')
    period = _finite('--period', inp.period, positive=True, what=' (s)')
    if period is None:
        raise PlanningError('--period', '--period T (s) is required with --amplitude/--hs')
    direction = DEFAULT_DIRECTION if direction is None else direction
    if inp.jonswap:
        if inp.hs is None:
            raise PlanningError('--jonswap', '--jonswap needs --hs (significant wave height, m), '
                                             'not --amplitude')
        hs = _finite('--hs', inp.hs, positive=True, what=' (m) for a JONSWAP spectrum')
        fp = 1.0 / period
        f = fp * np.geomspace(JONSWAP_BAND[0], JONSWAP_BAND[1], JONSWAP_POINTS)
        S = jonswap(f, hs, period)
        spec = DirectionalSpectrum.from_frequency_spectrum(f, S, direction, spread, SPREAD_DIRECTIONS)
        field = _spectrum_to_field(spec, water_depth, inp.seed)
        desc = _spectrum_description(spec, field, 'jonswap', water_depth)
        desc.update(jonswap_band_hz=[float(f[0]), float(f[-1])], spread=spread)
        return field, desc, spec
    if spread is not None:
        raise PlanningError('--spread', '--spread needs --jonswap or a 2-column --spectrum file')
    if inp.hs is not None:
        hs = _finite('--hs', inp.hs, nonnegative=True, what=' (m)')
        amplitude = hs / (2.0 * math.sqrt(2.0))
    else:
        amplitude = _finite('--amplitude', inp.amplitude, nonnegative=True, what=' (m)')
        hs = 2.0 * math.sqrt(2.0) * amplitude
    field = WaveField.monochromatic(amplitude, period, direction, 0.0, water_depth)
    k = float(field.k[0])
    desc = {
        'kind': 'monochromatic',
        'amplitude': amplitude,
        'hs': hs,
        'period': period,
        'direction': direction,
        'direction_towards': float(np.mod(direction + 180.0, 360.0)),
        'water_depth': water_depth,
        'wavelength': 2 * math.pi / k,
        'k': k,
        'phase_speed': float(field.phase_speed[0]),
        'steepness': float(field.steepness[0]),
        'kh': None if water_depth is None else k * water_depth,
        'n_components': 1,
    }
    return field, desc, None


def _wave_from_file(path, direction, spread, water_depth, seed):
    try:
        data = read_spectrum_file(path)
        if isinstance(data, DirectionalSpectrum):
            if direction is not None:
                raise PlanningError('--direction', '--direction cannot be used with a 3-column '
                                                   '(directional) --spectrum file')
            if spread is not None:
                raise PlanningError('--spread', '--spread cannot be used with a 3-column '
                                                '(directional) --spectrum file')
            spec = data
            kind = 'directional spectrum'
        else:
            f, S = data
            keep = ~((f <= 0) & (S == 0))  # tolerate a zero-energy f = 0 row
            d = DEFAULT_DIRECTION if direction is None else direction
            spec = DirectionalSpectrum.from_frequency_spectrum(f[keep], S[keep], d, spread,
                                                               SPREAD_DIRECTIONS)
            kind = 'frequency spectrum'
    except PlanningError:
        raise
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise PlanningError('--spectrum', f'--spectrum: cannot read {path!r}: {exc}')
    field = _spectrum_to_field(spec, water_depth, seed)
    if field is None:
        raise PlanningError('--spectrum', f'--spectrum {path!r} has no wave energy')
    desc = _spectrum_description(spec, field, kind, water_depth)
    desc.update(file=str(path), spread=spread)
    return field, desc, spec


def _spectrum_description(spec, field, kind, water_depth):
    tp = float(spec.peak_period())
    kp = float(wavenumber(2 * math.pi / tp, water_depth))
    return {
        'kind': kind,
        'hs': float(spec.hs()),
        'period': tp,
        'direction': float(spec.mean_direction()),
        'direction_towards': float(np.mod(spec.mean_direction() + 180.0, 360.0)),
        'water_depth': water_depth,
        'wavelength': 2 * math.pi / kp,
        'k': kp,
        'phase_speed': 2 * math.pi / tp / kp,
        'steepness': float(spec.hs()) / (2 * math.sqrt(2.0)) * kp,
        'kh': None if water_depth is None else kp * water_depth,
        'n_components': len(field),
        'shortest_period': float(2 * math.pi / field.omega.max()),
        'frequency_range_hz': [float(spec.frequency[0]), float(spec.frequency[-1])],
    }


def build_platform(inp):
    """The `Platform` for the platform settings (tilt mode string or gamma)."""
    depth = _finite('--depth', inp.depth, what=' (m)')
    if depth < 0:
        raise PlanningError('--depth', f'--depth must be >= 0 m (positive down): a head at z = '
                                       f'{-depth:g} m would be above the sea surface')
    water_depth = _finite('--water-depth', inp.water_depth, positive=True, what=' (m)')
    if water_depth is not None and depth > water_depth:
        raise PlanningError('--depth', f'--depth {depth:g} m is deeper than --water-depth '
                                       f'{water_depth:g} m')
    if inp.gamma is not None and inp.tilt is not None:
        raise PlanningError('--gamma', '--gamma and --tilt are alternatives; give one')
    tilt = parse_gamma(inp.gamma) if inp.gamma is not None else (inp.tilt or 'none')
    if isinstance(tilt, str) and tilt not in ('none', 'hydrostatic', 'inertial'):
        raise PlanningError('--tilt', f"--tilt must be none, hydrostatic or inertial, not {tilt!r}")
    propulsion = _finite('--propulsion', inp.propulsion, what=' (m/s)')
    heading = _finite('--heading', inp.heading, what=' (deg)')
    if inp.vertical_path not in VERTICAL_PATHS:
        raise PlanningError('--vertical-path', f'--vertical-path must be one of {", ".join(VERTICAL_PATHS)}, '
                                               f'not {inp.vertical_path!r}')
    try:
        return Platform(depth=depth, tilt=tilt, propulsion=propulsion, heading=heading,
                        vertical_path=inp.vertical_path)
    except ValueError as exc:  # should not happen after the checks above
        raise PlanningError('--tilt' if inp.gamma is None else '--gamma', str(exc))


def resolve_ranges(inp, depth):
    """The cell ranges (m along the axis): the given ones, checked against the water column,
    or the default 1..20 m clipped to it."""
    water_depth = inp.water_depth
    up = inp.orientation == 'up'
    if inp.ranges is None:
        r = np.array(DEFAULT_RANGES)
        z = -depth + (r if up else -r)
        ok = z <= 1e-9
        if water_depth is not None:
            ok &= z >= -water_depth - 1e-9
        r = r[ok]
        if r.size == 0:
            room = depth if up else (water_depth - depth)
            opt = '--depth' if up else '--water-depth'
            raise PlanningError(opt, f'no cell of the default 1..20 m fits between the head at '
                                     f'--depth {depth:g} m and the {"surface" if up else "seabed"} '
                                     f'({room:g} m away, --orientation {inp.orientation}); give '
                                     f'--ranges')
        return tuple(float(x) for x in r)
    ranges = parse_ranges(inp.ranges) if isinstance(inp.ranges, str) else tuple(float(x) for x in inp.ranges)
    if not ranges:
        raise PlanningError('--ranges', '--ranges is empty')
    for x in ranges:
        if not math.isfinite(x) or x <= 0:
            raise PlanningError('--ranges', f'--ranges must be positive distances (m), not {x:g}')
    rmax = max(ranges)
    if up and rmax - depth > 1e-9:
        raise PlanningError('--ranges', f'--ranges up to {rmax:g} m from an upward-looking head at '
                                        f'--depth {depth:g} m reach above the sea surface '
                                        f'(z = +{rmax - depth:g} m); the farthest cell can be at '
                                        f'{depth:g} m')
    if not up and water_depth is not None and depth + rmax - water_depth > 1e-9:
        raise PlanningError('--ranges', f'--ranges up to {rmax:g} m below a head at --depth {depth:g} m '
                                        f'reach below the seabed at --water-depth {water_depth:g} m; '
                                        f'the farthest cell can be at {water_depth - depth:g} m')
    return ranges


def build_head(inp, depth):
    """The `ADCPHead` for the ADCP settings, its cells checked against the water column."""
    try:
        beams = int(inp.beams)
    except (TypeError, ValueError):
        raise PlanningError('--beams', f'--beams must be 3, 4 or 5, not {inp.beams!r}')
    if beams != inp.beams or beams not in (3, 4, 5):
        raise PlanningError('--beams', f'--beams must be 3, 4 or 5, not {inp.beams!r}')
    angle = _finite('--beam-angle', inp.beam_angle)
    if not 0.0 < angle < 90.0:
        raise PlanningError('--beam-angle', f'--beam-angle must lie in (0, 90) deg, not {angle:g}')
    if inp.orientation not in ('up', 'down'):
        raise PlanningError('--orientation', f"--orientation must be up or down, not {inp.orientation!r}")
    ranges = resolve_ranges(inp, depth)
    return ADCPHead(n_beams=beams, beam_angle=angle, orientation=inp.orientation, ranges=ranges)


def check_propulsion(field, platform):
    """Raise `PlanningError` naming --propulsion where the platform would ride a wave (eq. 62)."""
    up = platform.propulsion_vector
    up_k = field.k_hat @ up
    ride = np.abs(field.omega - field.k * up_k) <= 1e-6 * field.omega
    if np.any(ride):
        i = int(np.argmax(ride))
        raise PlanningError('--propulsion', f'--propulsion equals the phase speed of a wave: u_p along '
                                            f'the wave = {up_k[i]:.4g} m/s = c_ph of the '
                                            f'{2 * math.pi / field.omega[i]:.3g} s component; the '
                                            f'platform rides the wave and the biases are singular '
                                            f'(eq. 62)')
    try:
        encounter_factor(field.omega, field.k, field.k_hat, up)
    except ValueError:
        raise PlanningError('--propulsion', '--propulsion equals the phase speed of a wave: the '
                                            'platform rides the wave (eq. 62)')


def model_time(field, platform, monochromatic, duration):
    """Sample times for the semi-analytical model and a description of the averaging.

    Monochromatic: one encounter period 2 pi / |omega - k u_p . k_hat| in
    `MONOCHROMATIC_STEPS` uniform steps, no endpoint (the average is exact). Broadband:
    ``duration`` s with a time step of a tenth of the shortest (intrinsic or encounter) period.
    """
    up_k = field.k_hat @ platform.propulsion_vector
    omega_e = np.abs(field.omega - field.k * up_k)
    if monochromatic:
        T = 2 * math.pi / float(omega_e[0])
        t = np.arange(MONOCHROMATIC_STEPS) * (T / MONOCHROMATIC_STEPS)
        return t, {'duration': T, 'dt': T / MONOCHROMATIC_STEPS, 'n_steps': MONOCHROMATIC_STEPS,
                   'average': 'one encounter period (exact)'}
    duration = _finite('--duration', duration, positive=True, what=' (s)')
    fastest = max(float(field.omega.max()), float(omega_e.max()))
    dt = 2 * math.pi / fastest / 10.0
    n = int(math.floor(duration / dt)) + 1
    if n < 20:
        raise PlanningError('--duration', f'--duration {duration:g} s is shorter than two of the '
                                          f'shortest wave periods ({20 * dt:.3g} s needed)')
    t = np.arange(n) * dt
    return t, {'duration': duration, 'dt': dt, 'n_steps': n, 'average': 'Hann-weighted'}


def plan_warnings(field, platform, wave):
    """Notes on where the second-order theory is stretched (a list of strings)."""
    out = []
    a2 = field.amplitude ** 2
    strong = a2 >= 0.01 * a2.max() if a2.max() > 0 else np.zeros(a2.shape, bool)
    if platform.propulsion != 0 and np.any(strong):
        ratio = (field.k_hat @ platform.propulsion_vector) / field.phase_speed
        near = strong & (ratio > 0.7) & (ratio < 1.3)
        if np.any(near):
            i = int(np.argmax(np.where(near, -np.abs(1.0 - ratio), -np.inf)))
            out.append(f'u_p / c_ph = {ratio[i]:.3g} for the {2 * math.pi / field.omega[i]:.3g} s '
                       f'component: near the singularity of eq. (62) the platform excursions are '
                       f'large and the linearised prediction can be off by 10% or more (Fig. 13); '
                       f'compare with --simulate')
    steep = float(np.max(field.steepness)) if wave['kind'] == 'monochromatic' else float(wave['steepness'])
    if steep > 0.1:
        out.append(f'steepness ak = {steep:.3g} > 0.1: the second-order theory assumes small ak; '
                   f'compare with --simulate')
    return out


# --- the plan --------------------------------------------------------------------------

def _negligible(values, scale):
    """True when every value is negligible next to ``scale`` (relative `NEGLIGIBLE`, absolute 1e-9 m/s)."""
    m = float(np.max(np.abs(values))) if np.size(values) else 0.0
    return m <= max(NEGLIGIBLE * scale, 1e-9)


def inputs_echo(inp, ranges):
    """The settings as a JSON-ready dict (gamma as a string, ranges resolved)."""
    out = {}
    for f in fields(PlanInputs):
        out[f.name] = getattr(inp, f.name)
    out['gamma'] = None if inp.gamma is None else format_gamma(parse_gamma(inp.gamma))
    out['tilt'] = None if inp.gamma is not None else (inp.tilt or 'none')
    out['ranges'] = [float(r) for r in ranges]
    out['direction'] = None if inp.direction is None else float(inp.direction)
    return out


def plan(inp, stokes_points=0):
    """Predict (and optionally simulate) the wave-induced biases per cell.

    Returns a dict: ``inputs`` (the settings, resolved), ``wave`` (derived facts:
    wavelength, k, phase speed, ...), ``platform`` (depth, tilt gamma, encounter facts),
    ``stokes_drift_surface`` [u, v] and ``platform_stokes_drift`` [u, v] (m/s),
    ``cells``: per cell ``range`` (m along the axis), ``z`` (m, positive up),
    ``motion_u`` ... ``total_v`` (m/s, ENU), ``stokes_u``/``stokes_v`` (the Stokes drift
    at the cell's height, for reference) and, when ``simulate``, ``model_relative_u``/``_v``
    (the model's mean relative velocity as the ADCP reports it) and ``model_u``/``model_v``
    (its bias: that minus the wave-free relative velocity -u_p, i.e. equal to it unless
    the platform is propelled; comparable with ``total_u``/``total_v``);
    ``model`` (the time grid and averaging) when simulating; and, when ``stokes_points``
    > 0, ``stokes_profile`` (``z``, ``u``, ``v`` on a fine grid, for the figure).
    """
    if not isinstance(inp, PlanInputs):
        raise TypeError('plan() takes a PlanInputs')
    if isinstance(inp.seed, bool) or not isinstance(inp.seed, (int, np.integer)):
        raise PlanningError('--seed', f'--seed must be an integer, not {inp.seed!r}')
    _finite('--duration', inp.duration, positive=True, what=' (s)')
    field, wave, spec = build_wave(inp)
    platform = build_platform(inp)
    head = build_head(inp, platform.depth)
    check_propulsion(field, platform)
    try:
        bias = predict(field, platform, head, vector=inp.vector,
                       attitude_corrected=inp.attitude_corrected)
    except ValueError as exc:
        if 'phase speed' in str(exc) or 'rides' in str(exc):
            raise PlanningError('--propulsion', f'--propulsion equals the phase speed of a wave: {exc}')
        raise PlanningError('--ranges', f'cannot predict the biases: {exc}')

    z = np.asarray(bias.z, dtype=float)
    stokes_cells = stokes_profile(field, z)  # (nc, 2)
    stokes_surface = stokes_profile(field, np.array(0.0))
    total = bias.total

    model = None
    model_info = None
    if inp.simulate:
        mono = wave['kind'] == 'monochromatic'
        t, model_info = model_time(field, platform, mono, inp.duration)
        frame = 'earth' if inp.attitude_corrected else 'uncorrected'
        res = simulate(field, platform, head, t, vector=inp.vector, frame=frame)
        model_relative = res.mean if mono else res.weighted_mean()
        # the bias: the mean relative velocity minus the wave-free one, -u_p (zero when drifting)
        model = model_relative.copy()
        model[:, :2] += platform.propulsion_vector[None, :]
        model_info.update(frame=frame, seed=int(inp.seed) if not mono else None)

    cells = []
    for i in range(z.size):
        c = {'range': float(head.ranges[i]), 'z': float(z[i])}
        for name, arr in (('motion', bias.motion), ('sweep', bias.sweep),
                          ('rotation', bias.rotation), ('total', total)):
            c[f'{name}_u'] = float(arr[i, 0])
            c[f'{name}_v'] = float(arr[i, 1])
        c['stokes_u'] = float(stokes_cells[i, 0])
        c['stokes_v'] = float(stokes_cells[i, 1])
        if model is not None:
            c['model_u'] = float(model[i, 0])
            c['model_v'] = float(model[i, 1])
            c['model_relative_u'] = float(model_relative[i, 0])
            c['model_relative_v'] = float(model_relative[i, 1])
        cells.append(c)

    gamma_p, _ = encounter_factor(field.omega, field.k, field.k_hat, platform.propulsion_vector)
    tilt = platform.tilt
    plat = {
        'depth': float(platform.depth),
        'z0': float(platform.z0) + 0.0,
        'tilt': tilt if isinstance(tilt, str) else 'gamma',
        'gamma': None if isinstance(tilt, str) else format_gamma(tilt),
        'propulsion': float(platform.propulsion),
        'heading': float(platform.heading),
        'vertical_path': platform.vertical_path,
        # gamma_p of the (peak) component: horizontal excursion gain (eq. 62)
        'encounter_factor': float(gamma_p[int(np.argmax(field.amplitude))]),
        # the tilt law the setting assumes (docs/derivations.md sections 5, 6)
        'tilt_law': describe_tilt_law(tilt, finite_depth=field.depth is not None and platform.depth > 0),
    }
    if field.depth is not None:
        # isobar slope / material-surface slope at the head, peak component: how far the hydrostatic
        # (isobar) and the material-surface laws differ
        _, fs0, fp0 = depth_profiles(field.k[int(np.argmax(field.amplitude))], platform.z0, field.depth)
        plat['isobar_to_material_slope'] = float(fp0 / fs0) if fs0 > 0 else None

    scale = max(float(np.max(np.abs(total[:, :2]))) if total.size else 0.0,
                max((float(np.max(np.abs(getattr(bias, n)[:, :2]))) for n in ('motion', 'sweep', 'rotation')),
                    default=0.0))
    if model is not None:
        scale = max(scale, float(np.max(np.abs(model[:, :2]))))
    show = {}
    for j, comp in enumerate('uv'):
        arrays = [getattr(bias, n)[:, j] for n in ('motion', 'sweep', 'rotation')] + [total[:, j]]
        if model is not None:
            arrays.append(model[:, j])
        show[comp] = not _negligible(np.concatenate(arrays), scale)
    if not show['u'] and not show['v']:
        show['u'] = True

    out = {
        'inputs': inputs_echo(inp, head.ranges),
        'warnings': plan_warnings(field, platform, wave),
        'wave': wave,
        'platform': plat,
        'adcp': {
            'sampler': 'vector' if inp.vector else 'adcp',
            'beams': int(head.n_beams),
            'beam_angle': float(head.beam_angle),
            'orientation': head.orientation,
            'n_cells': int(z.size),
            'attitude_corrected': bool(inp.attitude_corrected),
        },
        'stokes_drift_surface': [float(stokes_surface[0]), float(stokes_surface[1])],
        'platform_stokes_drift': [float(bias.platform_stokes[0]), float(bias.platform_stokes[1])],
        'components_shown': [c for c in 'uv' if show[c]],
        'cells': cells,
    }
    if model_info is not None:
        out['model'] = model_info
    if stokes_points and stokes_points > 0:
        top = 0.0
        bottom = min(float(z.min()), platform.z0)
        bottom = bottom - 0.05 * max(top - bottom, 1.0)
        if inp.water_depth is not None:
            bottom = max(bottom, -float(inp.water_depth))
        zz = np.linspace(bottom, top, int(stokes_points))
        sp = stokes_profile(field, zz)
        out['stokes_profile'] = {'z': zz.tolist(), 'u': sp[:, 0].tolist(), 'v': sp[:, 1].tolist()}
    return out
