"""The spectrum estimate of a platform on the isobar through its depth (``vertical_path``,
docs/spectrum.md "The vertical path"): its heave is a Fp(z0) sin(phi), not a Fs(z0) sin(phi).

The records come from the semi-analytical model (`platform_kinematics` with
``Platform(vertical_path='isobar')``), not from the estimator; their heave is checked against
the closed form a Fp(z0) first."""
import math

import numpy as np
import pytest

from wavebias_ros import wave_spectrum as ws
from wavebias_ros.platform import Platform
from wavebias_ros.semi_analytical_model import platform_kinematics
from wavebias_ros.spectra import DirectionalSpectrum, jonswap
from wavebias_ros.wave_kinematics import WaveField, depth_profiles
from wavebias_ros.wave_spectrum import SpectrumEstimator, attitude_tilt, estimate_spectrum

Z = 10.0  # platform depth (m)
H = 30.0  # water depth (m)
PERIODS = np.array([6.0, 7.0, 8.0, 9.0, 10.5, 12.0])
AMPLITUDES = np.array([0.25, 0.35, 0.5, 0.6, 0.45, 0.3])
DIRECTIONS = np.array([230.0, 240.0, 250.0, 255.0, 260.0, 270.0])
HS = 4 * math.sqrt(np.sum(AMPLITUDES ** 2) / 2)


def _field(depth):
    """Six waves well apart in frequency (their encounter frequencies stay resolved at 1.5 m/s:
    the sea of test_wave_spectrum's encounter test)."""
    return WaveField(AMPLITUDES, 2 * np.pi / PERIODS, DIRECTIONS, np.arange(6.0), depth=depth)


def _record(field, plat, duration=1200.0):
    t = np.arange(0.0, duration, 0.5)
    return t, platform_kinematics(field, plat, t)


def _mean_direction(a, d):
    w = a ** 2
    th = np.deg2rad(d)
    return math.degrees(math.atan2(np.sum(w * np.sin(th)), np.sum(w * np.cos(th)))) % 360


def _dir_error(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


@pytest.mark.parametrize('propulsion', [0.0, 1.5])
def test_in_deep_water_and_at_the_surface_the_paths_are_one(propulsion):
    """Fp = Fs = e^{kz} in deep water (bit for bit) and Fp(0) = Fs(0) = 1 in finite depth (to
    rounding): the two paths give the same estimate, drifting and through the encounter mapping."""
    plat = Platform(depth=Z, tilt='-0.5', propulsion=propulsion, heading=20.0, vertical_path='isobar')
    t, kin = _record(_field(None), plat, 600.0)
    kw = dict(tilt=attitude_tilt(kin.attitude), platform_depth=Z, f_max=0.3, segment_s=120.0,
              propulsion=plat.propulsion_vector if propulsion else None)
    mat = estimate_spectrum(t, kin.displacement, vertical_path='material', **kw)
    iso = estimate_spectrum(t, kin.displacement, vertical_path='isobar', **kw)
    assert mat.vertical_path == 'material' and iso.vertical_path == 'isobar'
    for name in ('energy', 'a1', 'b1', 'a2', 'b2', 'check', 'gamma_f', 'energy_std'):
        np.testing.assert_array_equal(getattr(iso, name), getattr(mat, name), err_msg=name)
    assert (iso.hs, iso.check_factor, iso.gamma) == (mat.hs, mat.check_factor, mat.gamma)
    # at the surface of 30 m of water
    plat0 = Platform(depth=0.0, tilt='-0.5', propulsion=propulsion, heading=20.0, vertical_path='isobar')
    t, kin = _record(_field(H), plat0, 600.0)
    kw.update(tilt=attitude_tilt(kin.attitude), platform_depth=0.0, water_depth=H)
    mat = estimate_spectrum(t, kin.displacement, vertical_path='material', **kw)
    iso = estimate_spectrum(t, kin.displacement, vertical_path='isobar', **kw)
    np.testing.assert_array_equal(iso.valid, mat.valid)
    for name in ('energy', 'a1', 'b1', 'a2', 'b2', 'check', 'gamma_f'):
        np.testing.assert_allclose(getattr(iso, name), getattr(mat, name), rtol=1e-12, atol=1e-15,
                                   err_msg=name)
    assert iso.hs == pytest.approx(mat.hs, rel=1e-12)


@pytest.mark.parametrize('propulsion, heading', [(0.0, 0.0), (1.5, 20.0), (1.5, 200.0), (1.5, 110.0)])
def test_finite_depth_isobar_record_gives_the_sea_back(propulsion, heading):
    """A depth-holding platform at 10 m in 30 m of water (gamma -0.5), drifting and at 1.5 m/s
    with, against and across the waves: processed on its path, Hs within 3% (the tolerance of
    test_wave_spectrum's finite-depth and encounter tests), the check factor 1, gamma and the
    mean direction kept; processed as a material-surface follower, Hs is high by the
    energy-weighted Fp/Fs of the sea (measured +16%) and the check factor low (0.86)."""
    field = _field(H)
    plat = Platform(depth=Z, tilt='-0.5', propulsion=propulsion, heading=heading, vertical_path='isobar')
    t, kin = _record(field, plat)
    fc, fs, fp = depth_profiles(field.k, -Z, H)
    # the record is the isobar's: its heave variance is that of a Fp(z0) (to the cross terms of a
    # finite record, ~2%), not that of a Fs(z0) (35% less)
    assert np.var(kin.displacement[:, 2]) == pytest.approx(np.sum((AMPLITUDES * fp) ** 2) / 2, rel=0.03)
    assert np.var(kin.displacement[:, 2]) > 1.25 * np.sum((AMPLITUDES * fs) ** 2) / 2
    kw = dict(tilt=attitude_tilt(kin.attitude), platform_depth=Z, water_depth=H, f_max=0.3,
              propulsion=plat.propulsion_vector if propulsion else None)
    iso = estimate_spectrum(t, kin.displacement, vertical_path='isobar', **kw)
    mat = estimate_spectrum(t, kin.displacement, vertical_path='material', **kw)
    ratio = math.sqrt(np.sum((AMPLITUDES * fp / fs) ** 2) / np.sum(AMPLITUDES ** 2))  # 1.16
    print(f'\nu_p {propulsion} heading {heading}: Hs isobar {iso.hs:.3f} ({iso.hs / HS - 1:+.2%}), material '
          f'{mat.hs:.3f} ({mat.hs / HS - 1:+.2%}; Fp/Fs {ratio:.3f}), check {iso.check_factor:.4f} / '
          f'{mat.check_factor:.4f}, gamma {iso.gamma:.4f} / {mat.gamma:.4f}, direction {iso.mean_direction:.1f} / '
          f'{mat.mean_direction:.1f} (true {_mean_direction(AMPLITUDES, DIRECTIONS):.1f})')
    assert iso.hs == pytest.approx(HS, rel=0.03)
    assert iso.check_factor == pytest.approx(1.0, abs=0.02 if propulsion == 0 else 0.05)
    assert 'check_factor' not in iso.flags
    assert abs(iso.gamma - (-0.5)) < (0.01 if propulsion == 0 else 0.03)
    assert iso.tp == pytest.approx(9.0, rel=0.03)
    assert _dir_error(iso.mean_direction, _mean_direction(AMPLITUDES, DIRECTIONS)) < 0.5
    # the material path's reading of the same record
    assert mat.hs / iso.hs == pytest.approx(ratio, rel=0.01)
    assert mat.hs > 1.12 * HS
    peaks = [int(np.argmin(np.abs(iso.frequency - 1 / T))) for T in PERIODS[1:5]]
    if propulsion == 0:  # per wave, the material path's check factor is Fs/Fp
        np.testing.assert_allclose(iso.check[peaks], 1.0, atol=0.02)
        np.testing.assert_allclose(mat.check[peaks], (fs / fp)[1:5], atol=0.02)
    assert mat.check_factor == pytest.approx(1.0 / ratio, abs=0.03)
    # the tilt response is relative to the wave slope (eq. 22), whatever the path: the same gamma(f);
    # the band value weights it by S(f) f^3, which differs a little
    both = iso.valid & mat.valid
    np.testing.assert_array_equal(iso.gamma_f[both], mat.gamma_f[both])
    assert abs(mat.gamma - iso.gamma) < 2e-3


def test_a_hydrostatic_isobar_follower_reads_gamma_minus_fp_over_fs():
    """The tilt response is the path's no matter: a hydrostatic platform's axis follows the isobar's
    normal, -a k Fp, so per wave gamma = -Fp/Fs on either path (measured within 0.035 at the six
    waves' bins, the leakage of their neighbours; the same numbers on both paths)."""
    field = _field(H)
    _, fs, fp = depth_profiles(field.k, -Z, H)
    gammas = []
    for path in ('material', 'isobar'):
        t, kin = _record(field, Platform(depth=Z, tilt='hydrostatic', vertical_path=path))
        e = estimate_spectrum(t, kin.displacement, tilt=attitude_tilt(kin.attitude), platform_depth=Z, water_depth=H, f_max=0.3,
                              vertical_path=path)
        peaks = [int(np.argmin(np.abs(e.frequency - 1 / T))) for T in PERIODS]
        gammas.append(e.gamma_f[peaks])
        np.testing.assert_allclose(e.gamma_f[peaks].real, -fp / fs, atol=0.04)
        assert e.hs == pytest.approx(HS, rel=0.03) and e.check_factor == pytest.approx(1.0, abs=0.02)
    np.testing.assert_allclose(gammas[1], gammas[0], atol=1e-3)


def _encounter_statistics(wf, plat, fz, f):
    """test_speed_through_water's endless-record statistics with the vertical response ``fz``."""
    from test_speed_through_water import _encounter_statistics as statistics
    return statistics(wf, plat, f, fz=fz)


@pytest.mark.parametrize('heading', [60.0, 240.0, 150.0])  # the waves go to 70 deg: with, against, across
def test_encounter_remap_of_a_spread_sea_on_the_isobar(heading):
    """The mapping alone (no record): a JONSWAP sea (Hs 2 m, Tp 9 s, from 250 deg, spread 30 deg)
    in 30 m of water met at 10 m and 1.5 m/s. The isobar platform's statistics mapped with
    vertical_path='isobar' give what the material platform's statistics give on the material
    path (to 0.1%; both 0.8-1.0% below the sea's Hs, as at the surface and in deep water: the
    mapping's own limit on this grid) and the mean direction within 0.5 deg; mapped as a
    material follower, Hs is high by the sea's Fp/Fs (1.13)."""
    f = np.linspace(0.04, 0.3, 60)
    sea = DirectionalSpectrum.from_frequency_spectrum(f, jonswap(f, 2.0, 9.0), 250.0, 30.0, n_directions=36)
    wf = sea.to_wavefield(rng=np.random.default_rng(1))
    wf = WaveField(wf.amplitude, wf.omega, wf.direction, wf.phase, depth=H)
    plat = Platform(depth=Z, propulsion=1.5, heading=heading, vertical_path='isobar')
    _, fs, fp = depth_profiles(wf.k, -Z, H)
    df = 1.0 / 120.0
    fg = np.arange(0.0, 1.0, df)
    V = wf.amplitude ** 2 / 2

    def remap(fz, path):
        czz, moments = _encounter_statistics(wf, plat, fz, fg)
        out, valid = ws._encounter_remap(fg, czz[None] / df, moments, (czz > 0) & (fg > 0), plat.propulsion_vector,
                                         0.0, 0.5, -Z, H, 9.81, 0.1, vertical_path=path)
        e = np.where(valid, out['energy'][0], 0.0)
        a1, b1 = (np.sum(e * np.nan_to_num(out[m][0])) for m in ('a1', 'b1'))
        return 4 * math.sqrt(np.sum(e) * df), math.degrees(math.atan2(b1, a1)) % 360
    hs_true = 4 * math.sqrt(np.sum(V))  # m0 = sum a^2 / 2
    hs_i, dir_i = remap(fp, 'isobar')
    hs_mm, dir_mm = remap(fs, 'material')  # a material-surface follower, its own path
    hs_m, _ = remap(fp, 'material')  # the isobar follower taken for a material one
    dir_true = math.degrees(math.atan2(np.sum(V * np.sin(np.deg2rad(wf.direction))),
                                       np.sum(V * np.cos(np.deg2rad(wf.direction))))) % 360
    ratio = math.sqrt(np.sum(V * (fp / fs) ** 2) / np.sum(V))
    print(f'\nheading {heading}: Hs isobar {hs_i:.4f} (material follower on its path {hs_mm:.4f}; isobar '
          f'follower as material {hs_m:.4f}) true {hs_true:.4f}; direction {dir_i:.2f} ({dir_mm:.2f}) true '
          f'{dir_true:.2f}; Fp/Fs {ratio:.3f}')
    assert hs_i == pytest.approx(hs_mm, rel=1e-3)
    assert hs_i == pytest.approx(hs_true, rel=0.015)
    assert _dir_error(dir_i, dir_true) < 0.5
    assert hs_m / hs_i == pytest.approx(ratio, rel=0.02)


def test_the_estimator_passes_the_path_and_bad_values_name_it():
    field = _field(H)
    plat = Platform(depth=Z, vertical_path='isobar')
    t, kin = _record(field, plat, 600.0)
    est = SpectrumEstimator(window_s=600.0, platform_depth=Z, water_depth=H, f_max=0.3, vertical_path='isobar')
    est.append(t, *kin.displacement.T)
    e = est.estimate()
    ref = estimate_spectrum(t, kin.displacement, window_s=1200.0, platform_depth=Z, water_depth=H, f_max=0.3,
                            segment_s=120.0, vertical_path='isobar')
    assert e.vertical_path == 'isobar' and e.hs == ref.hs
    for bad in ('pressure', 'Isobar', None, 1):
        with pytest.raises(ValueError, match='vertical_path'):
            SpectrumEstimator(vertical_path=bad)
        with pytest.raises(ValueError, match='vertical_path'):
            estimate_spectrum(t, kin.displacement, vertical_path=bad)


# --- the spectrum node --------------------------------------------------------------------------

def test_spectrum_node_vertical_path_parameter():
    """The node's ``vertical_path`` (the correction node's parameter of the same name and values):
    a depth-holding platform's motion through the node gives the sea's Hs on 'isobar', ~16% more
    on the default 'material'; a bad value stops the node at start-up naming the parameter."""
    pytest.importorskip('nav_msgs.msg')
    from nav_msgs.msg import Odometry

    from wavebias_ros.adcp_processing import matrix_to_quaternion
    from wavebias_ros.ros.nodes.correction_processor import CorrectionProcessor
    from wavebias_ros.ros.nodes.processor import ParameterError
    from wavebias_ros.ros.nodes.spectrum_processor import SpectrumProcessor
    from wavebias_ros.ros.wire.messages import ns_to_stamp

    spec, corr = SpectrumProcessor.PARAMETERS['vertical_path'], CorrectionProcessor.PARAMETERS['vertical_path']
    assert spec.default == corr.default == 'material'
    for v in ('material', 'isobar', 'pressure', 3):
        assert (spec.check(v) is None) == (corr.check(v) is None) == (v in ('material', 'isobar'))
    for bad in ('pressure', 'ISOBAR', 1.0, None):
        with pytest.raises(ParameterError, match='vertical_path') as info:
            SpectrumProcessor({'vertical_path': bad})
        assert info.value.parameter == 'vertical_path'

    plat = Platform(depth=Z, tilt='-0.5', vertical_path='isobar')
    t, kin = _record(_field(H), plat, 1200.5)
    msgs = []
    for i in range(t.size):
        o = Odometry()
        o.header.stamp = ns_to_stamp(int(round((1000.0 + t[i]) * 1e9)))
        o.header.frame_id = 'enu'
        o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z = kin.displacement[i].tolist()
        q = matrix_to_quaternion(kin.attitude[i])
        o.pose.pose.orientation.x, o.pose.pose.orientation.y, o.pose.pose.orientation.z, \
            o.pose.pose.orientation.w = (float(v) for v in q)
        msgs.append(o)

    def sea_state(path):
        params = {'window_s': 1200.0, 'update_s': 600.0, 'asynchronous': False, 'motion_highpass_period_s': 0.0,
                  'platform_depth_m': Z, 'water_depth_m': H, 'f_max': 0.3, 'gamma': '-0.5'}
        if path is not None:
            params['vertical_path'] = path
        proc = SpectrumProcessor(params)
        out = [o for m in msgs for topic, o in proc.handle('wavebias/motion', m, 0) if topic == 'wavebias/sea_state']
        assert len(out) == 1 and proc.counts['dropped'] == 0
        return {kv.key: kv.value for kv in out[-1].status[0].values}, proc
    iso, proc = sea_state('isobar')
    default, _ = sea_state(None)
    assert proc.estimator.vertical_path == 'isobar'
    ref = estimate_spectrum(t, kin.displacement, window_s=1200.0, platform_depth=Z, water_depth=H, f_max=0.3,
                            vertical_path='isobar')
    print(f"\nnode: Hs isobar {iso['hs_m']} material {default['hs_m']} (sea {HS:.3f}; estimate_spectrum "
          f"{ref.hs:.4f}), check {iso['check_factor']} / {default['check_factor']}")
    assert float(iso['hs_m']) == pytest.approx(ref.hs, rel=1e-3)
    assert float(iso['hs_m']) == pytest.approx(HS, rel=0.03)
    assert float(iso['check_factor']) == pytest.approx(1.0, abs=0.03)
    assert complex(iso['gamma_estimated']) == pytest.approx(-0.5, abs=0.02)
    assert float(default['hs_m']) > 1.1 * float(iso['hs_m'])
