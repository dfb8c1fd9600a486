"""GPS-velocity and pressure aiding of the wave motion (wavebias_ros.motion_aiding, WaveAHRS).

The figures are printed (pytest -s) and bounded above what they are, so that a regression
shows; docs/ahrs.md has them.
"""
import dataclasses
import math

import numpy as np
import pytest

from wavebias_ros.motion_aiding import MotionAiding, depth_from_pressure, pressure_filter_sos
from wavebias_ros.rotations import matrix_from_rpy
from wavebias_ros.scenarios import SCENARIOS, simulate_scenario
from wavebias_ros.wave_ahrs import MotionFilter, WaveAHRS, run_batch

FS = 50.0


def _dive(t, t0, t1, dz):
    """A smooth depth change of dz (m) between t0 and t1: zero velocity and acceleration at both ends."""
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return dz * (x - np.sin(2 * np.pi * x) / (2 * np.pi))


def _heave_through(acc, t, depth=None, crossover=15.0, seed=0):
    """Heave of MotionFilter (35/70 s) fed the acceleration, aided by depths at 1 Hz if given."""
    rng = np.random.default_rng(seed)
    mf = MotionFilter(FS, 35.0, 70.0)
    aid = MotionAiding(FS, pressure_crossover_s=crossover)
    out = np.empty(t.size)
    for i in range(t.size):
        if depth is not None and i % int(FS) == 0:
            aid.pressure(t[i], depth[i] + rng.normal(0.0, 1e-3))  # 10 Pa
        _, _, az = aid.step(t[i], 0.0, 0.0, acc[i])
        out[i] = mf._step(0.0, 0.0, az)[2]
    return out


@pytest.fixture(scope='module')
def dive():
    """A 0.5 m sea (8-14 s) and a 20 m dive at 0.2 m/s (400-500 s) and back (800-900 s)."""
    t = np.arange(0.0, 1200.0, 1.0 / FS)
    zeta = sum(a * np.cos(2 * np.pi * t / T + ph) for a, T, ph in [(0.4, 8, 0.3), (0.3, 11, 1.2), (0.2, 14, 2.0)])
    Z = _dive(t, 400.0, 500.0, -20.0) + _dive(t, 800.0, 900.0, 20.0)
    return t, zeta, Z


def _rms(x, t):
    return float(np.sqrt(np.mean(x[t > 300.0] ** 2)))


def test_without_measurements_the_acceleration_is_unchanged():
    aid = MotionAiding(FS)
    rng = np.random.default_rng(1)
    for i, a in enumerate(rng.normal(size=(200, 3))):
        assert aid.step(i / FS, *a) == tuple(a)
    assert aid.gps_fixes == 0 and aid.pressure_samples == 0 and aid.depth is None


def test_pressure_filter_is_the_complement_of_the_highpass():
    """s^2 L / s^2 + H_p = 1 at every frequency (the discretised pair, from the same poles)."""
    from scipy import signal
    f = np.array([1e-4, 1e-3, 0.01, 0.05, 0.1, 0.5, 2.0])
    _, s2l = signal.sosfreqz(pressure_filter_sos(FS, 15.0), worN=f, fs=FS)
    s2 = (2 * FS * np.tan(np.pi * f / FS)) ** 2 * -1.0  # (bilinear s)^2 = -(2 fs tan(w / 2))^2
    hp = MotionFilter.response(f, 15.0, 3, fs=FS)
    assert np.allclose(s2l / s2 + hp, 1.0, atol=1e-6)


def test_pressure_removes_a_dive_from_the_heave(dive):
    t, zeta, Z = dive
    rng = np.random.default_rng(2)
    acc = np.gradient(np.gradient(Z + zeta, t), t) + rng.normal(0.0, 1e-3 * math.sqrt(FS), t.size)
    unaided = _rms(_heave_through(acc, t) - zeta, t)
    # a platform on its isobar: the pressure sees the dive and no waves
    aided = _rms(_heave_through(acc, t, depth=-Z) - zeta, t)
    print(f'\nheave error over a 20 m dive: unaided {100 * unaided:.1f} cm, pressure-aided {100 * aided:.1f} cm')
    assert unaided > 0.6
    assert aided < 0.07
    # without a dive the aiding changes nothing that matters
    acc0 = np.gradient(np.gradient(zeta, t), t) + rng.normal(0.0, 1e-3 * math.sqrt(FS), t.size)
    still = _heave_through(acc0, t)
    still_aided = _heave_through(acc0, t, depth=np.zeros(t.size))
    assert _rms(still_aided - still, t) < 0.003


def test_a_rigid_platform_wants_a_longer_crossover(dive):
    """A platform that does not follow its isobar (no heave, the pressure head in the depth):
    a longer crossover keeps the pressure head out."""
    t, zeta, Z = dive
    acc = np.gradient(np.gradient(Z, t), t)
    e = {T: _rms(_heave_through(acc, t, depth=-(Z - zeta), crossover=T), t) for T in (15.0, 30.0)}
    unaided = _rms(_heave_through(acc, t), t)
    print(f'\nrigid platform over the dive: unaided {100 * unaided:.1f} cm, aided 15 s {100 * e[15.0]:.1f} cm, '
          f'30 s {100 * e[30.0]:.1f} cm')
    assert e[30.0] < 0.5 * unaided and e[30.0] < e[15.0]


def test_depth_from_pressure():
    assert depth_from_pressure(101325.0 + 1025.0 * 9.81 * 12.5) == pytest.approx(12.5)
    assert depth_from_pressure(2e5, atmospheric_pa=1e5, density=1000.0, gravity=10.0) == pytest.approx(10.0)


def test_bad_input_and_parameters():
    aid = MotionAiding(FS)
    assert not aid.gps_velocity(1.0, [np.nan, 0.0, 0.0], 0.01)
    assert not aid.gps_velocity(1.0, [0.0, 0.0, 0.0], -1.0)
    assert aid.gps_rejected == 2
    assert not aid.pressure(1.0, np.inf)
    for name in ('gps_time_constant_s', 'gps_bias_time_constant_s', 'gps_timeout_s', 'pressure_crossover_s'):
        with pytest.raises(ValueError, match=name):
            MotionAiding(FS, **{name: -1.0})
    with pytest.raises(ValueError, match='gps_bias_time_constant_s'):
        MotionAiding(FS, gps_time_constant_s=50.0, gps_bias_time_constant_s=40.0)
    with pytest.raises(ValueError, match='gps_lever_arm'):
        WaveAHRS(gps_lever_arm=[0.0, 1.0])
    with pytest.raises(ValueError, match='water_density'):
        WaveAHRS(water_density=0.0)


# --- through WaveAHRS ----------------------------------------------------------------------

@pytest.fixture(scope='module')
def asv():
    """asv_down (GPS velocity at 2 Hz, 0.05 m/s), 900 s, ADCP pings thinned out."""
    sc = SCENARIOS['asv_down']
    sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, adcp_rate=0.01, imu_rate=50.0))
    return simulate_scenario(sc, 900.0, seed=3)


def _velocity_error(data, res, skip=300.0):
    tr = data.truth
    ok = tr['time'] >= skip
    i = np.searchsorted(res.time, tr['time'][ok] - 1e-9)
    assert np.allclose(res.time[i], tr['time'][ok])
    e = res.velocity[i, :2] - tr['wave_velocity'][ok, :2]
    return np.sqrt(np.mean(e ** 2, axis=0))


def test_gps_aiding_improves_the_horizontal_wave_velocity(asv):
    imu, mag, gps = asv.imu, asv.mag, asv.gps
    args = (imu['time'], imu['angular_velocity'], imu['linear_acceleration'], mag['time'], mag['field'])
    fixes = (gps['time'], gps['velocity'], gps['sigma'] ** 2)
    plain35 = _velocity_error(asv, run_batch(*args, velocity_highpass_period_s=35.0))
    plain = _velocity_error(asv, run_batch(*args))
    aided = _velocity_error(asv, run_batch(*args, gps=fixes, gps_aiding=True, velocity_highpass_period_s=150.0))
    # GPS given but aiding off: identical to plain
    off = _velocity_error(asv, run_batch(*args, gps=fixes))
    print(f'\nhorizontal wave velocity RMS error (E, N cm/s): 35 s corner {100 * plain35}, 70 s {100 * plain}, '
          f'GPS-aided 150 s {100 * aided}')
    assert np.array_equal(off, plain)
    assert np.all(plain < plain35)
    assert np.mean(aided) < 0.85 * np.mean(plain)


def test_gps_lever_arm_is_removed():
    """A still IMU rolling 10 deg at 9 s, its GPS antenna 1 m above: the antenna moves, the IMU
    does not; with the lever arm the aided velocity stays still."""
    t = np.arange(0.0, 400.0, 1.0 / FS)
    w0 = 2 * np.pi / 9.0
    roll = math.radians(10.0) * np.sin(w0 * t)
    rate = math.radians(10.0) * w0 * np.cos(w0 * t)
    gyro = np.stack([rate, 0 * t, 0 * t], axis=1)
    accel = np.stack([0 * t, 9.81 * np.sin(roll), 9.81 * np.cos(roll)], axis=1)  # R^T g
    L = np.array([0.0, 0.0, 1.0])
    gps_t = t[::10]
    v_ant = np.array([matrix_from_rpy(r, 0.0, 0.0) @ np.cross([w, 0.0, 0.0], L)
                      for r, w in zip(roll[::10], rate[::10])])
    out = {}
    for arm in ((0.0, 0.0, 0.0), tuple(L)):
        res = run_batch(t, gyro, accel, gps=(gps_t, v_ant, 1e-4), gps_aiding=True, gps_lever_arm=arm)
        ok = res.time > 200.0
        out[arm] = float(np.sqrt(np.mean(res.velocity[ok, :2] ** 2)))
    print(f'\nstill IMU, rolling antenna: velocity RMS without the lever arm {100 * out[(0.0, 0.0, 0.0)]:.2f} cm/s, '
          f'with it {100 * out[tuple(L)]:.3f} cm/s')
    assert out[(0.0, 0.0, 0.0)] > 0.01
    assert out[tuple(L)] < 0.1 * out[(0.0, 0.0, 0.0)]
