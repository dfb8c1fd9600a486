"""The semi-analytical model (section 2.2) against the analytic biases, figure by figure.

Each configuration of the paper's Figs. 2, 3, 6, 7, 11, 12: the model-analytic difference
shrinks as ak -> 0 and is under 1% of the peak bias at ak = 0.02. Then Fig. 13 (the
self-propelled Stokes drift), Fig. 14 (the omega^-4 five-mode sea), and the results that go
past the paper: oblique waves on a Janus head, attitude-corrected residual, finite depth,
self-propelled tilt biases, 3D directional seas.
"""
import numpy as np
import pytest

from wavebias_ros import biases as B
from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.bias_kernels import predict
from wavebias_ros.dispersion import GRAVITY
from wavebias_ros.platform import Platform
from wavebias_ros.response_functions import oblique_janus, oblique_janus_sweep
from wavebias_ros.adcp_processing import bin_map as _bin_map
from wavebias_ros.semi_analytical_model import platform_stokes_drift, simulate
from wavebias_ros.spectra import power_law_modes
from wavebias_ros.wave_kinematics import WaveField

K = 0.1  # rad/m: depths below are in units of 1/k = 10 m
OMEGA = np.sqrt(GRAVITY * K)
C = OMEGA / K
STEEPNESS = (0.08, 0.04, 0.02)


def one_period(omega_e, n=400):
    return np.arange(n) * (2 * np.pi / abs(omega_e)) / n


def wave(ak, direction=270.0, depth=None, phase=0.3):
    return WaveField([ak / K], [OMEGA], [direction], [phase], depth=depth)


def model_components(f, plat, head, vector, t, frame='uncorrected', reference='relative'):
    kw = dict(vector=vector, frame=frame, reference=reference)
    motion = simulate(f, plat, head, t, sweep=False, rotation=False, **kw).mean
    sweep = simulate(f, plat, head, t, sweep=True, rotation=False, **kw).mean - motion
    rotation = simulate(f, plat, head, t, sweep=False, rotation=True, **kw).mean - motion
    total = simulate(f, plat, head, t, **kw).mean
    return dict(motion=motion, sweep=sweep, rotation=rotation, total=total)


FIGS = {
    # name: (platform depth [m], head orientation, tilt, vector sampler?, ranges)
    'fig2a/3a surface down': (0.0, 'down', 'none', True, np.arange(1, 21) * 1.0),
    'fig2b/3b subsurface up': (10.0, 'up', 'none', True, np.arange(1, 10) * 1.0),
    'fig2b/3b subsurface down': (10.0, 'down', 'none', True, np.arange(1, 21) * 1.0),
    'fig6a surface hydrostatic': (0.0, 'down', 'hydrostatic', True, np.arange(1, 21) * 1.0),
    'fig6b surface inertial': (0.0, 'down', 'inertial', True, np.arange(1, 21) * 1.0),
    'fig7a subsurface hydrostatic up': (10.0, 'up', 'hydrostatic', True, np.arange(1, 10) * 1.0),
    'fig7a subsurface hydrostatic down': (10.0, 'down', 'hydrostatic', True, np.arange(1, 21) * 1.0),
    'fig7b subsurface inertial up': (10.0, 'up', 'inertial', True, np.arange(1, 10) * 1.0),
    'fig7b subsurface inertial down': (10.0, 'down', 'inertial', True, np.arange(1, 21) * 1.0),
    'fig11a adcp surface hydrostatic': (0.0, 'down', 'hydrostatic', False, np.arange(1, 21) * 1.0),
    'fig11b adcp surface inertial': (0.0, 'down', 'inertial', False, np.arange(1, 21) * 1.0),
    'fig12a adcp subsurface hydrostatic up': (10.0, 'up', 'hydrostatic', False, np.arange(1, 10) * 1.0),
    'fig12b adcp subsurface inertial down': (10.0, 'down', 'inertial', False, np.arange(1, 21) * 1.0),
}


@pytest.mark.parametrize('name', list(FIGS))
def test_paper_figures_model_converges_to_analytic(name):
    depth, orientation, tilt, vector, ranges = FIGS[name]
    gamma = {'none': 0.0, 'hydrostatic': -1.0, 'inertial': 1.0}[tilt]
    head = ADCPHead(5, 25.0, orientation, ranges)
    plat = Platform(depth=depth, tilt=tilt)
    t = one_period(OMEGA)
    errors = []
    for ak in STEEPNESS:
        a = ak / K
        f = wave(ak)
        got = model_components(f, plat, head, vector, t)
        z0, z1 = -depth, -depth + head.signed_ranges
        expect = B.table1(a, OMEGA, K, z0, z1, gamma, None if vector else 25.0)
        peak = np.abs(expect['total']).max() if tilt != 'none' else np.abs(expect['motion']).max()
        err = max(np.abs(got[key][:, 0] - expect[key]).max() for key in ('motion', 'sweep', 'rotation', 'total'))
        assert np.abs(got['total'][:, 1]).max() < 1e-6 * peak  # nothing across the wave
        errors.append(err / peak)
        if vector and tilt == 'none':  # Fig. 2: the absolute velocity bias, eq. (13)
            absolute = simulate(f, plat, head, t, vector=True, reference='absolute').mean[:, 0]
            uw = B.motion_absolute(a, OMEGA, K, z0, z1)
            assert np.abs(absolute - uw).max() < 0.01 * uw.max()
    if tilt == 'none':
        # an upright platform on a closed orbit: the mean of the exactly sampled deep-water
        # field has no term beyond second order, so eqs. (13)/(16) are exact at any ak and
        # the model reproduces them to rounding
        assert max(errors) < 1e-5, errors
    else:
        assert errors[0] > errors[1] > errors[2], errors
    assert errors[-1] < 0.01, errors


def test_fig13_self_propelled_stokes_drift_against_numerical_integration():
    """Eq. (65) against the integrated trajectory for u_p/c_ph in [-1, 2] away from the singularity."""
    speeds = [-1.0, -0.5, 0.0, 0.3, 0.5, 0.7, 1.3, 1.6, 2.0]
    errs = {}
    for ak in (0.1, 0.05):
        a = ak / K
        us = B.surface_stokes(a, OMEGA, K)
        f = WaveField([a], [OMEGA], [270.0], [0.0])
        e = []
        for upc in speeds:
            num = platform_stokes_drift(f, Platform(depth=0.0, propulsion=upc * C, heading=90.0))
            ana = B.stokes_propelled(a, OMEGA, K, 0.0, upc * C)
            assert abs(num[1]) < 1e-3 * us
            e.append(abs(num[0] - ana) / max(abs(ana), us))
        errs[ak] = np.array(e)
    assert errs[0.1].max() < 0.10, errs  # the paper: within 10% outside 0.7 < u_p/c < 1.3
    assert np.all(errs[0.05] < errs[0.1] + 1e-4) and errs[0.05].max() < 0.03


def test_fig14_five_mode_omega4_sea_analytic_sum_against_model():
    """Eq. (75) for the omega^-4 sea of eq. (76), surface downward Lagrangian vector sampler."""
    a0 = 0.02 / K
    amps, oms = power_law_modes(a0, OMEGA, 5, 1.8)
    f = WaveField(amps, oms, 270.0, [0.0, 1.0, 2.0, 3.0, 4.0])
    head = ADCPHead(4, 20.0, 'down', np.arange(1, 31) * 0.5)
    n = 5 * 400  # 5 peak periods: every mode completes whole cycles, no triad omega_a + omega_b = omega_c
    t = np.arange(n) * (5 * 2 * np.pi / OMEGA) / n
    got = simulate(f, Platform(depth=0.0), head, t, vector=True, reference='absolute').mean[:, 0]
    expect = B.motion_absolute_discrete(amps, oms, f.k, 0.0, head.signed_ranges)
    assert np.abs(got - expect).max() < 0.01 * expect.max()
    # the geometric-mean form (15) holds per mode but not for the sum (section 7)
    us = B.stokes_discrete(amps, oms, f.k, head.signed_ranges)
    geo = np.sqrt(us * B.stokes_discrete(amps, oms, f.k, 0.0))
    assert np.abs(geo - expect).max() > 0.02 * expect.max()
    assert np.abs(got - expect).max() < 0.25 * np.abs(geo - expect).max()


@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial'])
def test_oblique_waves_on_a_janus_head_every_15_degrees(tilt):
    """Beyond the paper: the 4-beam response to a wave at any angle to its beam planes, (u, v)."""
    beta, ak = 20.0, 0.02
    a = ak / K
    head = ADCPHead(4, beta, 'down', np.arange(1, 16) * 1.0)
    plat = Platform(depth=0.0, tilt=tilt, heading=0.0)  # body x = North
    gamma = -1.0 if tilt == 'hydrostatic' else 1.0
    t = one_period(OMEGA)
    kr = K * head.signed_ranges
    z1 = head.signed_ranges
    uw = B.motion_absolute(a, OMEGA, K, 0.0, z1)
    us0 = B.surface_stokes(a, OMEGA, K)
    for alpha in np.arange(0.0, 360.0, 15.0):
        d = (180.0 - alpha) % 360.0  # propagating at alpha counter-clockwise from North (body x)
        got = model_components(wave(ak, d), plat, head, False, t)
        rx, ry = oblique_janus(kr, beta, alpha)
        rtx, rty = oblique_janus_sweep(kr, beta, alpha)
        ca, sa = np.cos(np.deg2rad(alpha)), np.sin(np.deg2rad(alpha))
        motion = np.stack([uw * rx - us0 * ca, uw * ry - us0 * sa], 1)  # relative: minus U_S0 k_hat
        sweep = 0.5 * gamma * K * z1[:, None] * uw[:, None] * np.stack([rtx, rty], 1)
        rotation = 0.5 * gamma * motion
        total = motion + sweep + rotation
        to_body = np.array([[0.0, 1.0], [-1.0, 0.0]])  # ENU -> body for heading 0 (x north, y west)
        peak = np.abs(total).max()
        for key, expect in (('motion', motion), ('sweep', sweep), ('rotation', rotation), ('total', total)):
            body = got[key][:, :2] @ to_body.T
            assert np.abs(body - expect).max() < 0.01 * peak, (alpha, key)


@pytest.mark.parametrize('n_beams', [3, 4, 5])
@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial', 0.4 + 0.3j])
def test_attitude_corrected_residual_and_complex_gamma_against_model(n_beams, tilt):
    head = ADCPHead(n_beams, 25.0, 'down', np.arange(1, 21) * 1.0)
    plat = Platform(depth=2.0, tilt=tilt, heading=20.0)
    f = wave(0.02, 250.0)
    t = one_period(OMEGA)
    for corrected, frame in ((False, 'uncorrected'), (True, 'earth')):
        pr = predict(f, plat, head, attitude_corrected=corrected)
        got = simulate(f, plat, head, t, frame=frame).mean
        assert np.abs(got - pr.total).max() < 0.01 * np.abs(pr.total).max()
    # the residual is real: the corrected profile still differs from motion + sweep
    pr = predict(f, plat, head, attitude_corrected=True)
    assert np.abs(pr.rotation).max() > 0.05 * np.abs(pr.total).max()


@pytest.mark.parametrize('water_depth', [10.0, 25.0])
@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial'])
@pytest.mark.parametrize('vector', [True, False])
def test_finite_depth_against_model(water_depth, tilt, vector):
    f = WaveField([0.02 / K], [OMEGA], [270.0], [0.3], depth=water_depth)
    head = ADCPHead(4, 20.0, 'down', np.arange(1, int(water_depth) - 2) * 1.0)
    plat = Platform(depth=1.0, tilt=tilt)
    omega = f.omega[0]
    t = one_period(omega)
    pr = predict(f, plat, head, vector=vector)
    got = simulate(f, plat, head, t, vector=vector).mean
    assert np.abs(got - pr.total).max() < 0.01 * np.abs(pr.total).max() + 1e-7


@pytest.mark.parametrize('upc', [-0.8, 0.5, 1.5])
@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial'])
def test_self_propelled_sweep_and_rotation_against_model(upc, tilt):
    """The derived self-propelled tilt biases (docs/derivations.md) against the model."""
    up = upc * C
    plat = Platform(depth=5.0, tilt=tilt, propulsion=up, heading=90.0)
    head = ADCPHead(4, 20.0, 'down', np.arange(1, 21) * 1.0)
    a = 0.02 / K
    t = one_period(OMEGA - K * up)
    for vector in (True, False):
        beam = None if vector else 20.0
        got = model_components(wave(0.02), plat, head, vector, t)
        z0, z1 = plat.z0, plat.z0 + head.signed_ranges
        expect = dict(motion=B.motion_relative_propelled(a, OMEGA, K, z0, z1, up, beam),
                      sweep=B.sweep_propelled(a, OMEGA, K, z0, z1, up, tilt, beam),
                      rotation=B.frame_rotation_propelled(a, OMEGA, K, z0, z1, up, tilt, beam))
        peak = max(np.abs(v).max() for v in expect.values())
        for key, val in expect.items():
            # the relative velocity includes -u_p, which is not a bias
            g = got[key][:, 0] + (up if key == 'motion' else 0.0)
            assert np.abs(g - val).max() < 0.01 * peak, key
        # the paper's form misses the tilt biases of a propelled platform
        paper = B.paper_form_propelled(a, OMEGA, K, z0, z1, up, -1.0 if tilt == 'hydrostatic' else 1.0, beam)
        if tilt == 'inertial':
            assert np.abs(paper['sweep'] - expect['sweep']).max() > 0.05 * np.abs(expect['sweep']).max()


def test_unconstrained_propulsion_against_model():
    up = 0.5 * C
    plat = Platform(depth=5.0, propulsion=up, heading=90.0, isobaric=False)
    head = ADCPHead(4, 20.0, 'down', np.arange(1, 11) * 1.0)
    t = one_period(OMEGA - K * up)
    f = wave(0.02)
    pr = predict(f, plat, head, vector=True)
    got = simulate(f, plat, head, t, vector=True).mean[:, 0] + up
    assert np.abs(got - pr.total[:, 0]).max() < 0.01 * np.abs(pr.total[:, 0]).max()


def test_directional_broadband_sea_against_model():
    """3D: eight components from different directions, commensurate, one exact record."""
    rng = np.random.default_rng(4)
    n = 8
    om = OMEGA * (1 + np.arange(n) / 8.0)
    amps = 0.02 / K * (om / OMEGA) ** -2
    f = WaveField(amps, om, rng.uniform(0, 360, n), rng.uniform(0, 2 * np.pi, n))
    head = ADCPHead(4, 20.0, 'down', np.arange(1, 21) * 1.0)
    plat = Platform(depth=0.0, tilt='hydrostatic', heading=70.0)
    t = np.arange(8 * 400) * (8 * 2 * np.pi / OMEGA) / (8 * 400)
    for frame, corrected in (('uncorrected', False), ('earth', True)):
        pr = predict(f, plat, head, attitude_corrected=corrected)
        got = simulate(f, plat, head, t, frame=frame).mean
        assert np.abs(got[:, :2] - pr.total[:, :2]).max() < 0.02 * np.abs(pr.total[:, :2]).max()


def test_linearised_sampling_reproduces_the_second_order_theory():
    head = ADCPHead(4, 25.0, 'up', np.arange(1, 10) * 1.0)
    plat = Platform(depth=10.0)
    f = wave(0.05)
    t = one_period(OMEGA)
    got = simulate(f, plat, head, t, linearised=True, trig='double').mean
    pr = predict(f, plat, head)
    assert np.abs(got - pr.total).max() < 1e-9 * np.abs(pr.total).max()


def test_output_frames_and_referencing():
    head = ADCPHead(4, 20.0, 'down', np.arange(1, 11) * 1.0)
    plat = Platform(depth=0.0, tilt='hydrostatic', heading=33.0)
    f = wave(0.03, 200.0)
    t = one_period(OMEGA)
    inst = simulate(f, plat, head, t, frame='instrument')
    unc = simulate(f, plat, head, t, frame='uncorrected')
    yaw = np.deg2rad(90.0 - 33.0)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    assert np.allclose(inst.velocity @ Rz.T, unc.velocity)
    earth = simulate(f, plat, head, t, frame='earth')
    absolute = simulate(f, plat, head, t, frame='earth', reference='absolute')
    assert np.allclose(absolute.velocity - earth.velocity, earth.platform_velocity[:, None, :])
    with pytest.raises(ValueError, match='frame'):
        simulate(f, plat, head, t, frame='sideways')


def test_bin_mapping_recovers_a_linear_profile():
    ranges = np.arange(1, 11) * 1.0
    head = ADCPHead(4, 20.0, 'down', ranges)
    e = head.beam_vectors
    from wavebias_ros.beam_geometry import rotation_from_tilt
    R = rotation_from_tilt(np.array([[0.1, 0.0], [0.0, -0.05]]))  # two tilted instants
    s = np.abs(np.einsum('tab,jb->tja', R, e)[..., 2]) / np.abs(e[:, 2])
    # a beam velocity that is linear in the cell's true vertical distance from the head
    beams = 0.3 + 0.02 * ranges[None, None, :] * s[..., None]
    out = _bin_map(beams, R, e, ranges, 'linear')
    ok = np.isfinite(out)
    assert ok.sum() > 0.8 * out.size
    assert np.allclose(out[ok], (0.3 + 0.02 * ranges[None, None, :] * np.ones_like(out))[ok])
    near = _bin_map(beams, R, e, ranges, 'nearest')
    assert np.nanmax(np.abs(near - (0.3 + 0.02 * ranges))) <= 0.02 * 0.5 + 1e-12
    # upright: mapping changes nothing
    R0 = rotation_from_tilt(np.zeros((1, 2)))
    b0 = np.random.default_rng(0).normal(size=(1, 4, 10))
    assert np.allclose(_bin_map(b0, R0, e, ranges, 'linear'), b0)
    assert np.allclose(_bin_map(b0, R0, e, ranges, 'nearest'), b0)


@pytest.mark.parametrize('n_beams', [3, 5])
def test_oblique_waves_on_3_and_5_beam_heads_against_model(n_beams):
    """The general theory for other heads (no closed form): model agreement every 15 degrees."""
    head = ADCPHead(n_beams, 25.0, 'down', np.arange(1, 16) * 1.0)
    plat = Platform(depth=0.0, tilt='hydrostatic', heading=10.0)
    t = one_period(OMEGA)
    for d in np.arange(0.0, 360.0, 15.0):
        f = wave(0.02, d)
        pr = predict(f, plat, head)
        got = simulate(f, plat, head, t).mean
        assert np.abs(got[:, :2] - pr.total[:, :2]).max() < 0.01 * np.abs(pr.total[:, :2]).max(), d
