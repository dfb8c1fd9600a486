"""The sea-state adaptive real-time heave (wavebias_ros.adaptive_heave, WaveAHRS adaptive_heave).

The figures are printed (pytest -s) and bounded above what they are, so that a regression
shows; the full table is bench/ahrs_accuracy.py's (docs/ahrs.md).
"""
import dataclasses

import numpy as np
import pytest
from scipy import signal

from wavebias_ros.adaptive_heave import AdaptiveHeave
from wavebias_ros.scenarios import SCENARIOS, Sea, simulate_scenario
from wavebias_ros.spectra import jonswap
from wavebias_ros.wave_ahrs import MotionFilter, WaveAHRS, run_batch


def _bank(fs, noise=1e-3, **kw):
    return AdaptiveHeave(fs, lambda fs_, T, kind: MotionFilter.design(fs_, T, 3, kind, 'compensated'),
                         lambda f, T: MotionFilter.response(f, T, 3, fs, 'compensated'), 70.0, noise, **kw)


def test_noise_gram_is_the_impulse_responses():
    fs = 10.0
    bank = _bank(fs)
    K = bank.K
    x = np.zeros(int(fs * 40 * 150))
    x[0] = 1.0
    h = np.array([signal.sosfilt(s, x) for s in bank._sos[:K]])
    assert np.allclose(bank._G['disp'], fs * h @ h.T, rtol=1e-6)
    assert bank.periods[bank.k_fixed] == 70.0


def test_weights_beat_the_fixed_filter_on_every_sea():
    """Given the true spectrum, the weighted bank's predicted error is below the fixed filter's,
    the more so the longer the waves; a sea at the fixed filter's sweet spot changes little."""
    bank = _bank(100.0, noise=9.81e-4)
    f = np.arange(1, 512) / 256.0
    out = {}
    for hs, tp in ((0.5, 4.0), (2.0, 9.0), (4.0, 14.0)):
        S = np.where(f >= 0.05, jonswap(f, hs, tp), 0.0)
        S *= (hs / 4) ** 2 / (S.sum() * (f[1] - f[0]))
        w, err, err0 = bank.solve_weights(f, S)
        out[tp] = (err, err0)
        assert err < err0
    print('\npredicted heave error, bank / fixed (cm): ' + ', '.join(
        f'Tp {tp:g} s: {100 * e:.2f} / {100 * e0:.2f}' for tp, (e, e0) in out.items()))
    assert out[14.0][0] < 0.4 * out[14.0][1]
    assert out[14.0][0] < 0.05  # 5 cm on a 1 m heave


def _sea_case(name, sea=None, seed=7):
    sc = SCENARIOS[name]
    sc = dataclasses.replace(sc, sea=sea or sc.sea,
                             sensors=dataclasses.replace(sc.sensors, adcp_rate=0.01, imu_rate=25.0, mag_rate=5.0,
                                                         truth_rate=25.0))
    return simulate_scenario(sc, 1500.0, seed=seed)


@pytest.fixture(scope='module')
def long_sea():
    """A 4 m, 13 s sea on the asv_down platform, 1500 s at 25 Hz (the fixed filter errs by 13%)."""
    return _sea_case('asv_down', Sea(hs=4.0, tp=13.0, direction=280.0, spread=25.0, f_min=0.05))


@pytest.fixture(scope='module')
def float_sea():
    """float_up as it is: a Lagrangian float at 20 m in a 2.5 m, 10 s sea, 1500 s at 25 Hz."""
    return _sea_case('float_up', seed=8)


@pytest.mark.parametrize('case', ['long_sea', 'float_sea'])
def test_adaptive_heave_meets_the_real_time_target(case, request):
    """The issue's real-time heave target, max(5 cm, 5%), on two cases once the weights are set;
    the fixed filter misses it on the first."""
    d = request.getfixturevalue(case)
    imu, mag, tr = d.imu, d.mag, d.truth
    args = (imu['time'], imu['angular_velocity'], imu['linear_acceleration'], mag['time'], mag['field'])
    fixed = run_batch(*args, adaptive_heave=False, accel_noise_density=9.81e-4)
    adaptive = run_batch(*args, accel_noise_density=9.81e-4)
    i = adaptive.index
    z = tr['displacement'][i, 2]
    early = adaptive.time < 600.0
    # the motion is untouched; until the first solve the heave is the fixed filter's, exactly
    assert np.array_equal(adaptive.displacement, fixed.displacement)
    assert np.array_equal(adaptive.heave[early], fixed.displacement[early, 2])
    assert np.array_equal(fixed.heave, fixed.displacement[:, 2])
    late = adaptive.time >= 900.0
    e_fixed = np.sqrt(np.mean((fixed.displacement[late, 2] - z[late]) ** 2))
    e_adapt = np.sqrt(np.mean((adaptive.heave[late] - z[late]) ** 2))
    # the velocity too
    w_true = np.gradient(tr['displacement'][:, 2], tr['time'])[i]
    v_fixed = np.sqrt(np.mean((fixed.velocity[late, 2] - w_true[late]) ** 2))
    v_adapt = np.sqrt(np.mean((adaptive.heave_velocity[late] - w_true[late]) ** 2))
    print(f'\n{case}: heave RMS error after the weights: fixed {100 * e_fixed:.2f} cm, adaptive {100 * e_adapt:.2f} cm '
          f'(heave std {100 * z.std():.0f} cm); vertical velocity {100 * v_fixed:.2f} / {100 * v_adapt:.2f} cm/s')
    assert e_adapt < 0.7 * e_fixed
    assert e_adapt < max(0.05, 0.05 * z.std())
    assert v_adapt < v_fixed
    if case == 'long_sea':
        assert e_fixed > max(0.05, 0.05 * z.std())


def test_predicted_error_is_the_reported_variance(long_sea):
    d = long_sea
    imu = d.imu
    ahrs = WaveAHRS(accel_noise_density=9.81e-4)
    last = None
    heave = {}
    for t, g, a in zip(imu['time'], imu['angular_velocity'], imu['linear_acceleration']):
        est = ahrs.update(t, g, a)
        if est is not None:
            last = est
            if t >= 900.0:
                heave[round(t, 6)] = est.heave
    bank = ahrs.heave_bank
    tr = d.truth
    ok = [i for i, t in enumerate(tr['time']) if round(t, 6) in heave]
    actual = np.sqrt(np.mean([(heave[round(tr['time'][i], 6)] - tr['displacement'][i, 2]) ** 2 for i in ok]))
    print(f'\nadaptive heave: predicted error {100 * bank.predicted_error:.2f} cm, actual {100 * actual:.2f} cm '
          f'(fixed filter predicted {100 * bank.fixed_predicted_error:.2f} cm)')
    assert 0.7 < bank.predicted_error / actual < 1.4
    assert bank.solves >= 5
    assert last.heave_variance == pytest.approx(bank.predicted_error ** 2)
    assert last.heave_velocity_variance == pytest.approx(bank.predicted_velocity_error ** 2)
    assert bank.predicted_error < bank.fixed_predicted_error
    # the weighted response is near 1 in the wave band and tends to 1 above it (sum w = 1)
    h = ahrs.heave_response(np.array([1 / 13.0, 1 / 8.0, 1.0]))
    assert np.all(np.abs(h - 1) < 0.05)
    assert sum(bank.weights['disp']) == pytest.approx(1.0)
    assert np.allclose(ahrs.motion_response([0.1], vertical=True),
                       MotionFilter.response([0.1], 70.0, 3, ahrs.fs))


def test_adaptive_heave_parameters():
    with pytest.raises(ValueError, match='accel_noise_density'):
        WaveAHRS(accel_noise_density=0.0)
    WaveAHRS(accel_noise_density=0.0, adaptive_heave=False)
    with pytest.raises(ValueError, match='adaptive_heave_window_s'):
        WaveAHRS(adaptive_heave_window_s=300.0)
    with pytest.raises(ValueError, match='adaptive_heave_update_s'):
        WaveAHRS(adaptive_heave_update_s=-1.0)
