"""Spectrum from buoy moments and the cached bias predictor."""
import time

import numpy as np
import pytest

from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.bias_correction import (MAX_SPREAD_DEG, BiasPredictor, PlatformState, moments_of,
                                          spectrum_from_moments)
from wavebias_ros.bias_kernels import predict
from wavebias_ros.platform import Platform
from wavebias_ros.scenarios import fourier_coefficients
from wavebias_ros.spectra import DirectionalSpectrum, cos2s_spreading, jonswap

F = np.linspace(0.04, 0.45, 36)


def _spread(a1, b1):
    return np.rad2deg(np.sqrt(2 * (1 - np.hypot(a1, b1))))


def test_round_trip_against_cos2s_spectrum():
    sea = DirectionalSpectrum.from_frequency_spectrum(F, jonswap(F, 2.0, 9.0), 250.0, 30.0, 72)
    a1, b1, a2, b2 = fourier_coefficients(sea)
    np.testing.assert_allclose(np.rad2deg(np.arctan2(b1, a1)) % 360, 250.0, atol=1e-9)
    np.testing.assert_allclose(_spread(a1, b1), 30.0, rtol=2e-3)  # the grid's cos-2s
    rebuilt = spectrum_from_moments(F, sea.frequency_spectrum(), a1, b1, a2, b2, n_directions=36)
    assert rebuilt.direction.size == 36
    A1, B1, A2, B2 = moments_of(rebuilt)
    np.testing.assert_allclose(A1, a1, atol=1e-9)
    np.testing.assert_allclose(B1, b1, atol=1e-9)
    np.testing.assert_allclose(A2, a2, atol=1e-4)  # the shape is cos-2s as well
    np.testing.assert_allclose(B2, b2, atol=1e-4)
    assert rebuilt.hs() == pytest.approx(sea.hs(), rel=1e-12)
    assert rebuilt.mean_direction() == pytest.approx(250.0, abs=1e-6)
    np.testing.assert_allclose(rebuilt.frequency_spectrum(), sea.frequency_spectrum(), rtol=1e-12)
    # and the Stokes drift, what the biases scale with
    z = np.array([0.0, -2.0, -10.0])
    np.testing.assert_allclose(rebuilt.stokes_drift(z), sea.stokes_drift(z), rtol=1e-9, atol=1e-12)


def test_direction_and_spread_per_frequency():
    rng = np.random.default_rng(1)
    mean = rng.uniform(0, 360, F.size)
    spread = rng.uniform(15, 70, F.size)
    dirs = np.arange(360) * 1.0
    D = np.array([cos2s_spreading(dirs, m, s) for m, s in zip(mean, spread)])
    E = jonswap(F, 1.5, 7.0)
    sea = DirectionalSpectrum(F, dirs, E[:, None] * D)
    a1, b1, a2, b2 = moments_of(sea)
    rebuilt = spectrum_from_moments(F, E, a1, b1, a2, b2, n_directions=24)
    A1, B1, _, _ = moments_of(rebuilt)
    np.testing.assert_allclose(np.rad2deg(np.arctan2(B1, A1)) % 360, mean, atol=1e-6)
    np.testing.assert_allclose(_spread(A1, B1), _spread(a1, b1), rtol=1e-9)
    np.testing.assert_allclose(_spread(a1, b1), spread, rtol=1e-5)  # the 1-deg grid's cos-2s


def test_convention_waves_from_the_east():
    # a1 = <cos theta>, b1 = <sin theta> in NDBC: b1 = 0.9 means waves FROM the East (90 deg)
    s = spectrum_from_moments([0.1, 0.2], [1.0, 0.5], [0.0, 0.0], [0.9, 0.9])
    assert s.mean_direction() == pytest.approx(90.0, abs=1e-6)
    stokes = s.stokes_drift(0.0)
    assert stokes[0] < 0 and abs(stokes[1]) < 1e-12 * abs(stokes[0])  # drift towards the West


def test_spreads_are_clipped_and_bad_rows_handled():
    f = [0.05, 0.1, 0.15, 0.2, 0.25, np.nan, 0.3]
    E = [1.0, 1.0, -2.0, 1.0, np.nan, 1.0, 1.0]
    a1 = [0.0, 1.3, 0.5, -0.02, 0.5, 0.5, 0.5]  # r1 = 0 (isotropic), > 1 (impossible), ..., < 0
    b1 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.nan]
    s = spectrum_from_moments(f, E, a1, b1, n_directions=36)
    np.testing.assert_allclose(s.frequency, [0.05, 0.1, 0.15, 0.2, 0.25])  # NaN rows dropped
    np.testing.assert_allclose(s.frequency_spectrum(), [1.0, 1.0, 0.0, 1.0, 0.0])  # bad energy -> 0
    A1, B1, _, _ = moments_of(s)
    np.testing.assert_allclose(s.density[0], s.density[0, 0])  # isotropic
    assert _spread(A1[0], B1[0]) == pytest.approx(MAX_SPREAD_DEG, abs=1e-6)
    assert _spread(A1[1], B1[1]) == pytest.approx(5.0, rel=1e-4)  # clipped at half the 10 deg step
    assert np.all(np.isfinite(s.density)) and np.all(s.density >= 0)
    with pytest.raises(ValueError):
        spectrum_from_moments([np.nan], [1.0], [0.0], [0.0])
    with pytest.raises(ValueError):
        spectrum_from_moments([0.1, 0.2], [1.0], [0.0], [0.0])


def _scenario_spectrum():
    return DirectionalSpectrum.from_frequency_spectrum(F, jonswap(F, 2.0, 9.0), 250.0, 30.0, 18)


def test_predictor_matches_the_spectrum_it_was_given_and_caches():
    sea = _scenario_spectrum()
    head = ADCPHead(4, 20.0, 'down', np.arange(2.0, 32.0))
    bp = BiasPredictor(n_directions=36)
    state = PlatformState(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=60.0)
    assert bp.predict(head, state) is None  # no spectrum yet
    a1, b1, a2, b2 = fourier_coefficients(sea)
    bp.set_spectrum(F, sea.frequency_spectrum(), a1, b1, a2, b2)
    got = bp.predict(head, state)   # its cost: bench/correction_accuracy.py
    ref = predict(sea.to_wavefield(rng=0), Platform(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=60.0),
                  head, attitude_corrected=True)
    peak = np.abs(ref.total).max()
    assert peak > 0.02
    for part in ('motion', 'sweep', 'rotation', 'total'):
        np.testing.assert_allclose(getattr(got, part), getattr(ref, part), atol=0.02 * peak)
    np.testing.assert_allclose(got.platform_stokes, ref.platform_stokes, rtol=0.02)
    assert got.attitude_corrected
    # cached: same bucket of depth (0.5 m) and heading (5 deg)
    n = bp.n_predictions
    assert bp.predict(head, PlatformState(0.45, 'hydrostatic', 0.8, 61.9)) is got
    assert bp.n_predictions == n
    assert bp.predict(head, PlatformState(0.3, 'hydrostatic', 0.8, 63.0)) is not got  # next heading bucket
    assert bp.predict(head, PlatformState(0.3, 'inertial', 0.8, 60.0)) is not got
    assert bp.predict(head, PlatformState(0.3, -0.5, 0.8, 60.0)) is not got
    assert bp.n_predictions == n + 3
    # a new spectrum is a new identity
    bp.set_spectrum(F, 0.5 * sea.frequency_spectrum(), a1, b1, a2, b2)
    half = bp.predict(head, state)
    np.testing.assert_allclose(half.total, 0.5 * got.total, rtol=1e-9, atol=1e-12)


def test_predictor_keeps_the_stokes_drift_of_a_fine_narrow_swell():
    """On the spectrum estimator's grid (1/240 Hz to 0.5 Hz) a narrow 14-s swell spreads its
    variance over thousands of components; the high frequencies each hold a tiny variance and
    much of the Stokes drift. The predictor drops only what carries <= 1e-4 of the Stokes drift
    (`WaveField.strongest`), so it matches the kernels on every component to 0.1%; a cut at
    1e-5 of the variance (before 2026-12-20) predicted the bias 5-6% low."""
    f = np.arange(10, 121) / 240.0
    sea = DirectionalSpectrum.from_frequency_spectrum(f, jonswap(f, 4.0, 14.0), 280.0, 20.0, 36)
    a1, b1, a2, b2 = moments_of(sea)
    head = ADCPHead(4, 20.0, 'down', np.arange(2.0, 42.0))
    platform = Platform(depth=0.3, tilt='hydrostatic', heading=150.0)
    bp = BiasPredictor(n_directions=36)
    bp.set_spectrum(f, sea.frequency_spectrum(), a1, b1, a2, b2)
    got = bp.predict(head, PlatformState(depth=0.3, tilt='hydrostatic', heading=150.0))
    rebuilt = spectrum_from_moments(f, sea.frequency_spectrum(), a1, b1, a2, b2, 36)
    every = rebuilt.to_wavefield(rng=0)
    ref = predict(every, platform, head, attitude_corrected=True)
    peak = np.abs(ref.total).max()
    assert peak > 0.03
    np.testing.assert_allclose(got.total, ref.total, atol=1e-3 * peak)
    np.testing.assert_allclose(got.platform_stokes, ref.platform_stokes, rtol=1e-3)
    kept = every.strongest(1e-4)
    assert len(kept) < 0.5 * len(every)  # it still saves most of the components
    dropped = every.surface_stokes_drift.sum() - kept.surface_stokes_drift.sum()
    assert 0 <= dropped <= 1e-4 * every.surface_stokes_drift.sum()
    # the variance cut it replaces: the Stokes drift, and with it the bias, comes out low
    cut = rebuilt.to_wavefield(rng=0, min_variance=1e-5 * sea.variance_per_cell().sum())
    low = predict(cut, platform, head, attitude_corrected=True)
    assert np.sum(low.total * ref.total) / np.sum(ref.total ** 2) < 0.97


def test_strongest_rejects_a_bad_fraction():
    from wavebias_ros.wave_kinematics import WaveField
    wf = WaveField([1.0, 0.1], [0.6, 1.5])
    for bad in (-0.1, 1.0, float('nan')):
        with pytest.raises(ValueError, match='drop_fraction'):
            wf.strongest(bad)
    assert wf.strongest(0.0) is wf


def test_predictor_nowait_computes_in_the_background_and_matches_inline():
    from concurrent.futures import ThreadPoolExecutor
    sea = _scenario_spectrum()
    head = ADCPHead(4, 20.0, 'down', np.arange(2.0, 32.0))
    a1, b1, a2, b2 = fourier_coefficients(sea)
    state = PlatformState(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=60.0)
    inline = BiasPredictor()
    inline.set_spectrum(F, sea.frequency_spectrum(), a1, b1, a2, b2)
    ref = inline.predict(head, state)
    bp = BiasPredictor()
    with ThreadPoolExecutor(1) as pool:
        assert bp.predict_nowait(head, state, pool) == (None, False)  # no spectrum
        bp.set_spectrum(F, sea.frequency_spectrum(), a1, b1, a2, b2)
        got, fresh = bp.predict_nowait(head, state, pool)
        assert fresh  # the head's first prediction: nothing to stand in, so it was waited for
        np.testing.assert_allclose(got.total, ref.total)
        # the next heading bucket: the previous prediction stands in while the new one runs
        other = PlatformState(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=90.0)
        stand_in, fresh = bp.predict_nowait(head, other, pool)
        assert stand_in is got and not fresh


def test_predictor_drops_components_a_fast_platform_rides():
    f = np.linspace(0.3, 1.2, 30)  # c_ph from 5.2 m/s down to 1.3 m/s
    E = jonswap(f, 0.5, 3.0)
    bp = BiasPredictor(n_directions=24)
    bp.set_spectrum(f, E, np.full(f.size, -0.9), np.zeros(f.size))  # waves from the South
    head = ADCPHead(4, 20.0, 'down', np.arange(2.0, 10.0))
    got = bp.predict(head, PlatformState(depth=2.0, tilt='inertial', propulsion=2.0, heading=0.0))
    assert got is not None and np.all(np.isfinite(got.total))
    assert 0.0 < bp.dropped_variance_fraction < 0.5


def test_predictor_finite_depth_and_stokes():
    sea = _scenario_spectrum()
    a1, b1, a2, b2 = fourier_coefficients(sea)
    bp = BiasPredictor()
    assert bp.stokes_drift([0.0]) is None
    bp.set_spectrum(F, sea.frequency_spectrum(), a1, b1, a2, b2)
    head = ADCPHead(4, 20.0, 'up', np.arange(1.0, 8.0))
    deep = bp.predict(head, PlatformState(10.0, 'inertial', 0.0, 135.0))
    shallow = bp.predict(head, PlatformState(10.0, 'inertial', 0.0, 135.0, water_depth=15.0))
    assert not np.allclose(deep.total, shallow.total)
    np.testing.assert_allclose(bp.stokes_drift(np.array([0.0])), sea.stokes_drift(np.array([0.0])), rtol=1e-9)


def test_a_subsurface_platform_needs_the_spectral_tail_its_heave_cannot_measure():
    """A float at 20 m resolves the waves only where their heave reaches it (Fs >= 0.1: below
    0.17 Hz under the float_up sea); the prediction from that band alone misses the shorter
    waves that its near-surface cells feel. With the f^-5 tail (`spectra.extend_tail`, what the
    correction node's `spectrum_tail` does) it comes back to the full sea's, measured against
    the kernels on the wave field itself (`bias_kernels.predict`)."""
    from wavebias_ros.bias_kernels import predict
    from wavebias_ros.dispersion import wavenumber
    from wavebias_ros.scenarios import SCENARIOS
    from wavebias_ros.wave_kinematics import depth_profiles

    sc = SCENARIOS['float_up']
    head, plat = sc.heads[0].head, sc.platform
    true = predict(sc.sea.wavefield(np.random.default_rng(0)), plat, head, attitude_corrected=True).total[:, :2]
    ds = sc.sea.spectrum()
    f, th, dth = ds.frequency, np.deg2rad(ds.direction), ds.direction_step
    S = ds.density.sum(1) * dth
    mom = [(ds.density * fn(n * th)).sum(1) * dth / S for n, fn in ((1, np.cos), (1, np.sin), (2, np.cos), (2, np.sin))]
    _, fs, _ = depth_profiles(wavenumber(2 * np.pi * f, None), plat.z0, None)
    band = fs >= 0.1                                   # what the spectrum node resolves at 20 m
    assert 0.15 < f[band].max() < 0.18
    nan = lambda x: np.where(band, x, np.nan)          # noqa: E731
    state = PlatformState(depth=plat.depth, tilt=plat.tilt, heading=plat.heading)

    def error(tail):
        p = BiasPredictor()
        p.set_spectrum(f, nan(S), *(nan(m) for m in mom), tail_to_hz=0.5 if tail else None)
        got = p.predict(head, state).total[:, :2]
        return np.sqrt(np.mean(np.sum((got - true) ** 2, 1)) / np.mean(np.sum(true ** 2, 1)))

    assert error(tail=False) > 0.08                    # the band alone: ~10% low
    assert error(tail=True) < 0.03                     # with the tail: ~2%


def test_the_spectrum_chain_predicts_the_sea_a_record_holds_exactly():
    """The prediction error (d) of a record has two shares (bench/record_prediction.py): the
    record's own (a finite record does not hold its sea's spectrum exactly: components closer
    than the inverse of the record beat) and the estimation's. This is the premise of that
    split: on a sea the record does hold exactly -- every component periodic in the Welch
    segment, three segment bins apart, a veering direction --, the platform's true motion through
    the spectrum estimator (`estimate_spectrum`, the node's band) and the predictor
    (`BiasPredictor`, as the correction node feeds it) gives the kernels' bias on the
    components themselves, to the 0.3% of the cos-2s minimum spread the predictor gives a
    single direction per frequency."""
    from wavebias_ros.semi_analytical_model import platform_kinematics
    from wavebias_ros.wave_kinematics import WaveField
    from wavebias_ros.wave_spectrum import attitude_tilt, estimate_spectrum

    seg = 240.0
    f = np.arange(20, 100, 3) / seg
    a = np.sqrt(2 * jonswap(f, 2.0, 9.0) * 3 / seg)
    direction = 240.0 + 30.0 * (f - f[0]) / (f[-1] - f[0])
    wf = WaveField(a, 2 * np.pi * f, direction, np.random.default_rng(3).uniform(0, 2 * np.pi, f.size), None)
    plat = Platform(0.3, 'hydrostatic', heading=60.0)
    head = ADCPHead(4, 20.0, 'down', np.arange(2.0, 52.0, 1.0))
    t = np.arange(0.0, 1200.0, 0.5)
    kin = platform_kinematics(wf, plat, t)
    est = estimate_spectrum(t, kin.displacement, tilt=attitude_tilt(kin.attitude), window_s=1200.0, platform_depth=0.3, segment_s=seg)
    assert est.hs == pytest.approx(4 * np.sqrt(np.sum(a ** 2 / 2)), rel=1e-4)
    band = (est.frequency >= 0.04) & (est.frequency <= 0.5)
    cut = lambda x: np.where(est.valid, x, np.nan)[band]  # noqa: E731
    bp = BiasPredictor()
    bp.set_spectrum(est.frequency[band], cut(est.energy), cut(est.a1), cut(est.b1), tail_to_hz=0.5)
    want = predict(wf, plat, head, attitude_corrected=True).total[:, :2]
    for tilt_law in ('hydrostatic', est.gamma):  # the true law and the estimated gamma
        got = bp.predict(head, PlatformState(depth=0.3, tilt=tilt_law, heading=60.0)).total[:, :2]
        rel = np.sqrt(np.mean(np.sum((got - want) ** 2, 1)) / np.mean(np.sum(want ** 2, 1)))
        assert rel < 0.006
