"""The vertical path of a platform in finite depth (docs/derivations.md, "The vertical path"): on the
material surface through its depth, z0 + a Fs(z0) sin(phi), or on the isobar, z0 + a Fp(z0) sin(phi)
(a vehicle holding its depth on a pressure sensor). `bias_kernels.predict` and the correction node's
`BiasPredictor` with ``vertical_path='isobar'`` against the semi-analytical model, whose isobar path
is its own code (`platform_motion`: the excursion a Fp(z0) and w_p = a (omega Fs - omega_e Fp)
cos(phi) written out there)."""
import dataclasses

import numpy as np
import pytest

from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.bias_correction import BiasPredictor, PlatformState
from wavebias_ros.bias_kernels import predict
from wavebias_ros.manoeuvres import Leg, Track
from wavebias_ros.platform import Platform
from wavebias_ros.semi_analytical_model import platform_kinematics, platform_motion, simulate
from wavebias_ros.spectra import DirectionalSpectrum
from wavebias_ros.wave_kinematics import WaveField, depth_profiles

H = 30.0
PERIOD = 9.0
OMEGA = 2 * np.pi / PERIOD
K = WaveField.monochromatic(1.0, PERIOD, depth=H).k[0]  # kH = 1.61
HEAD = ADCPHead(4, 20.0, 'down', np.arange(1, 18) * 1.0)


def one_period(omega_e, n=400):
    return np.arange(n) * (2 * np.pi / abs(omega_e)) / n


def wave(depth=H, ak=0.02):
    return WaveField([ak / K], [OMEGA], [270.0], [0.3], depth=depth)


def both(plat):
    return dataclasses.replace(plat, vertical_path='isobar'), dataclasses.replace(plat, vertical_path='material')


@pytest.mark.parametrize('depth,z', [(None, 10.0), (H, 0.0)])
@pytest.mark.parametrize('up', [0.0, 1.5])
def test_in_deep_water_and_at_the_surface_the_paths_are_one(depth, z, up):
    iso, mat = both(Platform(depth=z, tilt='hydrostatic', propulsion=up, heading=90.0))
    for corrected in (False, True):
        a, b = predict(wave(depth), iso, HEAD, attitude_corrected=corrected), \
            predict(wave(depth), mat, HEAD, attitude_corrected=corrected)
        for part in ('motion', 'sweep', 'rotation', 'motion_absolute'):
            np.testing.assert_allclose(getattr(a, part), getattr(b, part), rtol=1e-12, atol=1e-17)
        np.testing.assert_allclose(a.platform_stokes, b.platform_stokes, rtol=1e-12, atol=1e-17)


@pytest.mark.parametrize('up', [0.0, 1.5])
@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial', 0.5])
def test_isobar_prediction_against_the_model_in_finite_depth(up, tilt):
    """z0 = -10 m, H = 30 m, 9 s, ak = 0.02, 4-beam 20 deg head down, drifting and at 1.5 m/s: predict
    agrees with the model to 1 % of the peak bias (the material-path tests' tolerance; measured
    <= 0.13 %), the change from the material path to 1 % of the change (measured <= 0.01 %), and the
    motion bias of the isobar path is 7-11 % (measured 10.6-11.1 %) away from the material one's."""
    iso, mat = both(Platform(depth=10.0, tilt=tilt, propulsion=up, heading=90.0))
    f = wave()
    t = one_period(OMEGA - K * up)
    for corrected, frame in ((False, 'uncorrected'), (True, 'earth')):
        pi, pm = predict(f, iso, HEAD, attitude_corrected=corrected), predict(f, mat, HEAD, attitude_corrected=corrected)
        gi = simulate(f, iso, HEAD, t, frame=frame).mean
        gm = simulate(f, mat, HEAD, t, frame=frame, vertical_path='material').mean
        gi[:, 0] += up  # the relative velocity includes -u_p, which is not a bias
        gm[:, 0] += up
        assert np.abs(gi - pi.total).max() < 0.01 * np.abs(pi.total).max()
        assert np.abs(gm - pm.total).max() < 0.01 * np.abs(pm.total).max()
        change = pi.total - pm.total
        assert np.abs((gi - gm) - change).max() < 0.01 * np.abs(change).max()
    spread = np.abs(pi.motion - pm.motion).max() / np.abs(pm.motion).max()
    assert 0.07 < spread < 0.115
    np.testing.assert_array_equal(pi.sweep, pm.sweep)  # the tilt is that of the nominal depth either way


@pytest.mark.parametrize('up', [0.0, 1.5])
@pytest.mark.parametrize('tilt', ['hydrostatic', 'inertial'])
def test_the_closed_forms_of_the_change(up, tilt):
    """Vector sampler: the isobar path adds (a^2 omega k / 2)(Fp0 - Fs0)(Fs1 - Fs0) to the relative
    motion bias, (a^2 omega k / 2)(Fp0 - Fs0) Fs0 to the platform's Stokes drift and
    T a omega_e (Fs0 - Fp0) / 2 to the frame rotation (T: the tilt amplitude per cos(phi))."""
    f = wave()
    a = f.amplitude[0]
    iso, mat = both(Platform(depth=10.0, tilt=tilt, propulsion=up, heading=90.0))
    pi, pm = predict(f, iso, HEAD, vector=True), predict(f, mat, HEAD, vector=True)
    z1 = iso.z0 + HEAD.signed_ranges
    _, fs0, fp0 = depth_profiles(K, iso.z0, H)
    _, fs1, _ = depth_profiles(K, z1, H)
    omega_e = OMEGA - K * up
    T = -a * K * fp0 if tilt == 'hydrostatic' else OMEGA / omega_e * a * K * fs0
    s = 0.5 * a * a * OMEGA * K
    np.testing.assert_allclose(pi.motion[:, 0] - pm.motion[:, 0], s * (fp0 - fs0) * (fs1 - fs0), rtol=1e-9)
    assert pi.platform_stokes[0] - pm.platform_stokes[0] == pytest.approx(s * (fp0 - fs0) * fs0, rel=1e-9)
    np.testing.assert_allclose(pi.rotation[:, 0] - pm.rotation[:, 0],
                               np.full(z1.size, T * a * omega_e * (fs0 - fp0) / 2), rtol=1e-9)
    np.testing.assert_allclose(pi.motion[:, 1:], 0.0, atol=1e-15)
    # with attitude correction the vector sampler's rotation is gone on either path
    np.testing.assert_allclose(predict(f, iso, HEAD, vector=True, attitude_corrected=True).rotation, 0.0, atol=1e-15)


def test_the_platform_field_drives_the_model_and_the_sensor_kinematics():
    """``Platform.vertical_path`` is what the model follows unless told otherwise, and the simulated
    sensors (`platform_kinematics`) heave with the isobar."""
    f = wave()
    iso, mat = both(Platform(depth=10.0, tilt='inertial', propulsion=1.5, heading=90.0))
    t = one_period(OMEGA - K * 1.5)
    np.testing.assert_array_equal(simulate(f, iso, HEAD, t).mean, simulate(f, mat, HEAD, t, vertical_path='isobar').mean)
    assert not np.allclose(simulate(f, iso, HEAD, t).mean, simulate(f, mat, HEAD, t).mean)
    _, fs0, fp0 = depth_profiles(K, -10.0, H)
    for plat, fz in ((iso, fp0), (mat, fs0)):
        kin = platform_kinematics(f, plat, t)
        assert np.ptp(kin.position[:, 2]) / 2 == pytest.approx(f.amplitude[0] * fz, rel=1e-3)
        pos, _, _, _ = platform_motion(f, plat, t, trig='double')
        np.testing.assert_allclose(kin.position[:, 2], pos[:, 2], atol=1e-9)


def test_the_spectral_predictor_takes_the_vertical_path():
    """The correction node's `BiasPredictor` on a directional sea in 30 m of water: with
    vertical_path='isobar' it is predict's isobar prediction of the same sea (to 0.1 % of the peak;
    the predictor drops the weakest components, <= 1e-4 of the Stokes drift), not the
    material one (whose motion bias differs by 10 %), and the two are cached apart."""
    fr = np.linspace(0.06, 0.3, 16)
    E = 0.4 * np.exp(-0.5 * ((fr - 1 / PERIOD) / 0.02) ** 2)
    sea = DirectionalSpectrum.from_frequency_spectrum(fr, E, 270.0, 25.0, 36)
    bp = BiasPredictor(n_directions=36)
    bp.set_directional(sea)
    state = PlatformState(depth=10.0, tilt='hydrostatic', propulsion=1.5, heading=90.0, water_depth=H)
    got_i = bp.predict(HEAD, dataclasses.replace(state, vertical_path='isobar'))
    got_m = bp.predict(HEAD, state)
    assert got_i is not got_m and bp.n_predictions == 2
    field = sea.to_wavefield(depth=H, rng=0)
    iso, mat = both(Platform(depth=10.0, tilt='hydrostatic', propulsion=1.5, heading=90.0))
    ref_i = predict(field, iso, HEAD, attitude_corrected=True)
    ref_m = predict(field, mat, HEAD, attitude_corrected=True)
    for got, ref in ((got_i, ref_i), (got_m, ref_m)):
        peak = np.abs(ref.total).max()
        for part in ('motion', 'sweep', 'rotation', 'total'):
            np.testing.assert_allclose(getattr(got, part), getattr(ref, part), atol=0.001 * peak)
        np.testing.assert_allclose(got.platform_stokes, ref.platform_stokes, rtol=0.001, atol=1e-12)
    d_got = np.abs(got_i.motion - got_m.motion).max()
    d_ref = np.abs(ref_i.motion - ref_m.motion).max()
    assert 0.07 < d_ref / np.abs(ref_m.motion).max() < 0.115
    assert d_got == pytest.approx(d_ref, rel=0.01)
    assert bp.predict(HEAD, dataclasses.replace(state, vertical_path='isobar')) is got_i  # cached


def test_bad_vertical_paths_name_the_parameter():
    with pytest.raises(ValueError, match='vertical_path'):
        Platform(depth=10.0, vertical_path='pressure')
    with pytest.raises(ValueError, match='vertical_path.*isobaric'):
        Platform(depth=10.0, propulsion=1.0, isobaric=False, vertical_path='isobar')
    with pytest.raises(ValueError, match='vertical_path'):
        Platform(depth=10.0, motion='fixed', vertical_path='isobar')
    with pytest.raises(ValueError, match='vertical_path'):
        Platform(depth=10.0, track=Track(90.0, 1.0, [Leg(60.0)]), vertical_path='isobar')
    bp = BiasPredictor()
    bp.set_directional(DirectionalSpectrum.from_frequency_spectrum(
        np.array([0.1, 0.12]), np.array([0.1, 0.1]), 270.0, 25.0, 12))
    with pytest.raises(ValueError, match='vertical_path'):
        bp.predict(HEAD, PlatformState(depth=10.0, vertical_path='pressure'))
    # a drifting float may hold its isobar (it then moves through the water vertically)
    drifting = Platform(depth=10.0, vertical_path='isobar')
    pos, vel, _, _ = platform_motion(wave(), drifting, one_period(OMEGA), trig='double')
    assert np.abs(np.gradient(pos[:, 2], one_period(OMEGA)) - vel[:, 2])[1:-1].max() < 2e-3 * np.abs(vel[:, 2]).max()


def test_wavebias_bias_vertical_path(capsys):
    from wavebias_ros.cli import main
    from wavebias_ros.planning import PlanInputs, PlanningError, plan

    args = ['bias', '--amplitude', '0.5', '--period', '9', '--tilt', 'inertial', '--depth', '10',
            '--water-depth', '30', '--propulsion', '1.5', '--heading', '90', '--ranges', '1:17']
    assert main(args + ['--vertical-path', 'isobar']) == 0
    assert 'heading 90 deg  on the isobar' in capsys.readouterr().out
    inp = PlanInputs(amplitude=0.5, period=9.0, tilt='inertial', depth=10.0, water_depth=30.0, propulsion=1.5,
                     heading=90.0, ranges='1:17', vertical_path='isobar', simulate=True)
    res = plan(inp)
    assert res['platform']['vertical_path'] == 'isobar' and res['inputs']['vertical_path'] == 'isobar'
    f = WaveField.monochromatic(0.5, 9.0, depth=H)
    ref = predict(f, Platform(depth=10.0, tilt='inertial', propulsion=1.5, heading=90.0, vertical_path='isobar'),
                  HEAD).total[:, 0]
    got = np.array([c['total_u'] for c in res['cells']])
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-15)
    model = np.array([c['model_u'] for c in res['cells']])  # the model follows the isobar too
    assert np.abs(model - got).max() < 0.01 * np.abs(got).max()
    with pytest.raises(PlanningError, match='--vertical-path'):
        plan(dataclasses.replace(inp, vertical_path='pressure'))
    with pytest.raises(SystemExit):
        main(args + ['--vertical-path', 'pressure'])
