"""Delayed (zero-phase) wave motion: exactness on waves, the fixed delay, and the heave targets
of the attitude/heave issue on two simulated platforms (real time: the larger of 5 cm and 5%;
delayed: the larger of 2 cm and 2%)."""
import dataclasses

import numpy as np
import pytest

from wavebias_ros.delayed_motion import DelayedMotion, zero_phase_gain, zero_phase_motion
from wavebias_ros.scenarios import SCENARIOS, simulate_scenario
from wavebias_ros.wave_ahrs import WaveAHRS

FS = 20.0


def _wave(t, period, amplitude=1.0, phase=0.3):
    om = 2 * np.pi / period
    z = amplitude * np.cos(om * t + phase)
    return z, -om * amplitude * np.sin(om * t + phase), -om ** 2 * z


def _stream(dm, t, a):
    out, lags = [], []
    for i in range(t.size):
        dm.push(t[i], a[i])
        got = dm.pop()
        out.extend(got)
        lags.extend(t[i] - g[0] for g in got)
    to = np.array([o[0] for o in out])
    return to, np.array([o[1] for o in out]), np.array([o[2] for o in out]), np.array(lags)


@pytest.mark.parametrize('period', [4.0, 10.0, 20.0])
def test_waves_come_out_exact_and_exactly_delay_late(period):
    t = np.arange(0, 900, 1 / FS)
    z, w, az = _wave(t, period)
    a = np.stack([0.5 * az, -0.2 * az, az], axis=1) + [0.02, -0.01, 0.05]  # + accelerometer bias
    dm = DelayedMotion(FS, delay_s=180.0, block_s=30.0, output_every=4)
    to, x, v, lags = _stream(dm, t, a)
    # one output every 4th sample, each exactly delay_s after its own time, from D + B on
    np.testing.assert_allclose(lags, 180.0, atol=1e-9)
    np.testing.assert_allclose(np.diff(to), 4 / FS, atol=1e-9)
    assert to[0] == pytest.approx(210.0, abs=0.2) and to[-1] == pytest.approx(t[-1] - 180.0, abs=0.2)
    zt, wt, _ = _wave(to, period)
    gh = zero_phase_gain(1 / period, 35.0)  # the horizontal corner: a gain a little under 1
    # heave: no phase and no gain error (0.03% measured; a shorter delay lets the window's
    # tapered ends reach the outputs: 0.6% at 120 s)
    assert np.sqrt(np.mean((x[:, 2] - zt) ** 2)) < 1e-3
    assert np.sqrt(np.mean((v[:, 2] - wt) ** 2)) < 1e-3 * 2 * np.pi / period
    np.testing.assert_allclose(x[:, 0], 0.5 * gh * zt, atol=3e-3)    # horizontal: the gain H(f)
    np.testing.assert_allclose(x[:, 1], -0.2 * gh * zt, atol=3e-3)


def test_streaming_equals_the_whole_record_filter_away_from_its_ends():
    rng = np.random.default_rng(4)
    t = np.arange(0, 1200, 1 / FS)
    a = np.zeros((t.size, 3))
    for period in rng.uniform(3, 18, 12):
        a += _wave(t, period, rng.uniform(0.05, 0.4), rng.uniform(0, 6))[2][:, None] * rng.normal(size=3)
    a += rng.normal(0, 2e-3, a.shape)
    to, x, v, _ = _stream(DelayedMotion(FS, delay_s=180.0, block_s=30.0), t, a)
    xb, vb = zero_phase_motion(a, FS)
    i = np.searchsorted(t, to - 1e-9)
    mid = (to > 300) & (to < 900)
    scale = xb[i[mid]].std(axis=0)
    assert np.all(np.sqrt(np.mean((x[mid] - xb[i[mid]]) ** 2, axis=0)) < 0.01 * scale)
    assert np.all(np.sqrt(np.mean((v[mid] - vb[i[mid]]) ** 2, axis=0)) < 0.01 * vb[i[mid]].std(axis=0))


def test_lever_arm_motion_is_added_after_the_same_high_pass():
    t = np.arange(0, 600, 1 / FS)
    z, w, _ = _wave(t, 8.0, 0.3)
    zeros = np.zeros((t.size, 3))
    p = np.stack([z, 0 * z, 0 * z], 1) + [0.0, 0.0, -0.5]   # the head swings 0.3 m east, 0.5 m below
    dp = np.stack([w, 0 * w, 0 * w], 1)
    dm = DelayedMotion(FS, delay_s=100.0, block_s=20.0)
    out = []
    for k in range(t.size):
        dm.push(t[k], zeros[k], p[k], dp[k])
        out.extend(dm.pop())
    to = np.array([o[0] for o in out])
    x = np.array([o[1] for o in out])
    zt, wt, _ = _wave(to, 8.0, 0.3)
    np.testing.assert_allclose(x[:, 0], _horizontal_gain(8.0) * zt, atol=2e-3)
    np.testing.assert_allclose(x[:, 2], 0.0, atol=1e-6)  # a constant offset is not motion


def _horizontal_gain(period):
    return zero_phase_gain(1 / period, 35.0)


def test_bad_settings_are_refused():
    for kw in ({'fs': 0}, {'delay_s': 0}, {'block_s': 100.0}, {'output_every': 0}):
        args = dict(fs=10.0, delay_s=120.0, block_s=30.0) | kw
        with pytest.raises(ValueError):
            DelayedMotion(**args)
    with pytest.raises(ValueError, match='delay_s'):
        WaveAHRS(delay_s=-1.0)
    with pytest.raises(ValueError, match='delayed_block_s'):
        WaveAHRS(delay_s=40.0, delayed_block_s=30.0)


# --- the heave targets on simulated platforms --------------------------------------------------

def _heave_errors(name, duration, seed):
    sc = SCENARIOS[name]
    sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, adcp_rate=0.01))
    data = simulate_scenario(sc, duration, seed=seed)
    imu, mag = data.imu, data.mag
    ahrs = WaveAHRS(delay_s=180.0, delayed_output_every=5)
    mag_at = dict(zip(np.searchsorted(imu['time'], mag['time'] - 1e-9).tolist(), mag['field']))
    rt, dl = [], []
    for k, tk in enumerate(imu['time']):
        est = ahrs.update(tk, imu['angular_velocity'][k], imu['linear_acceleration'][k], mag_at.get(k),
                          estimate=k % 5 == 0)
        if est is not None and est is not True:
            rt.append((tk, est.displacement[2]))
        dl.extend((d[0], d[1][2]) for d in ahrs.pop_delayed())
    tt, zt = data.truth['time'], data.truth['displacement'][:, 2]
    out = {}
    for kind, series in (('real-time', np.array(rt)), ('delayed', np.array(dl))):
        keep = series[:, 0] >= 300.0  # after the levelling, the convergence and the filters' start
        truth = np.interp(series[keep, 0], tt, zt)
        rms = float(np.sqrt(np.mean((series[keep, 1] - truth) ** 2)))
        out[kind] = (rms, 100 * rms / truth.std(), int(keep.sum()))
    return out


@pytest.mark.parametrize('name,seed', [('asv_down', 3), ('float_up', 4)])
def test_heave_meets_the_real_time_and_delayed_targets(name, seed):
    err = _heave_errors(name, 900.0, seed)
    print(f'\n{name}: heave RMS error real time {100 * err["real-time"][0]:.1f} cm '
          f'({err["real-time"][1]:.1f}%), delayed {100 * err["delayed"][0]:.1f} cm ({err["delayed"][1]:.1f}%)')
    rms, pct, n = err['real-time']
    assert n > 5000 and (rms <= 0.05 or pct <= 5.0)
    rms, pct, n = err['delayed']
    assert n > 2000 and (rms <= 0.02 or pct <= 2.0)


def test_a_fast_imu_is_averaged_down_and_interpolated_back_to_its_own_stamps():
    fs = 400.0
    t = np.arange(0, 480, 1 / fs)
    z, w, az = _wave(t, 6.0)
    dm = DelayedMotion(fs, output_every=40)
    assert dm.group == 8  # 400 Hz -> 50 Hz inside
    to, x, v, lags = _stream(dm, t, np.stack([0 * az, 0 * az, az], axis=1))
    np.testing.assert_allclose(lags, 180.0, atol=1e-9)
    assert np.all(np.isin(to, t))  # stamped with samples' own times
    zt, wt, _ = _wave(to, 6.0)
    assert np.sqrt(np.mean((x[:, 2] - zt) ** 2)) < 1e-3
    assert np.sqrt(np.mean((v[:, 2] - wt) ** 2)) < 1e-3
