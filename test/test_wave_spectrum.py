"""SpectrumEstimator: conventions on known cases, transfer functions, windows, and the simulated
surface vehicle (truth displacement and the AHRS's own output)."""
import dataclasses
import math

import numpy as np
import pytest
from scipy import signal

from wavebias_ros.directions import propagation_vector
from wavebias_ros.platform import Platform
from wavebias_ros.scenarios import SCENARIOS, simulate_scenario
from wavebias_ros.semi_analytical_model import platform_kinematics
from wavebias_ros.spectra import DirectionalSpectrum, jonswap
from wavebias_ros.wave_ahrs import MotionFilter, WaveAHRS, run_batch
from wavebias_ros.wave_kinematics import WaveField
from wavebias_ros.wave_spectrum import SpectrumEstimator, attitude_tilt, estimate_spectrum


def _record(field, depth, duration, fs=2.0):
    t = np.arange(0.0, duration, 1.0 / fs)
    kin = platform_kinematics(field, Platform(depth=depth), t)
    return t, kin.displacement, kin


# --- conventions ---------------------------------------------------------------------------

def test_a_wave_from_the_west_travels_east():
    """The convention the estimator relies on (docs/interfaces.md, footnote 3 of the paper)."""
    assert np.allclose(propagation_vector(270.0), [1.0, 0.0])
    wave = WaveField.monochromatic(0.5, 8.0, direction=270.0)
    t, x, kin = _record(wave, 0.0, 16.0, fs=10.0)
    crest = np.argmax(x[:, 2])
    assert kin.velocity[crest, 0] > 0.9 * 0.5 * 2 * np.pi / 8  # forward (east) under the crest
    assert abs(kin.velocity[crest, 1]) < 1e-9


@pytest.mark.parametrize('direction', [0.0, 45.0, 90.0, 200.0, 270.0, 330.0])
def test_monochromatic_direction_and_moments(direction):
    wave = WaveField.monochromatic(0.5, 8.0, direction=direction)
    t, x, _ = _record(wave, 0.0, 640.0)
    e = estimate_spectrum(t, x, segment_s=128.0)
    ip = int(np.nanargmax(e.energy))
    th = math.radians(direction)
    assert e.a1[ip] == pytest.approx(math.cos(th), abs=0.01)
    assert e.b1[ip] == pytest.approx(math.sin(th), abs=0.01)
    assert e.a2[ip] == pytest.approx(math.cos(2 * th), abs=0.01)
    assert e.b2[ip] == pytest.approx(math.sin(2 * th), abs=0.01)
    assert (e.peak_direction - direction + 180) % 360 - 180 == pytest.approx(0.0, abs=0.5)
    assert (e.mean_direction - direction + 180) % 360 - 180 == pytest.approx(0.0, abs=0.5)
    assert e.spread_deg < 3.0
    assert e.hs == pytest.approx(4 * 0.5 / math.sqrt(2), rel=0.02)
    assert e.tp == pytest.approx(8.0, rel=0.02)
    assert e.check_factor == pytest.approx(1.0, abs=0.02)


def test_depth_attenuation_and_finite_water_depth():
    field = WaveField(np.array([0.4, 0.3]), 2 * np.pi / np.array([9.0, 6.5]), np.array([120.0, 150.0]),
                      np.array([0.3, 1.1]), depth=40.0)
    t, x, _ = _record(field, 15.0, 1200.0)
    e = estimate_spectrum(t, x, platform_depth=15.0, water_depth=40.0, segment_s=240.0)
    hs_true = 4 * math.sqrt(np.sum(field.amplitude ** 2) / 2)
    assert e.hs == pytest.approx(hs_true, rel=0.03)
    peaks = [int(np.argmin(np.abs(e.frequency - 1 / T))) for T in (9.0, 6.5)]
    assert np.allclose(e.check[peaks], 1.0, atol=0.02)
    assert e.check_factor == pytest.approx(1.0, abs=0.02)
    # without the depth correction the surface energy would be underestimated a lot
    shallow = estimate_spectrum(t, x, platform_depth=0.0, water_depth=40.0, segment_s=240.0)
    assert shallow.hs < 0.8 * hs_true


def test_noise_floor_cuts_what_the_depth_hides():
    field = WaveField(np.array([0.5, 0.05]), 2 * np.pi / np.array([10.0, 3.0]), np.array([300.0, 300.0]),
                      np.array([0.0, 0.0]))
    t, x, _ = _record(field, 20.0, 600.0)
    e = estimate_spectrum(t, x, platform_depth=20.0, noise_floor=0.1)
    k = (2 * np.pi * e.frequency) ** 2 / 9.81
    cut = np.exp(-k * 20.0) < 0.1
    assert not e.valid[cut].any() and np.all(np.isnan(e.energy[cut]))
    assert e.valid[(~cut) & (e.frequency > 0.05) & (e.frequency < 0.15)].all()


def test_broadband_sea_bulk_parameters():
    f = np.linspace(0.04, 0.45, 42)
    sea = DirectionalSpectrum.from_frequency_spectrum(f, jonswap(f, 2.0, 9.0), 250.0, 30.0, n_directions=24)
    rng = np.random.default_rng(3)
    wf = sea.to_wavefield(rng=rng)
    # jitter each component inside its frequency bin, as the scenario simulator does: components
    # on exactly the same frequency add up to one sinusoid of random amplitude
    om = wf.omega + 2 * np.pi * (f[1] - f[0]) * rng.uniform(-0.5, 0.5, len(wf))
    field = WaveField(wf.amplitude, om, wf.direction, wf.phase)
    t, x, _ = _record(field, 0.0, 1800.0)
    e = estimate_spectrum(t, x, segment_s=180.0)
    print(f'\nbroadband (1800 s): Hs {e.hs:.3f} (4 std {4 * x[:, 2].std():.3f}, nominal 2.0) Tp {e.tp:.2f} '
          f'mean {e.mean_direction:.1f} peak {e.peak_direction:.1f} spread {e.spread_deg:.1f} '
          f'check {e.check_factor:.3f} Stokes {e.stokes_surface.round(4)} (true {sea.stokes_drift(0.0).round(4)})')
    assert e.hs == pytest.approx(4 * x[:, 2].std(), rel=0.03)
    assert e.hs == pytest.approx(2.0, rel=0.10)
    assert e.tp == pytest.approx(9.0, abs=0.8)
    assert abs(e.mean_direction - 250.0) < 5.0
    assert abs(e.spread_deg - 30.0) < 5.0
    assert e.check_factor == pytest.approx(1.0, abs=0.05)
    us = sea.stokes_drift(0.0)
    assert np.linalg.norm(e.stokes_surface - us) < 0.2 * np.linalg.norm(us)
    prof = e.stokes_profile(np.array([0.0, -5.0, -20.0]))
    assert np.all(np.diff(np.linalg.norm(prof, axis=1)) < 0)  # decays with depth
    assert e.quality > 0.9


def test_motion_filter_response_is_divided_out():
    wave = WaveField(np.array([0.6, 0.4]), 2 * np.pi / np.array([11.0, 7.0]), np.array([30.0, 80.0]),
                     np.array([0.0, 2.0]))
    fs = 2.0
    t, x, kin = _record(wave, 0.0, 1800.0, fs)
    T = 35.0
    sos = MotionFilter.design(fs, T, 3, 'disp')
    xf = signal.sosfilt(sos, kin.acceleration, axis=0)  # what an AHRS outputs (horizontal filter)
    late = t > 600
    plain = estimate_spectrum(t[late], xf[late], segment_s=240.0)
    corrected = estimate_spectrum(t[late], xf[late], segment_s=240.0,
                                  motion_response=lambda f: (MotionFilter.response(f, T, fs=fs),) * 2)
    hs_true = 4 * math.sqrt(np.sum(wave.amplitude ** 2) / 2)
    assert abs(plain.hs / hs_true - 1) > 0.05  # the compensated high-pass has gain at 11 s
    assert corrected.hs == pytest.approx(hs_true, rel=0.02)
    assert corrected.check_factor == pytest.approx(1.0, abs=0.03)


# --- streaming -------------------------------------------------------------------------------

def test_windows_updates_and_gaps():
    est = SpectrumEstimator(window_s=300.0, update_s=60.0)
    rng = np.random.default_rng(0)
    fs = 2.0
    times = []
    for i in range(int(700 * fs)):
        t = i / fs
        est.append(t, *rng.normal(0, 0.1, 3))
        if est.ready():
            e = est.estimate()
            times.append(e.time)
            assert e.window_s == 300.0 and e.n_samples >= 600
    assert times == pytest.approx([300.0, 360.0, 420.0, 480.0, 540.0, 600.0, 660.0])
    with pytest.raises(ValueError):
        est.append(10.0, 0.0, 0.0, 0.0)  # backwards
    with pytest.raises(ValueError):
        est.append(800.0, np.nan, 0.0, 0.0)
    est.append(710.0, 0.0, 0.0, 0.0)  # a gap: a new window starts
    assert est.resets == 1 and est.span == 0.0 and not est.ready()
    arr_t = 710.0 + np.arange(1, 700) / fs
    est.append(arr_t, *rng.normal(0, 0.1, (3, arr_t.size)))  # arrays too
    assert est.ready() and est.estimate().time == pytest.approx(arr_t[-1])
    with pytest.raises(ValueError):
        SpectrumEstimator(f_max=2.0, sample_rate=2.0)
    with pytest.raises(ValueError):
        SpectrumEstimator(platform_depth=50.0, water_depth=30.0)


# --- the simulated surface vehicle ------------------------------------------------------------

@pytest.fixture(scope='module')
def asv():
    sc = SCENARIOS['asv_down']  # a 25 Hz IMU keeps the test short
    sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, adcp_rate=0.01, imu_rate=25.0,
                                                             mag_rate=5.0, truth_rate=5.0))
    data = simulate_scenario(sc, 520.0, seed=4)
    imu = data.imu
    ahrs = WaveAHRS()
    res = run_batch(imu['time'], imu['angular_velocity'], imu['linear_acceleration'],
                    data.mag['time'], data.mag['field'])
    return data, res, ahrs


def test_surface_vehicle_spectrum_from_truth_and_from_the_ahrs(asv):
    data, res, ahrs = asv
    sea, tr = data.scenario.sea, data.truth
    window = 300.0
    response = lambda f: (ahrs.motion_response(f), ahrs.motion_response(f, vertical=True))  # noqa: E731
    est_truth = SpectrumEstimator(window_s=window, platform_depth=data.scenario.platform.depth)
    est_truth.append(tr['time'], *tr['displacement'].T)
    e_t = est_truth.estimate()
    est_ahrs = SpectrumEstimator(window_s=window, platform_depth=data.scenario.platform.depth,
                                 motion_response=response)
    est_ahrs.append(res.time, *res.displacement.T)
    e_a = est_ahrs.estimate()
    w = tr['time'] > tr['time'][-1] - window
    hs_record = 4 * tr['displacement'][w, 2].std()
    true_stokes = tr['stokes_surface']
    for label, e in (('truth', e_t), ('ahrs', e_a)):
        print(f'\nasv_down {label}: Hs {e.hs:.3f} (record {hs_record:.3f}, nominal {sea.hs}) Tp {e.tp:.2f} '
              f'(nominal {sea.tp}, encountered from a platform at 0.8 m/s) mean dir {e.mean_direction:.1f} '
              f'peak dir {e.peak_direction:.1f} (true {sea.direction}) spread {e.spread_deg:.1f} '
              f'(true {sea.spread}) check {e.check_factor:.2f} Stokes {e.stokes_surface.round(4)} '
              f'(true {true_stokes.round(4)}) quality {e.quality:.2f}')
    assert e_t.hs == pytest.approx(hs_record, rel=0.05)
    assert e_a.hs == pytest.approx(e_t.hs, rel=0.10)
    assert e_t.hs == pytest.approx(sea.hs, rel=0.25)  # one 300 s record of a random sea
    for e in (e_t, e_a):
        assert abs((e.mean_direction - sea.direction + 180) % 360 - 180) < 10.0
        assert abs(e.spread_deg - sea.spread) < 10.0
        assert e.tp == pytest.approx(sea.tp, abs=1.5)
        assert np.linalg.norm(e.stokes_surface - true_stokes) < 0.5 * np.linalg.norm(true_stokes)


# --- the tilt response, the directional distribution, other horizontal sources -----------------

@pytest.fixture(scope='module')
def broadband_field():
    f = np.linspace(0.04, 0.45, 42)
    sea = DirectionalSpectrum.from_frequency_spectrum(f, jonswap(f, 2.0, 9.0), 250.0, 30.0, n_directions=24)
    rng = np.random.default_rng(3)
    wf = sea.to_wavefield(rng=rng)
    om = wf.omega + 2 * np.pi * (f[1] - f[0]) * rng.uniform(-0.5, 0.5, len(wf))
    return WaveField(wf.amplitude, om, wf.direction, wf.phase)


@pytest.mark.parametrize('tilt, depth, gamma', [('hydrostatic', 0.0, -1.0), ('inertial', 0.0, 1.0),
                                                ('-0.5', 0.0, -0.5), ('0.3+0.4j', 0.0, 0.3 + 0.4j),
                                                ('hydrostatic', 10.0, -1.0)])
def test_tilt_response_gamma_is_recovered(broadband_field, tilt, depth, gamma):
    """gamma (eq. 22) from the tilt and the horizontal excursion of the semi-analytical model's
    platform; complex gamma is a phase-shifted response (engineering convention)."""
    t = np.arange(0.0, 1200.0, 0.5)
    kin = platform_kinematics(broadband_field, Platform(depth=depth, tilt=tilt), t)
    e = estimate_spectrum(t, kin.displacement, tilt=attitude_tilt(kin.attitude), platform_depth=depth,
                          f_max=0.5 if depth == 0 else 0.3)
    assert abs(e.gamma - gamma) < 0.01
    band = e.valid & (e.energy > 0.1 * np.nanmax(e.energy))
    assert np.all(np.abs(e.gamma_f[band] - gamma) < 0.05)
    assert e.gamma_coherence > 0.99 and 'low_coherence' not in e.flags
    assert 0 <= e.gamma_std < 0.01
    # no tilt, no gamma
    plain = estimate_spectrum(t, kin.displacement, platform_depth=depth, f_max=0.5 if depth == 0 else 0.3)
    assert np.isnan(plain.gamma) and np.all(np.isnan(plain.gamma_f))


def test_tilt_noise_lowers_the_coherence_and_is_flagged(broadband_field):
    t = np.arange(0.0, 1200.0, 0.5)
    kin = platform_kinematics(broadband_field, Platform(tilt='hydrostatic'), t)
    noisy = attitude_tilt(kin.attitude) + np.random.default_rng(1).normal(0.0, 0.3, (t.size, 2))  # ~17 deg of noise
    e = estimate_spectrum(t, kin.displacement, tilt=noisy)
    assert e.gamma_coherence < 0.5 and 'low_coherence' in e.flags


def test_pitch_roll_heave_and_velocity_sources_give_the_same_directions(broadband_field):
    t = np.arange(0.0, 1200.0, 0.5)
    kin = platform_kinematics(broadband_field, Platform(tilt='-0.5'), t)
    xyz = estimate_spectrum(t, kin.displacement)
    prh = estimate_spectrum(t, kin.displacement, tilt=attitude_tilt(kin.attitude), horizontal='tilt', gamma_prior=-0.5)
    vel = estimate_spectrum(t, kin.displacement, horizontal='velocity',
                            velocity=(t[::2], kin.velocity[::2, :2]))  # a 1 Hz GPS
    for e in (prh, vel):
        band = xyz.valid & (xyz.energy > 0.1 * np.nanmax(xyz.energy))
        assert np.allclose(e.a1[band], xyz.a1[band], atol=0.03)
        assert np.allclose(e.b1[band], xyz.b1[band], atol=0.03)
        assert e.hs == pytest.approx(xyz.hs, rel=1e-9)
        assert abs(e.mean_direction - xyz.mean_direction) < 1.0
        assert abs(e.spread_deg - xyz.spread_deg) < 1.5
    assert prh.check_factor == pytest.approx(xyz.check_factor, abs=0.02)  # gamma_prior is right
    wrong = estimate_spectrum(t, kin.displacement, tilt=attitude_tilt(kin.attitude), horizontal='tilt', gamma_prior=0.5)
    assert abs((wrong.mean_direction - xyz.mean_direction) % 360 - 180) < 2.0  # the sign of gamma flips it
    with pytest.raises(ValueError):
        estimate_spectrum(t, kin.displacement, horizontal='tilt')
    with pytest.raises(ValueError):
        estimate_spectrum(t, kin.displacement, horizontal='velocity')


def test_jackknife_errors_are_honest(broadband_field):
    """The jackknife standard error of Hs against the scatter of Hs over independent windows."""
    t = np.arange(0.0, 6000.0, 0.5)
    kin = platform_kinematics(broadband_field, Platform(), t)
    hs, std = [], []
    for i in range(5):
        w = (t >= 1200.0 * i) & (t < 1200.0 * (i + 1))
        e = estimate_spectrum(t[w], kin.displacement[w])
        hs.append(e.hs)
        std.append(e.hs_std)
        assert np.all(e.a1_std[e.valid] >= 0) and e.n_segments == 8  # 1199.5 s of 240 s halves
    scatter = float(np.std(hs, ddof=1))
    print(f'\nHs over five 20-min windows {np.round(hs, 3)}: scatter {scatter:.3f} m, jackknife {np.mean(std):.3f} m')
    assert 0.3 * scatter < np.mean(std) < 3.0 * scatter + 0.01


def test_directional_distribution_methods():
    """MEM reproduces the first four moments, keeps one peak one and resolves two systems;
    Lygre & Krogstad's MEM matches the moments but splits a single peak; DFM and cos-2s are broad."""
    from scipy.signal import find_peaks
    from wavebias_ros.spectra import cos2s_spreading
    from wavebias_ros.wave_spectrum import directional_distribution
    dirs = np.arange(72) * 5.0
    th = np.deg2rad(dirs)

    def moments(D):
        return [float(np.sum(D * fn(n * th)) * 5.0) for n, fn in ((1, np.cos), (1, np.sin), (2, np.cos), (2, np.sin))]

    for D_true, peaks_true in ((cos2s_spreading(dirs, 60.0, 20.0), [60.0]),
                               (0.6 * cos2s_spreading(dirs, 60.0, 15.0) + 0.4 * cos2s_spreading(dirs, 200.0, 15.0),
                                [60.0, 200.0])):
        m = moments(D_true)
        D = directional_distribution(*[np.array([v]) for v in m], dirs, 'mem')[0]
        assert np.sum(D) * 5.0 == pytest.approx(1.0)
        assert moments(D) == pytest.approx(m, abs=0.01)
        pk, _ = find_peaks(np.r_[D[-1], D, D[0]], height=0.1 * D.max())
        assert sorted(dirs[(pk - 1) % 72]) == pytest.approx(peaks_true, abs=5.0)
        if len(peaks_true) == 1:
            assert np.sum(np.abs(D - D_true)) * 5.0 < 0.01  # a cos-2s sea is a maximum-entropy one
        lk = directional_distribution(*[np.array([v]) for v in m], dirs, 'mem_lk')[0]
        assert moments(lk) == pytest.approx(m, abs=0.01)
        for method in ('dfm', 'cos2s'):
            Dm = directional_distribution(*[np.array([v]) for v in m], dirs, method)[0]
            assert np.all(Dm >= 0) and np.sum(Dm) * 5.0 == pytest.approx(1.0)
            if method == 'cos2s':
                assert moments(Dm)[:2] == pytest.approx(m[:2], abs=0.01)
    nan = directional_distribution(np.array([np.nan]), np.array([0.0]), np.array([0.0]), np.array([0.0]), dirs)
    assert np.all(np.isnan(nan))
    with pytest.raises(ValueError):
        directional_distribution(0.5, 0.0, 0.0, 0.0, dirs, 'imlm')


def test_small_motion_and_clipping_are_flagged():
    from wavebias_ros.wave_spectrum import clipped_samples
    wave = WaveField.monochromatic(0.01, 8.0, direction=90.0)
    t, x, kin = _record(wave, 0.0, 600.0)
    e = estimate_spectrum(t, x)
    assert 'motion_too_small' in e.flags and e.hs < 0.05
    acc = 9.81 + 3.0 * np.sin(np.arange(1000) * 0.05)
    assert clipped_samples(acc[:, None]) == 0
    clipped = np.minimum(acc, 11.5)  # a sensor saturating at 11.5 m/s^2
    n = clipped_samples(np.c_[np.zeros(1000) + 0.1 * np.cos(np.arange(1000)), clipped])
    assert n == int(np.sum(clipped == 11.5))
    assert clipped_samples(np.zeros((10, 3))) == 0


@pytest.mark.parametrize('heading', [20.0, 200.0, 110.0])
def test_encounter_frequency_correction_for_a_self_propelled_platform(heading):
    """An AUV at 10 m and 1.5 m/s meets the waves at omega - k . u_p (eq. 62) and its excursion
    is amplified by gamma_p: with its through-the-water velocity, Hs, Tp and gamma come back.
    Six waves well apart in frequency and direction, so that their encounter frequencies stay
    resolved and the record's variance is the sea's (in a random broadband sea, encounter
    frequencies crowd and a 20-min record's variance scatters by tens of percent)."""
    periods = np.array([6.0, 7.0, 8.0, 9.0, 10.5, 12.0])
    field = WaveField(np.array([0.25, 0.35, 0.5, 0.6, 0.45, 0.3]), 2 * np.pi / periods,
                      np.array([230.0, 240.0, 250.0, 255.0, 260.0, 270.0]), np.arange(6.0))
    t = np.arange(0.0, 1200.0, 0.5)
    plat = Platform(depth=10.0, tilt='-0.5', propulsion=1.5, heading=heading)
    kin = platform_kinematics(field, plat, t)
    kw = dict(tilt=attitude_tilt(kin.attitude), platform_depth=10.0, f_max=0.3)
    naive = estimate_spectrum(t, kin.displacement, **kw)
    fixed = estimate_spectrum(t, kin.displacement, propulsion=plat.propulsion_vector, **kw)
    hs = 4 * math.sqrt(np.sum(field.amplitude ** 2) / 2)
    print(f'\nheading {heading}: Hs {naive.hs:.3f} -> {fixed.hs:.3f} (true {hs:.3f}), Tp {naive.tp:.2f} -> '
          f'{fixed.tp:.2f} (9), gamma {naive.gamma:.3f} -> {fixed.gamma:.3f}, dir '
          f'{naive.mean_direction:.1f} -> {fixed.mean_direction:.1f}, check {naive.check_factor:.3f} -> '
          f'{fixed.check_factor:.3f}')
    assert 'encounter_corrected' in fixed.flags
    assert fixed.hs == pytest.approx(hs, rel=0.03)
    assert fixed.tp == pytest.approx(9.0, rel=0.03)
    assert abs(fixed.gamma - (-0.5)) < 0.03
    assert fixed.check_factor == pytest.approx(1.0, abs=0.05)
    if heading != 110.0:  # along the waves the correction matters
        assert abs(naive.tp / 9.0 - 1) > 0.05 and abs(naive.gamma + 0.5) > 0.03


# --- the targets on two platforms, from the AHRS's own output ---------------------------

def _ahrs_case(name, duration=820.0, seed=4):
    sc = SCENARIOS[name]
    sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, adcp_rate=0.01, imu_rate=25.0,
                                                             mag_rate=5.0, truth_rate=5.0))
    data = simulate_scenario(sc, duration, seed=seed)
    imu = data.imu
    res = run_batch(imu['time'], imu['angular_velocity'], imu['linear_acceleration'],
                    data.mag['time'], data.mag['field'])
    return data, res


@pytest.mark.parametrize('name, f_max', [('asv_down', 0.5), ('float_up', 0.3)])
def test_targets_against_the_record_from_the_ahrs_output(name, f_max):
    """The issue's targets (Hs 3%, Tp one bin, peak direction 5 deg, spread 5 deg, surface Stokes
    drift 5%, gamma 0.1), for the estimate from the AHRS's own motion output against the same
    estimator on the true motion of the same record: a 10-minute record of a random sea scatters
    by more than the targets around the sea's nominal values (docs/spectrum.md, benchmark: the
    record's Hs is up to 6.6% off), which no estimator can know; bench/spectrum_accuracy.py
    scores against the nominal sea too. The surface vehicle's encounter frequency is corrected."""
    data, res = _ahrs_case(name)
    sc, tr = data.scenario, data.truth
    ahrs = WaveAHRS()
    response = lambda f: (ahrs.motion_response(f), ahrs.motion_response(f, vertical=True))  # noqa: E731
    settled = res.time >= res.time[0] + ahrs.motion_settling_time
    tilt = attitude_tilt(res.matrix[settled])
    window = 600.0
    kw = dict(window_s=window, platform_depth=sc.platform.depth, f_max=f_max,
              propulsion=sc.platform.propulsion_vector if sc.platform.propulsion else None)
    t_a = res.time[settled]
    e_a = estimate_spectrum(t_a, res.displacement[settled], tilt=tilt, motion_response=response, **kw)
    w = (tr['time'] >= t_a[-1] - window - 1) & (tr['time'] <= t_a[-1])
    e_t = estimate_spectrum(tr['time'][w], tr['displacement'][w], tilt=attitude_tilt(tr['attitude'][w]), **kw)
    df = e_t.frequency[1] - e_t.frequency[0]
    ang = lambda a, b: abs((a - b + 180) % 360 - 180)  # noqa: E731
    gamma_true = {'hydrostatic': -1.0, 'inertial': 1.0}[sc.platform.tilt]
    print(f'\n{name}: Hs {e_a.hs:.3f} / record {e_t.hs:.3f} (sea {sc.sea.hs}), Tp {e_a.tp:.2f} / {e_t.tp:.2f}, '
          f'peak dir {e_a.peak_direction:.1f} / {e_t.peak_direction:.1f}, spread {e_a.spread_deg:.1f} / '
          f'{e_t.spread_deg:.1f}, Stokes {np.round(e_a.stokes_surface, 4)} / {np.round(e_t.stokes_surface, 4)}, '
          f'gamma {e_a.gamma:.3f} / {e_t.gamma:.3f} (true {gamma_true}), flags {e_a.flags}')
    assert e_a.hs == pytest.approx(e_t.hs, rel=0.03)
    assert abs(1 / e_a.tp - 1 / e_t.tp) <= df
    assert ang(e_a.peak_direction, e_t.peak_direction) <= 5.0
    assert abs(e_a.spread_deg - e_t.spread_deg) <= 5.0
    assert np.linalg.norm(e_a.stokes_surface - e_t.stokes_surface) <= 0.05 * np.linalg.norm(e_t.stokes_surface)
    assert abs(e_a.gamma - gamma_true) <= 0.1 and abs(e_t.gamma - gamma_true) <= 0.1
    # and the record against the sea it was drawn from, within its own sampling scatter
    assert e_t.hs == pytest.approx(sc.sea.hs, rel=0.15)
    assert ang(e_t.mean_direction, sc.sea.direction) < 10.0


def test_smooth_moments_with_fewer_frequencies_than_bins():
    """A short window can leave fewer valid frequencies than the smoothing kernel (a float's
    60 s window: 2): the moments keep their length (np.convolve 'same' would return 5)."""
    from wavebias_ros.wave_spectrum import smooth_moments
    rng = np.random.default_rng(0)
    for n in (1, 2, 4, 5, 12):
        e = rng.uniform(0.5, 1.0, n)
        m = [rng.uniform(-1, 1, n) for _ in range(4)]
        out = smooth_moments(e, *m, bins=5)
        assert [x.shape for x in out] == [(n,)] * 4
        if n >= 5:
            k = np.ones(5)
            assert np.array_equal(out[0], np.convolve(e * m[0], k, 'same') / np.convolve(e, k, 'same'))
