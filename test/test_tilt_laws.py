"""An independent check of the tilt laws (docs/derivations.md sections 5, 6): model runs whose tilt
is computed from the wave field at the platform's moving position (`wavebias_ros.field_tilt`),
not from `bias_kernels.tilt_amplitude`, against the closed-form prediction."""
import dataclasses

import numpy as np
import pytest

from wavebias_ros import biases as B
from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.bias_kernels import predict, tilt_amplitude
from wavebias_ros.dispersion import GRAVITY
from wavebias_ros.field_tilt import field_tilt
from wavebias_ros.platform import Platform, encounter_factor
from wavebias_ros.semi_analytical_model import platform_motion, simulate
from wavebias_ros.wave_kinematics import WaveField, depth_profiles

K = 0.1
OMEGA = np.sqrt(GRAVITY * K)
C = OMEGA / K
LAWS = {'hydrostatic': 'isobar', 'inertial': 'shear', -1.0: 'material'}


def one_period(omega_e, n=400):
    return np.arange(n) * (2 * np.pi / abs(omega_e)) / n


def tilt_biases(f, plat, head, t, law):
    """Sweeping + frame rotation (the tilt biases) of the model, its tilt from ``law`` (None: closed form)."""
    kw = dict(vector=False, tilt_law=law)
    return simulate(f, plat, head, t, **kw).mean - simulate(f, plat, head, t, sweep=False, rotation=False, **kw).mean


@pytest.mark.parametrize('depth', [None, 30.0])
@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial', -1.0])
def test_the_tilt_from_the_field_is_the_closed_form(depth, tilt):
    f = WaveField.monochromatic(0.2, 9.0, direction=250.0, phase=0.3, depth=depth)
    plat = Platform(depth=10.0, tilt=tilt, propulsion=0.3 * f.phase_speed[0], heading=100.0)
    gp, up_k = encounter_factor(f.omega, f.k, f.k_hat, plat.propulsion_vector)
    t = one_period(f.omega[0] - f.k[0] * up_k[0])
    pos, _, tilt_model, _ = platform_motion(f, plat, t, trig='double', tilt_law=LAWS[tilt])
    fc0, fs0, fp0 = depth_profiles(f.k, plat.z0, f.depth)
    phi = (t[:, None] * plat.propulsion_vector) @ (f.k[:, None] * f.k_hat).T - t[:, None] * f.omega + f.phase
    closed = np.real(np.exp(1j * phi) * tilt_amplitude(f, plat, gp, fs0, fp0)) @ f.k_hat
    amp = np.abs(closed).max()
    assert np.abs(tilt_model - closed).max() < 0.005 * amp  # ak = 0.01; measured 0.00-0.20 %


@pytest.mark.parametrize('upc', [-0.8, 0.5, 1.5])
@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial'])
def test_propelled_tilt_biases_from_the_field_confirm_the_derivation(upc, tilt):
    """Deep water, a propelled ADCP: the hydrostatic axis on the isobar normal (gamma_e = -1 at any
    speed) and the inertial axis turned by the shear it meets (gamma_e = gamma_p), with the tilt
    from the field, give the derived sweeping + frame-rotation biases; not the paper's form."""
    up = upc * C
    plat = Platform(depth=5.0, tilt=tilt, propulsion=up, heading=90.0)
    head = ADCPHead(4, 20.0, 'down', np.arange(1, 21) * 1.0)
    f = WaveField([0.02 / K], [OMEGA], [270.0], [0.3])
    t = one_period(OMEGA - K * up)
    got = tilt_biases(f, plat, head, t, LAWS[tilt])[:, 0]
    pr = predict(f, plat, head)
    expect = (pr.sweep + pr.rotation)[:, 0]
    peak = np.abs(expect).max()
    # measured: isobar law 0.01-0.11 %, shear law 0.00-0.12 % of the peak (O(ak) model effects)
    assert np.abs(got - expect).max() < 0.005 * peak
    z0, z1 = plat.z0, plat.z0 + head.signed_ranges
    paper = B.paper_form_propelled(0.02 / K, OMEGA, K, z0, z1, up, -1.0 if tilt == 'hydrostatic' else 1.0, 20.0)
    if tilt == 'inertial':
        assert np.abs(paper['sweep'] + paper['rotation'] - got).max() > 0.05 * peak


@pytest.mark.parametrize('orientation', ['down', 'up'])
def test_finite_depth_isobar_and_material_surface_laws(orientation):
    """H = 30 m, z0 = -10 m, 9 s waves (Fp / Fs = 1.167), an AUV at 1.5 m/s: each law computed from
    the field agrees with its closed form (--tilt hydrostatic: the isobar; --gamma=-1: the material
    surface; --tilt inertial: the shear) and the isobar and material laws not with each other's:
    they differ by Fp / Fs - 1 in the tilt biases."""
    H = 30.0
    f0 = WaveField.monochromatic(1.0, 9.0, direction=270.0, phase=0.3, depth=H)
    k, om = f0.k[0], f0.omega[0]
    f = WaveField([0.02 / k], [om], [270.0], [0.3], depth=H)
    _, fs, fp = depth_profiles(k, -10.0, H)
    assert fp / fs == pytest.approx(1.167, abs=1e-3)
    head = ADCPHead(4, 20.0, orientation, np.arange(1, 18 if orientation == 'down' else 9) * 1.0)
    up = 1.5
    t = one_period(om - k * up)
    got, expect = {}, {}
    for tilt in ('hydrostatic', -1.0, 'inertial'):
        plat = Platform(depth=10.0, tilt=tilt, propulsion=up, heading=90.0)
        got[tilt] = tilt_biases(f, plat, head, t, LAWS[tilt])[:, 0]
        pr = predict(f, plat, head)
        expect[tilt] = (pr.sweep + pr.rotation)[:, 0]
    for tilt in expect:
        peak = np.abs(expect[tilt]).max()
        assert np.abs(got[tilt] - expect[tilt]).max() < 0.002 * peak, tilt  # measured 0.00-0.04 %
    for tilt, other in (('hydrostatic', -1.0), (-1.0, 'hydrostatic')):
        assert np.abs(got[tilt] - expect[other]).max() > 0.1 * np.abs(expect[tilt]).max()
    ratio = np.abs(expect['hydrostatic']).max() / np.abs(expect[-1.0]).max()
    assert ratio == pytest.approx(fp / fs, rel=0.03)


def test_wavebias_bias_names_the_tilt_law_and_plots_both_in_finite_depth(tmp_path, capsys):
    from wavebias_ros.cli import main
    from wavebias_ros.cli.bias import other_tilt_law
    from wavebias_ros.planning import PlanInputs, plan

    args = ['bias', '--amplitude', '0.5', '--period', '9', '--depth', '10', '--water-depth', '30',
            '--propulsion', '1.5', '--heading', '90', '--ranges', '1:17']
    assert main(args + ['--tilt', 'hydrostatic', '--plot', str(tmp_path / 'h.png')]) == 0
    out = capsys.readouterr().out
    assert 'tilt law  hydrostatic (isobar law)' in out and 'Fp/Fs = 1.167' in out
    assert (tmp_path / 'h.png').stat().st_size > 0
    assert main(args + ['--gamma=-1']) == 0
    assert 'tilt law  gamma = -1 (material-surface law)' in capsys.readouterr().out
    assert main(['bias', '--amplitude', '0.5', '--period', '8', '--tilt', 'inertial']) == 0
    assert 'tilt law  inertial (shear law)' in capsys.readouterr().out
    # the figure's other law: the material surface for a hydrostatic platform, and back
    inp = PlanInputs(amplitude=0.5, period=9.0, depth=10.0, water_depth=30.0, propulsion=1.5, heading=90.0,
                     ranges='1:17', tilt='hydrostatic')
    res = plan(inp)
    label, other = other_tilt_law(inp, res)
    assert 'material-surface' in label and other['platform']['gamma'] == '-1'
    sweep = np.array([[c['sweep_u'], o['sweep_u']] for c, o in zip(res['cells'], other['cells'])])
    assert np.abs(sweep[:, 0]).max() / np.abs(sweep[:, 1]).max() == pytest.approx(1.167, rel=0.03)
    material = dataclasses.replace(inp, tilt=None, gamma='-1')
    label, back = other_tilt_law(material, plan(material))
    assert 'isobar' in label and back['platform']['tilt'] == 'hydrostatic'
    assert other_tilt_law(PlanInputs(amplitude=0.5, period=9.0, depth=10.0, tilt='hydrostatic'),
                          plan(PlanInputs(amplitude=0.5, period=9.0, depth=10.0, tilt='hydrostatic'))) is None


def test_the_correction_node_logs_its_tilt_law(caplog):
    import logging

    from wavebias_ros.ros.nodes.correction_processor import CorrectionProcessor

    with caplog.at_level(logging.INFO, logger='wavebias.test'):
        CorrectionProcessor({'asynchronous': False, 'gamma': 'hydrostatic'}, logger=logging.getLogger('wavebias.test'))
    assert any('tilt law: hydrostatic (isobar law)' in r.getMessage() for r in caplog.records)


def test_the_vertical_path_isobar_or_material_surface_matters_in_finite_depth_only():
    """By default the theory and the model keep an isobaric platform on the material surface through its
    depth; one that holds its depth on a pressure sensor follows the isobar (test_vertical_path.py). Same in deep water; in 30 m
    of water at 10 m depth under 9 s waves the motion bias differs by ~10 % (measured 7-11 %)."""
    head = ADCPHead(4, 20.0, 'down', np.arange(1, 18) * 1.0)
    plat = Platform(depth=10.0, tilt='none', propulsion=1.5, heading=90.0)
    spread = {}
    for H in (None, 30.0):
        k, om = WaveField.monochromatic(1.0, 9.0, depth=H).k[0], 2 * np.pi / 9.0
        f = WaveField([0.02 / k], [om], [270.0], [0.3], depth=H)
        t = one_period(om - k * 1.5)
        m = simulate(f, plat, head, t).mean[:, 0]
        mi = simulate(f, plat, head, t, vertical_path='isobar').mean[:, 0]
        pr = predict(f, plat, head).total[:, 0]
        assert np.abs(m + 1.5 - pr).max() < 0.002 * np.abs(pr).max()  # the material path is the theory's
        pos, vel, _, _ = platform_motion(f, plat, t, trig='double', vertical_path='isobar')
        _, fs, fp = depth_profiles(k, -10.0, H)
        assert np.ptp(pos[:, 2]) / 2 == pytest.approx(0.02 / k * fp, rel=1e-3)  # heaves with the isobar
        assert np.abs(np.gradient(pos[:, 2], t) - vel[:, 2])[1:-1].max() < 2e-3 * np.abs(vel[:, 2]).max()
        spread[H] = np.abs(mi - m).max() / np.abs(pr).max()
    assert spread[None] < 1e-9
    assert 0.05 < spread[30.0] < 0.2
    with pytest.raises(ValueError):
        platform_motion(f, plat, t, vertical_path='pressure')
