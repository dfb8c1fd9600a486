"""``wavebias bias``: predict the wave-induced biases of an ADCP on a moving platform.

A planning tool: give a wave (monochromatic, a frequency or directional spectrum, or
JONSWAP), a platform (depth, tilt response, propulsion) and an ADCP (beams, beam
angle, orientation, cell ranges); get the per-cell motion, sweeping and
frame-rotation biases of the mean relative velocity (Shcherbina & D'Asaro, sections
3-7, Table 1), optionally checked against the semi-analytical model and drawn as the
paper's profile figure. The numbers come from `wavebias_ros.planning`; this module only
parses, formats and reports.
"""
import argparse
import json
import math
import sys
from typing import Optional

from ..planning import PlanInputs, PlanningError, plan

HELP = 'predict wave-induced ADCP biases per cell for a wave, platform and ADCP (planning tool)'

EPILOG = """\
conventions: z is height in m, positive up from the mean sea surface (cells below the
surface have z < 0); u is east, v north; wave directions are NDBC degrees (coming FROM,
clockwise from North: 270 = waves travelling east); --depth is positive down. Biases
are of the mean relative velocity the ADCP reports (platform velocity not added), in
cm/s in the table and m/s in --json. total = motion + sweep + rotation.

rotation is the frame-rotation bias. With --attitude-corrected the velocities are
rotated to earth with the true attitude before averaging; rotation is then what
remains after the correction: zero for the ideal --vector sampler (as in the paper)
but not for a real ADCP, whose beams sample different velocities (a result beyond
the paper).

negative numbers starting with '-' that are not plain numbers need '=': e.g.
--gamma=-0.5+0.2j.

examples:
  wavebias bias --amplitude 0.5 --period 8 --tilt hydrostatic
  wavebias bias --hs 2 --period 10 --jonswap --spread 30 --depth 50 --orientation up --ranges 5:45:5
  wavebias bias --amplitude 0.2 --period 8 --tilt inertial --simulate --plot bias.png
  wavebias bias --spectrum spec.txt --direction 240 --json
"""


def add_arguments(parser):
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    w = parser.add_argument_group('wave (--amplitude or --hs with --period, or --spectrum)')
    w.add_argument('--amplitude', type=float, metavar='M', help='wave amplitude a (m)')
    w.add_argument('--hs', type=float, metavar='M',
                   help='significant wave height (m): a monochromatic wave of the same variance, '
                        'a = Hs / (2 sqrt 2); with --jonswap a JONSWAP spectrum')
    w.add_argument('--period', type=float, metavar='S', help='wave period (s); the peak period with --jonswap')
    w.add_argument('--direction', type=float, metavar='DEG', default=None,
                   help='direction the waves come from (deg clockwise from North; default 270 = '
                        'travelling east)')
    w.add_argument('--spectrum', metavar='FILE',
                   help='spectrum file: 2 columns f (Hz), S(f) (m^2/Hz), with --direction and --spread; '
                        'or 3 columns f (Hz), direction (deg, from), S (m^2/Hz/deg) on a full grid')
    w.add_argument('--spread', type=float, metavar='DEG',
                   help='directional spread (deg, cos-2s) of a --jonswap or 2-column spectrum; '
                        'default: unidirectional')
    w.add_argument('--jonswap', action='store_true',
                   help='use a JONSWAP spectrum of --hs and peak period --period instead of one wave')

    p = parser.add_argument_group('platform')
    p.add_argument('--depth', type=float, default=0.0, metavar='M',
                   help='depth of the ADCP head (m, positive down; default 0: at the surface)')
    p.add_argument('--tilt', choices=('none', 'hydrostatic', 'inertial'), default=None,
                   help='tilt response: none (upright), hydrostatic (follows effective gravity: the '
                        'isobar law, gamma = -1 in deep water), inertial (follows the material line, '
                        'gamma = +1); default none. In finite depth --gamma=-1 is the material-surface '
                        'law; --plot then draws the other of the two laws\' total dashed')
    p.add_argument('--gamma', metavar='G', default=None,
                   help='tilt response factor gamma relative to the wave slope (eq. 22), complex '
                        'allowed (e.g. 0.5+0.2j; arg > 0: the tilt leads the slope); '
                        'instead of --tilt')
    p.add_argument('--propulsion', type=float, default=0.0, metavar='M_PER_S',
                   help='through-the-water speed along the heading (m/s, default 0), keeping to '
                        'the isobaric surface (section 5)')
    p.add_argument('--heading', type=float, default=0.0, metavar='DEG',
                   help='compass heading of the platform and the ADCP\'s beam 1 (deg clockwise from '
                        'North, default 0)')
    p.add_argument('--water-depth', type=float, default=None, metavar='M',
                   help='water depth (m) for finite-depth waves (section 6); default: deep water')
    p.add_argument('--vertical-path', choices=('material', 'isobar'), default='material',
                   help='the surface through its depth the platform follows: material (default: a '
                        'drifting float, or a propelled platform as in the paper) or isobar (a vehicle '
                        'holding its depth on a pressure sensor); they differ in finite depth only')

    a = parser.add_argument_group('ADCP')
    a.add_argument('--beams', type=int, default=4, metavar='N', help='number of beams: 3, 4 or 5 (default 4)')
    a.add_argument('--beam-angle', type=float, default=20.0, metavar='DEG',
                   help='beam angle from the axis (deg, default 20)')
    a.add_argument('--orientation', choices=('up', 'down'), default='down',
                   help='looking up or down (default down)')
    a.add_argument('--ranges', metavar='R1,R2,...', default=None,
                   help='cell centres along the axis from the head (m), comma-separated or '
                        'START:STOP[:STEP]; default 1..20 m every 1 m, cut at the surface or seabed')
    a.add_argument('--vector', action='store_true',
                   help='use the ideal vector sampler on the axis (the paper\'s "vector" column) '
                        'instead of the beams')
    a.add_argument('--attitude-corrected', action='store_true',
                   help='rotate velocities to earth with the true attitude before averaging, in '
                        'both prediction and model (see the note on rotation below)')

    m = parser.add_argument_group('model and output')
    m.add_argument('--simulate', action='store_true',
                   help='also run the semi-analytical model (section 2.2): model_u/v is its mean '
                        'relative velocity as the ADCP reports it (attitude-corrected only with '
                        '--attitude-corrected), less the wave-free -u_p when propelled; one '
                        'encounter period for a single wave (exact), --duration for a spectrum '
                        '(a directional one can take tens of seconds)')
    m.add_argument('--seed', type=int, default=1, help='random-phase seed for spectra (default 1)')
    m.add_argument('--duration', type=float, default=1800.0, metavar='S',
                   help='model record length for spectra (s, default 1800)')
    m.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    m.add_argument('--plot', metavar='FILE.png', default=None,
                   help='write the profile figure (bias components against z, Stokes drift for '
                        'reference) to FILE.png')
    parser.set_defaults(_bias_parser=parser)


def inputs_from_args(args):
    """The `PlanInputs` of parsed arguments."""
    return PlanInputs(
        amplitude=args.amplitude, hs=args.hs, period=args.period, direction=args.direction,
        spectrum=args.spectrum, spread=args.spread, jonswap=args.jonswap,
        depth=args.depth, tilt=args.tilt, gamma=args.gamma, propulsion=args.propulsion,
        heading=args.heading, water_depth=args.water_depth, vertical_path=args.vertical_path,
        beams=args.beams, beam_angle=args.beam_angle, orientation=args.orientation,
        ranges=args.ranges, vector=args.vector, attitude_corrected=args.attitude_corrected,
        simulate=args.simulate, seed=args.seed, duration=args.duration)


def _error(prog, message):
    sys.stderr.write(f'usage: {prog} [options]  (see {prog} --help)\n')
    sys.stderr.write(f'{prog}: error: {message}\n')
    return 2


def run(args):
    """The command line's adapter: the parsed arguments -> `bias`."""
    parser = getattr(args, '_bias_parser', None)
    return bias(inputs_from_args(args), as_json=args.json, plot=args.plot,
                prog=parser.prog if parser is not None else 'wavebias bias')


def bias(inputs: PlanInputs, *, as_json: bool = False, plot: Optional[str] = None,
         prog: str = 'wavebias bias') -> int:
    """Print the bias prediction (`planning.plan`) of ``inputs`` as the table or, ``as_json``,
    one JSON object; with ``plot``, draw the profile figure into that PNG; returns the exit
    status (2 for inputs `plan` refuses)."""
    try:
        result = plan(inputs, stokes_points=200 if plot else 0)
    except PlanningError as exc:
        return _error(prog, str(exc))
    if plot:
        try:
            from ..plotting import plot_profile
            plot_profile(result, plot, alternative=other_tilt_law(inputs, result))
        except ImportError as exc:
            return _error(prog, f'--plot needs matplotlib: {exc}')
        except (OSError, ValueError) as exc:
            return _error(prog, f'--plot: cannot write {plot!r}: {exc}')
        result.pop('stokes_profile', None)
    if as_json:
        sys.stdout.write(json.dumps(result, indent=1) + '\n')
    else:
        sys.stdout.write(format_table(result))
    if plot:
        sys.stderr.write(f'wavebias bias: wrote {plot}\n')
    return 0


def other_tilt_law(inputs: PlanInputs, result):
    """In finite depth, below the surface, for a hydrostatic platform (the isobar law) or gamma = -1
    (the material-surface law): ``(label, plan result)`` of the other of the two laws (prediction
    only), for the figure; otherwise None (docs/derivations.md section 6)."""
    import dataclasses
    plat = result['platform']
    if result['wave']['water_depth'] is None or plat['depth'] <= 0:
        return None
    if plat['tilt'] == 'hydrostatic':
        other, label = dataclasses.replace(inputs, tilt=None, gamma='-1', simulate=False), \
            'total, material-surface law (gamma = -1)'
    elif plat['tilt'] == 'gamma' and plat['gamma'] == '-1':
        other, label = dataclasses.replace(inputs, tilt='hydrostatic', gamma=None, simulate=False), \
            'total, isobar law (hydrostatic)'
    else:
        return None
    try:
        return label, plan(other)
    except PlanningError:
        return None


# --- the table -------------------------------------------------------------------------

def _cm(x):
    """m/s -> cm/s, rounding-off noise (below 1e-9 cm/s) shown as 0."""
    v = 100.0 * x
    return 0.0 if abs(v) < 1e-9 else v


def _decimals(values_cm):
    m = max((abs(v) for v in values_cm), default=0.0)
    if m <= 0 or not math.isfinite(m):
        return 3
    return int(min(6, max(1, 3 - math.floor(math.log10(m)))))


def _wave_lines(wave, stokes):
    deep = 'deep water' if wave['water_depth'] is None else \
        f'water depth {wave["water_depth"]:g} m (kh = {wave["kh"]:.3g})'
    towards = f'from {wave["direction"]:.1f} deg (towards {wave["direction_towards"]:.1f} deg)'
    if wave['kind'] == 'monochromatic':
        first = (f'monochromatic  a = {wave["amplitude"]:.4g} m (Hs = {wave["hs"]:.4g} m)  '
                 f'T = {wave["period"]:.4g} s  {towards}  {deep}')
        at = ''
    else:
        src = 'JONSWAP' if wave['kind'] == 'jonswap' else f'{wave["kind"]} {wave.get("file", "")}'
        spread = wave.get('spread')
        spread_txt = '' if wave['kind'] == 'directional spectrum' else \
            ('  unidirectional' if spread is None else f'  spread {spread:g} deg')
        first = (f'{src.strip()}  Hs = {wave["hs"]:.4g} m  Tp = {wave["period"]:.4g} s  mean {towards}'
                 f'{spread_txt}  {deep}  ({wave["n_components"]} components)')
        at = ' at the peak'
    su, sv = stokes
    mag = math.hypot(su, sv)
    dir_to = math.degrees(math.atan2(su, sv)) % 360.0 if mag > 0 else 0.0
    return [
        first,
        f'wavelength{at} = {wave["wavelength"]:.4g} m  k = {wave["k"]:.4g} rad/m  '
        f'c_ph = {wave["phase_speed"]:.4g} m/s  steepness ak = {wave["steepness"]:.3g}',
        f'surface Stokes drift = {_cm(mag):.4g} cm/s towards {dir_to:.1f} deg '
        f'(u {_cm(su):.4g}, v {_cm(sv):.4g} cm/s)',
    ]


def format_table(result):
    """The readable table: a header block with the inputs and wave facts, then one row per cell."""
    wave, plat, adcp, inputs = result['wave'], result['platform'], result['adcp'], result['inputs']
    lines = ["wavebias bias: predicted wave-induced biases of the mean relative velocity "
             "(Shcherbina & D'Asaro)"]
    wl = _wave_lines(wave, result['stokes_drift_surface'])
    lines.append('wave      ' + wl[0])
    lines += ['          ' + x for x in wl[1:]]
    tilt = plat['tilt'] if plat['gamma'] is None else f'gamma = {plat["gamma"]}'
    prop = f'propulsion {plat["propulsion"]:g} m/s' + (
        f' (gamma_p = {plat["encounter_factor"]:.4g})' if plat['propulsion'] != 0 else '')
    lines.append(f'platform  depth {plat["depth"]:g} m  tilt {tilt}  {prop}  heading {plat["heading"]:g} deg'
                 + ('  on the isobar' if plat.get('vertical_path') == 'isobar' else ''))
    lines.append(f'tilt law  {plat["tilt_law"]}')
    ratio = plat.get('isobar_to_material_slope')
    if ratio is not None and plat['depth'] > 0 and plat['tilt'] in ('hydrostatic', 'gamma'):
        lines.append(f'          here Fp/Fs = {ratio:.4g} (peak component): isobar slope / material-surface slope')
    pu, pv = result['platform_stokes_drift']
    lines.append(f'          platform Stokes drift (u, v) = ({_cm(pu):.4g}, {_cm(pv):.4g}) cm/s')
    ranges = inputs['ranges']
    if adcp['sampler'] == 'vector':
        samp = 'ideal vector sampler on the axis'
    else:
        samp = f'ADCP, {adcp["beams"]} beams at {adcp["beam_angle"]:g} deg'
    lines.append(f'sampler   {samp}, looking {adcp["orientation"]}, {adcp["n_cells"]} cells at '
                 f'{min(ranges):g}..{max(ranges):g} m; '
                 + ('attitude-corrected' if adcp['attitude_corrected'] else 'no attitude correction'))
    model = result.get('model')
    if model is not None:
        extra = '' if model.get('seed') is None else f', seed {model["seed"]}'
        lines.append(f'model     semi-analytical model, {model["n_steps"]} steps over {model["duration"]:.4g} s '
                     f'({model["average"]}{extra})')
    lines.append('')

    shown = result['components_shown']
    names = [('motion', 'motion'), ('sweep', 'sweep'), ('rotation', 'rotation'), ('total', 'total')]
    if model is not None:
        names.append(('model', 'model'))
    cols = [(f'{key}_{c}', f'{label}_{c}') for c in shown for key, label in names]
    cells = result['cells']
    values = [_cm(cell[k]) for cell in cells for k, _ in cols]
    dec = _decimals(values)
    w = max(10, max(len(h) for _, h in cols) + 1)
    head = f'{"range":>7} {"z":>8}' + ''.join(f'{h:>{w}}' for _, h in cols)
    unit = f'{"m":>7} {"m":>8}' + ''.join(f'{"cm/s":>{w}}' for _ in cols)
    lines += [head, unit]
    for cell in cells:
        lines.append(f'{cell["range"]:7.2f} {cell["z"]:8.2f}'
                     + ''.join(f'{_cm(cell[k]):{w}.{dec}f}' for k, _ in cols))
    lines.append('')
    notes = ['total = motion + sweep + rotation.']
    if model is not None:
        notes.append('model = the semi-analytical model\'s mean relative velocity'
                     + (' minus the wave-free -u_p (its bias).' if plat['propulsion'] != 0 else '.'))
    hidden = [c for c in 'uv' if c not in shown]
    if hidden:
        notes.append(f'{hidden[0]} components are negligible (< 0.1% of the largest bias) and not shown; '
                     f'see --json.')
    if adcp['attitude_corrected']:
        notes.append('rotation is what remains after attitude correction (zero for a vector sampler, '
                     'not for a real ADCP: beyond the paper).')
    lines += ['note: ' + n for n in notes]
    lines += ['warning: ' + n for n in result.get('warnings', [])]
    return '\n'.join(lines) + '\n'
