"""The planning tool ``wavebias bias``: options, JSON, table, model check, errors, figure."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.bias_kernels import predict
from wavebias_ros.cli import main
from wavebias_ros.platform import Platform
from wavebias_ros.spectra import DirectionalSpectrum, jonswap
from wavebias_ros.wave_kinematics import WaveField

COMPONENTS = ('motion', 'sweep', 'rotation', 'total')
CELL_KEYS = {'z', 'motion_u', 'motion_v', 'sweep_u', 'sweep_v', 'rotation_u', 'rotation_v',
             'total_u', 'total_v'}


def call(capsys, *argv):
    """Run ``wavebias bias ARGV`` in-process; return (exit status, stdout, stderr)."""
    try:
        rc = main(['bias', *[str(a) for a in argv]])
    except SystemExit as exc:  # argparse-level errors
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def run_json(capsys, *argv):
    rc, out, err = call(capsys, *argv, '--json')
    assert rc == 0, err
    return json.loads(out)


def cell_array(result, key):
    return np.array([c[key] for c in result['cells']])


# --- JSON and agreement with the physics core ------------------------------------------

def test_json_keys_and_values_equal_predict(capsys):
    res = run_json(capsys, '--amplitude', 0.3, '--period', 7, '--direction', 250, '--tilt', 'inertial',
                   '--depth', 2, '--ranges', '1,3,5,8', '--heading', 30, '--beam-angle', 25)
    assert {'inputs', 'cells', 'stokes_drift_surface', 'platform_stokes_drift'} <= set(res)
    assert len(res['cells']) == 4
    for c in res['cells']:
        assert CELL_KEYS <= set(c)
        assert 'model_u' not in c
    inputs = res['inputs']
    for key in ('amplitude', 'hs', 'period', 'direction', 'spectrum', 'spread', 'jonswap', 'depth',
                'tilt', 'gamma', 'propulsion', 'heading', 'water_depth', 'beams', 'beam_angle',
                'orientation', 'ranges', 'vector', 'attitude_corrected', 'simulate', 'seed', 'duration'):
        assert key in inputs
    assert inputs['ranges'] == [1.0, 3.0, 5.0, 8.0]
    assert inputs['tilt'] == 'inertial' and inputs['beam_angle'] == 25.0

    field = WaveField.monochromatic(0.3, 7.0, 250.0)
    platform = Platform(depth=2.0, tilt='inertial', heading=30.0)
    head = ADCPHead(n_beams=4, beam_angle=25.0, orientation='down', ranges=(1, 3, 5, 8))
    b = predict(field, platform, head)
    np.testing.assert_allclose(cell_array(res, 'z'), b.z, rtol=0, atol=1e-12)
    for name in COMPONENTS:
        for j, comp in enumerate('uv'):
            np.testing.assert_allclose(cell_array(res, f'{name}_{comp}'), getattr(b, name)[:, j],
                                       rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res['platform_stokes_drift'], b.platform_stokes[:2], rtol=1e-12, atol=1e-15)
    us0 = float(field.surface_stokes_drift[0])
    np.testing.assert_allclose(res['stokes_drift_surface'], us0 * field.k_hat[0], rtol=1e-12, atol=1e-15)
    wave = res['wave']
    assert wave['wavelength'] == pytest.approx(2 * np.pi / field.k[0])
    assert wave['phase_speed'] == pytest.approx(field.phase_speed[0])


@pytest.mark.parametrize('argv', [
    ('--amplitude', 0.4, '--period', 6, '--tilt', 'hydrostatic'),
    ('--amplitude', 0.4, '--period', 6, '--tilt', 'inertial', '--beams', 3, '--heading', 70,
     '--direction', 200),
    ('--amplitude', 0.4, '--period', 6, '--gamma=-0.5+0.2j', '--beams', 5, '--propulsion', 1.5,
     '--heading', 120),
    ('--amplitude', 0.4, '--period', 6, '--tilt', 'inertial', '--depth', 15, '--orientation', 'up',
     '--water-depth', 40, '--attitude-corrected'),
    ('--amplitude', 0.4, '--period', 6, '--tilt', 'hydrostatic', '--vector'),
])
def test_total_is_sum_of_components(capsys, argv):
    res = run_json(capsys, *argv)
    for c in res['cells']:
        for comp in 'uv':
            s = c[f'motion_{comp}'] + c[f'sweep_{comp}'] + c[f'rotation_{comp}']
            assert c[f'total_{comp}'] == pytest.approx(s, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize('vector', [False, True])
@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial'])
@pytest.mark.parametrize('orientation,depth', [('down', 0), ('up', 20)])
def test_simulate_agrees_with_prediction(capsys, vector, tilt, orientation, depth):
    argv = ['--amplitude', 0.2, '--period', 8, '--tilt', tilt, '--orientation', orientation,
            '--depth', depth, '--simulate']
    if vector:
        argv.append('--vector')
    res = run_json(capsys, *argv)
    total = cell_array(res, 'total_u')
    model = cell_array(res, 'model_u')
    peak = np.abs(total).max()
    assert peak > 0
    assert np.abs(model - total).max() <= 0.02 * peak
    assert res['model']['n_steps'] == 400
    assert res['model']['frame'] == 'uncorrected'
    # nothing across the waves
    assert np.abs(cell_array(res, 'model_v')).max() <= 1e-3 * peak


def test_simulate_attitude_corrected_and_propelled(capsys):
    res = run_json(capsys, '--amplitude', 0.2, '--period', 8, '--tilt', 'inertial', '--simulate',
                   '--attitude-corrected', '--propulsion', 2, '--heading', 90, '--ranges', '2:20:3')
    assert res['model']['frame'] == 'earth'
    total, model = cell_array(res, 'total_u'), cell_array(res, 'model_u')
    assert np.abs(model - total).max() <= 0.02 * np.abs(total).max()
    # the raw mean relative velocity includes the water streaming past at -u_p
    np.testing.assert_allclose(cell_array(res, 'model_relative_u'), model - 2.0, atol=1e-12)
    # one encounter period: 2 pi / (omega - k u_p)
    f = WaveField.monochromatic(0.2, 8.0)
    assert res['model']['duration'] == pytest.approx(2 * np.pi / (f.omega[0] - f.k[0] * 2.0))


def test_attitude_corrected_vector_has_no_rotation_bias(capsys):
    res = run_json(capsys, '--amplitude', 0.3, '--period', 7, '--tilt', 'inertial', '--vector',
                   '--attitude-corrected')
    rot = np.concatenate([cell_array(res, 'rotation_u'), cell_array(res, 'rotation_v')])
    assert np.abs(rot).max() <= 1e-15
    assert np.abs(cell_array(res, 'total_u')).max() > 1e-4
    # a real ADCP keeps a residual after attitude correction (beyond the paper)
    res = run_json(capsys, '--amplitude', 0.3, '--period', 7, '--tilt', 'inertial', '--attitude-corrected')
    assert np.abs(cell_array(res, 'rotation_u')).max() > 1e-5


def test_direction_convention(capsys):
    # upward-looking from depth: the motion bias points where the waves go (Table 1, R_u > 1)
    base = ('--amplitude', 0.3, '--period', 7, '--depth', 12, '--orientation', 'up')
    east = run_json(capsys, *base)  # default: from 270 = travelling east
    assert east['inputs']['direction'] is None and east['wave']['direction'] == 270.0
    u, v = cell_array(east, 'total_u'), cell_array(east, 'total_v')
    assert np.all(u > 0) and np.abs(v).max() <= 1e-9 * u.max()
    assert east['stokes_drift_surface'][0] > 0

    south = run_json(capsys, *base, '--direction', 0)  # from North = travelling south
    u, v = cell_array(south, 'total_u'), cell_array(south, 'total_v')
    assert np.all(v < 0) and np.abs(u).max() <= 1e-9 * np.abs(v).max()
    assert south['stokes_drift_surface'][1] < 0
    np.testing.assert_allclose(v, -cell_array(east, 'total_u'), rtol=1e-9)

    west = run_json(capsys, *base, '--direction', 90)
    assert np.all(cell_array(west, 'total_u') < 0)


def test_hs_equals_amplitude_form(capsys):
    hs = 1.7
    a = hs / (2 * math.sqrt(2))
    by_hs = run_json(capsys, '--hs', hs, '--period', 9, '--tilt', 'hydrostatic')
    by_a = run_json(capsys, '--amplitude', repr(a), '--period', 9, '--tilt', 'hydrostatic')
    assert by_hs['wave']['amplitude'] == pytest.approx(a, rel=1e-15)
    for key in CELL_KEYS:
        np.testing.assert_allclose(cell_array(by_hs, key), cell_array(by_a, key), rtol=1e-12, atol=1e-16)


def test_gamma_reproduces_tilt_modes(capsys):
    base = ('--amplitude', 0.3, '--period', 7, '--depth', 5, '--ranges', '1:10:1')
    inertial = run_json(capsys, *base, '--tilt', 'inertial')
    g = run_json(capsys, *base, '--gamma', 1)
    np.testing.assert_allclose(cell_array(g, 'total_u'), cell_array(inertial, 'total_u'), rtol=1e-12)
    hydro = run_json(capsys, *base, '--tilt', 'hydrostatic')
    g = run_json(capsys, *base, '--gamma', -1)
    np.testing.assert_allclose(cell_array(g, 'total_u'), cell_array(hydro, 'total_u'), rtol=1e-12)
    c = run_json(capsys, *base, '--gamma=-0.5+0.2j')
    assert c['inputs']['gamma'] == '-0.5+0.2j' and c['inputs']['tilt'] is None


def test_default_ranges_fit_the_water_column(capsys):
    up = run_json(capsys, '--amplitude', 0.2, '--period', 8, '--depth', 5.5, '--orientation', 'up')
    assert up['inputs']['ranges'] == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert max(cell_array(up, 'z')) <= 0
    down = run_json(capsys, '--amplitude', 0.2, '--period', 8, '--water-depth', 12)
    assert down['inputs']['ranges'][-1] == 12.0
    down = run_json(capsys, '--amplitude', 0.2, '--period', 8)
    assert down['inputs']['ranges'] == [float(r) for r in range(1, 21)]


# --- spectra ---------------------------------------------------------------------------

def _write_frequency_spectrum(path, hs=1.2, tp=8.0):
    f = np.linspace(0.06, 0.4, 18)
    S = jonswap(f, hs, tp)
    with open(path, 'w') as fh:
        fh.write('# a JONSWAP frequency spectrum\nfrequency_hz, energy_m2_per_hz\n0.0, 0.0\n')
        for fi, si in zip(f, S):
            fh.write(f'{float(fi)!r}, {float(si)!r}\n')
    return f, S


def test_two_column_spectrum_file(capsys, tmp_path):
    path = tmp_path / 'spec.csv'
    f, S = _write_frequency_spectrum(path)
    res = run_json(capsys, '--spectrum', path, '--direction', 240, '--tilt', 'hydrostatic', '--ranges', '1:12:1')
    spec = DirectionalSpectrum.from_frequency_spectrum(f, S, 240.0)
    assert res['wave']['hs'] == pytest.approx(spec.hs(), rel=1e-9)
    assert res['wave']['direction'] == pytest.approx(240.0)
    field = spec.to_wavefield(None, rng=1)
    b = predict(field, Platform(tilt='hydrostatic'), ADCPHead(ranges=np.arange(1.0, 13.0)))
    for j, comp in enumerate('uv'):
        np.testing.assert_allclose(cell_array(res, f'total_{comp}'), b.total[:, j], rtol=1e-9, atol=1e-15)
    # spread: weaker drift, same mean direction
    spread = run_json(capsys, '--spectrum', path, '--direction', 240, '--spread', 30)
    assert np.hypot(*spread['stokes_drift_surface']) < np.hypot(*res['stokes_drift_surface'])
    assert spread['wave']['direction'] == pytest.approx(240.0, abs=1e-6)


def test_spectrum_simulate_runs(capsys, tmp_path):
    path = tmp_path / 'spec.txt'
    _write_frequency_spectrum(path)
    res = run_json(capsys, '--spectrum', path, '--tilt', 'inertial', '--ranges', '2,6,10',
                   '--simulate', '--duration', 300, '--seed', 3)
    assert res['model']['average'] == 'Hann-weighted'
    assert res['model']['dt'] == pytest.approx(1.0 / 0.4 / 10)
    total, model = cell_array(res, 'total_u'), cell_array(res, 'model_u')
    assert np.all(np.isfinite(model))
    # a random-phase record: statistically close, not exact
    assert np.abs(model - total).max() <= 0.1 * np.abs(total).max()


def test_three_column_spectrum_file(capsys, tmp_path):
    path = tmp_path / 'dir.txt'
    f = np.linspace(0.06, 0.3, 8)
    d = np.arange(0.0, 360.0, 30.0)
    S = np.outer(jonswap(f, 1.0, 8.0), np.exp(-0.5 * ((d - 180.0) / 30.0) ** 2))
    S *= (1.0 / 4.0) ** 2 / (S.sum(1) @ np.gradient(f) * 30.0)
    with open(path, 'w') as fh:
        for i, fi in enumerate(f):
            for j, dj in enumerate(d):
                fh.write(f'{fi} {dj} {S[i, j]}\n')
    res = run_json(capsys, '--spectrum', path)
    assert res['wave']['kind'] == 'directional spectrum'
    assert res['wave']['direction'] == pytest.approx(180.0, abs=1e-6)
    assert res['stokes_drift_surface'][1] > 0  # from the South: towards North
    rc, _, err = call(capsys, '--spectrum', path, '--direction', 90)
    assert rc == 2 and '--direction' in err


def test_jonswap(capsys):
    res = run_json(capsys, '--hs', 2, '--period', 10, '--jonswap', '--spread', 25, '--depth', 30,
                   '--orientation', 'up', '--tilt', 'hydrostatic')
    assert res['wave']['kind'] == 'jonswap'
    assert res['wave']['hs'] == pytest.approx(2.0, rel=1e-6)
    assert res['wave']['period'] == pytest.approx(10.0, rel=0.05)
    assert res['wave']['n_components'] > 100


# --- errors ----------------------------------------------------------------------------

def _phase_speed():
    return repr(float(WaveField.monochromatic(0.2, 8.0).phase_speed[0]))


@pytest.mark.parametrize('argv,option', [
    (('--amplitude', 0.2, '--period', -8), '--period'),
    (('--amplitude', 0.2, '--period', 0), '--period'),
    (('--amplitude', -0.2, '--period', 8), '--amplitude'),
    (('--hs', -1, '--period', 8), '--hs'),
    (('--amplitude', 0.2, '--period', 8, '--beam-angle', 0), '--beam-angle'),
    (('--amplitude', 0.2, '--period', 8, '--beam-angle', 90), '--beam-angle'),
    (('--amplitude', 0.2, '--period', 8, '--beam-angle', -20), '--beam-angle'),
    (('--amplitude', 0.2, '--period', 8, '--beams', 6), '--beams'),
    (('--amplitude', 0.2, '--period', 8, '--beams', 2), '--beams'),
    (('--amplitude', 0.2, '--period', 8, '--depth', 5, '--orientation', 'up', '--ranges', '2,4,6'), '--ranges'),
    (('--amplitude', 0.2, '--period', 8, '--orientation', 'up'), '--depth'),
    (('--amplitude', 0.2, '--period', 8, '--depth', -1), '--depth'),
    (('--amplitude', 0.2, '--period', 8, '--water-depth', 10, '--ranges', '5,11'), '--ranges'),
    (('--amplitude', 0.2, '--period', 8, '--water-depth', 10, '--depth', 12), '--depth'),
    (('--amplitude', 0.2, '--period', 8, '--water-depth', -10), '--water-depth'),
    (('--amplitude', 0.2, '--period', 8, '--propulsion', _phase_speed(), '--heading', 90), '--propulsion'),
    (('--period', 8), '--amplitude'),
    ((), '--amplitude'),
    (('--amplitude', 0.2), '--period'),
    (('--spectrum', '/nonexistent/spectrum.txt'), '--spectrum'),
    (('--amplitude', 0.2, '--period', 8, '--tilt', 'inertial', '--gamma', 1), '--gamma'),
    (('--amplitude', 0.2, '--period', 8, '--gamma', 'abc'), '--gamma'),
    (('--amplitude', 0.2, '--period', 8, '--ranges', '1,x'), '--ranges'),
    (('--amplitude', 0.2, '--period', 8, '--ranges', '0,1'), '--ranges'),
    (('--amplitude', 0.2, '--hs', 0.5, '--period', 8), '--hs'),
    (('--amplitude', 0.2, '--period', 8, '--jonswap'), '--jonswap'),
    (('--amplitude', 0.2, '--period', 8, '--spread', 30), '--spread'),
    (('--amplitude', 'nan', '--period', 8), '--amplitude'),
    (('--amplitude', 0.2, '--period', 8, '--tilt', 'wobbly'), '--tilt'),
])
def test_impossible_inputs(capsys, argv, option):
    rc, out, err = call(capsys, *argv)
    assert rc == 2
    assert option in err
    assert 'error' in err and 'Traceback' not in err
    assert out == ''


def test_unreadable_spectrum_file(capsys, tmp_path):
    bad = tmp_path / 'bad.txt'
    bad.write_text('0.1 0.2\n0.2 oops\n')
    rc, _, err = call(capsys, '--spectrum', bad)
    assert rc == 2 and '--spectrum' in err and 'wavebias bias: error:' in err
    bad.write_bytes(b'\xff\xfe\x00garbage')
    rc, _, err = call(capsys, '--spectrum', bad)
    assert rc == 2 and '--spectrum' in err


# --- table, figure, subprocess -------------------------------------------------------------

def test_table(capsys):
    rc, out, err = call(capsys, '--amplitude', 0.2, '--period', 8, '--tilt', 'hydrostatic',
                        '--ranges', '1:5:1', '--simulate')
    assert rc == 0, err
    lines = out.splitlines()
    assert any('wavelength' in ln and 'c_ph' in ln for ln in lines)
    assert any('surface Stokes drift' in ln for ln in lines)
    head = next(i for i, ln in enumerate(lines) if ln.split()[:2] == ['range', 'z'])
    assert lines[head].split() == ['range', 'z', 'motion_u', 'sweep_u', 'rotation_u', 'total_u', 'model_u']
    assert lines[head + 1].split() == ['m', 'm'] + ['cm/s'] * 5
    rows = [ln.split() for ln in lines[head + 2:head + 7]]
    assert [float(r[1]) for r in rows] == [-1.0, -2.0, -3.0, -4.0, -5.0]
    res = run_json(capsys, '--amplitude', 0.2, '--period', 8, '--tilt', 'hydrostatic', '--ranges', '1:5:1')
    dec = len(rows[0][5].split('.')[1])
    assert float(rows[2][5]) == pytest.approx(100 * res['cells'][2]['total_u'], abs=10 ** -dec)


def test_plot_writes_png(capsys, tmp_path):
    path = tmp_path / 'bias.png'
    rc, out, err = call(capsys, '--amplitude', 0.5, '--period', 6, '--direction', 225, '--tilt', 'inertial',
                        '--depth', 10, '--orientation', 'up', '--simulate', '--plot', path)
    assert rc == 0, err
    assert 'cm/s' in out
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    import matplotlib.image
    img = matplotlib.image.imread(str(path))
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert 400 <= img.shape[0] <= 3000 and 400 <= img.shape[1] <= 4000
    assert img.shape[1] > img.shape[0]  # two panels (u and v) side by side
    assert float(img[..., :3].std()) > 0.01  # not blank


def test_plot_unwritable(capsys, tmp_path):
    rc, _, err = call(capsys, '--amplitude', 0.2, '--period', 8, '--plot', tmp_path / 'no' / 'such' / 'x.png')
    assert rc == 2 and '--plot' in err


def test_subprocess_and_lazy_imports():
    cmd = [sys.executable, '-m', 'wavebias_ros.cli', 'bias', '--amplitude', '0.2', '--period', '8',
           '--tilt', 'inertial', '--ranges', '1,2,3', '--json']
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert len(res['cells']) == 3
    p = subprocess.run([sys.executable, '-m', 'wavebias_ros.cli', 'bias', '--amplitude', '0.2',
                        '--period', '-8'], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert 'wavebias bias: error:' in p.stderr and '--period' in p.stderr
    assert 'Traceback' not in p.stderr
    code = ('import sys, wavebias_ros.cli as c; c.build_parser(); '
            'import wavebias_ros.cli.bias, wavebias_ros.planning; '
            'print("matplotlib" in sys.modules, "rclpy" in sys.modules)')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ['False', 'False']
