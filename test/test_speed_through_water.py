"""The speed through the water measured by the ADCP, its use and its check, and the encounter
mapping of a moving platform's spectrum (docs/spectrum.md, docs/correction.md)."""
import dataclasses
import math

import numpy as np
import pytest

from wavebias_ros import wave_spectrum as ws
from wavebias_ros.bias_correction import BiasPredictor, PlatformState
from wavebias_ros.bias_kernels import predict
from wavebias_ros.platform import Platform, encounter_factor
from wavebias_ros.scenarios import SCENARIOS, simulate_scenario
from wavebias_ros.speed_through_water import SpeedThroughWater
from wavebias_ros.wave_kinematics import depth_profiles

from test_correction_processor import ATTITUDE, PINGS, SPECTRUM, Correction, imu_msg, ns, ping_msg, spectrum_msg

OUT_SPEED = 'wavebias/speed_through_water'


# --- the encounter mapping, on the exact statistics of an infinitely long record -------------

def _deposit(f, fx, w):
    df = f[1] - f[0]
    pos = (fx - f[0]) / df
    lo = np.clip(np.floor(pos).astype(int), 0, f.size - 2)
    fr = np.clip(pos - lo, 0, 1)
    return np.bincount(lo, w * (1 - fr), minlength=f.size) + np.bincount(lo + 1, w * fr, minlength=f.size + 1)[:f.size]


def _encounter_statistics(wf, plat, f, fz=None):
    """What Welch's estimate of an endless record converges to: each component's heave variance
    a^2 Fz^2 / 2 at its encounter frequency, and its horizontal excursion gamma_p a Fc (eq. 62).
    ``fz``: the vertical response per component (default Fs(z0), the material surface; Fp(z0)
    for a platform on the isobar, test_wave_spectrum_vertical_path)."""
    th = np.deg2rad(wf.direction)
    k_hat = -np.stack([np.sin(th), np.cos(th)], 1)
    gp, up_k = encounter_factor(wf.omega, wf.k, k_hat, plat.propulsion_vector)
    fc, fs, _ = depth_profiles(wf.k, plat.z0, wf.depth)
    if fz is not None:
        fs = np.asarray(fz, float)
    fe = (wf.omega - wf.k * up_k) / (2 * np.pi)
    V = wf.amplitude ** 2 / 2
    h = gp * fc
    czz = _deposit(f, fe, V * fs ** 2)
    qn, qe = _deposit(f, fe, V * fs * h * np.cos(th)), _deposit(f, fe, V * fs * h * np.sin(th))
    cnn, cee = _deposit(f, fe, V * h ** 2 * np.cos(th) ** 2), _deposit(f, fe, V * h ** 2 * np.sin(th) ** 2)
    cen = _deposit(f, fe, V * h ** 2 * np.sin(th) * np.cos(th))
    with np.errstate(all='ignore'):
        norm = np.sqrt(czz * (cee + cnn))
        moments = dict(a1=qn / norm, b1=qe / norm, a2=(cnn - cee) / (cee + cnn), b2=2 * cen / (cee + cnn))
    return czz, {m: v[None] for m, v in moments.items()}


@pytest.mark.parametrize('heading', [60.0, 240.0, 150.0])  # the waves go to 70 deg: with, against, across
def test_encounter_remap_gives_the_sea_back(heading):
    """The asv_down sea (spread 30 deg) met at 0.8 m/s: Hs within 0.5% and the predicted bias
    within 1% of the true sea's (measured 0.1-0.3%; the single-direction mapping it replaces:
    2.7-7.9%, docs/spectrum.md). No record, no AHRS: the mapping alone."""
    sc = SCENARIOS['asv_down']
    sea = dataclasses.replace(sc.sea, n_frequencies=100, n_directions=72)
    wf = sea.wavefield(np.random.default_rng(0))
    plat = Platform(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=heading)
    head = sc.heads[0].head
    df = 1.0 / 120.0
    f = np.arange(0.0, 1.0, df)
    czz, moments = _encounter_statistics(wf, plat, f)
    out, valid = ws._encounter_remap(f, czz[None] / df, moments, (czz > 0) & (f > 0), plat.propulsion_vector,
                                     0.0, 0.5, plat.z0, None, 9.81, 0.1)
    e = np.where(valid, out['energy'][0], 0.0)
    hs = 4 * math.sqrt(np.sum(e) * df)
    assert hs == pytest.approx(4 * math.sqrt(np.sum(wf.amplitude ** 2) / 2), rel=0.005)
    bp = BiasPredictor()
    bp.set_spectrum(f[valid], e[valid], *(out[m][0][valid] for m in ('a1', 'b1', 'a2', 'b2')))
    state = PlatformState(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=heading)
    pred = bp.predict(head, state).total[:, :2]
    true = predict(wf, plat, head, attitude_corrected=True).total[:, :2]
    rms = lambda x: math.sqrt(np.mean(np.sum(x ** 2, 1)))  # noqa: E731
    assert rms(pred - true) < 0.01 * rms(true)


# --- the estimator itself -----------------------------------------------------------------------

def _shear_profile(z, z0, u_p, forward):
    """u_E(z) - u_E(z0) - u_p for the asv_down scenario's current."""
    cur = SCENARIOS['asv_down'].current
    cu, cv = cur(z)
    cu0, cv0 = cur(np.array([z0]))
    return np.stack([cu - cu0[0], cv - cv0[0]], 1) - u_p * np.asarray(forward)[None]


def test_reference_layer_extrapolated_to_the_platform():
    """The straight line through the first cells, at the platform's height, removes the current
    shear that a plain mean of the layer keeps (5 cm/s here)."""
    z0 = -0.3
    z = z0 - 2.0 - np.arange(30.0)
    fwd = np.array([math.sin(math.radians(60)), math.cos(math.radians(60))])
    line, plain = SpeedThroughWater(100.0, n_cells=4), SpeedThroughWater(100.0, n_cells=1)
    for k in range(100):
        v = _shear_profile(z, z0, 0.8, fwd)
        for e in (line, plain):
            e.add(float(k), z, v, np.ones(z.size, bool), fwd, z0)
    assert line.speed() == pytest.approx(0.8, abs=0.01)
    assert abs(plain.speed() - 0.8) > 0.02
    assert SpeedThroughWater(100.0).estimate() is None
    with pytest.raises(ValueError):
        SpeedThroughWater(0.0)


def _run(platform, configured, duration=420.0):
    sc = SCENARIOS['asv_down']
    sc = dataclasses.replace(sc, platform=platform, heads=[dataclasses.replace(
        sc.heads[0], head=dataclasses.replace(sc.heads[0].head, ranges=2.0 + np.arange(10.0)))],
        sensors=dataclasses.replace(sc.sensors, imu_rate=20.0, mag_rate=2.0, truth_rate=5.0))
    sd = simulate_scenario(sc, duration, seed=3)
    tr = sd.truth
    msgs = [(0.0, SPECTRUM, spectrum_msg(0.0, tr['spectrum']))]
    msgs += [(p['time'], PINGS, ping_msg(p['time'], p['offsets'], p['velocity'], p['correlation']))
             for p in sd.pings]
    msgs += [(t, ATTITUDE, imu_msg(t, R)) for t, R in zip(tr['time'], tr['attitude'])]
    msgs.sort(key=lambda m: m[0])
    proc = Correction({'platform_depth_m': 0.3, 'propulsion_mps': configured, 'gamma': 'hydrostatic',
                       'speed_window_s': 300.0, 'average_s': 0.0})
    speeds = []
    for t, topic, m in msgs:
        for tp, mm in proc.handle(topic, m, ns(t)):
            if tp == OUT_SPEED:
                speeds.append((mm.twist.twist.linear.x, math.sqrt(mm.twist.covariance[0])))
    for tp, mm in proc.flush():
        if tp == OUT_SPEED:
            speeds.append((mm.twist.twist.linear.x, math.sqrt(mm.twist.covariance[0])))
    return proc, np.array(speeds)


@pytest.fixture(scope='module')
def drifting():
    return _run(Platform(depth=0.3, tilt='hydrostatic', heading=60.0), configured=0.8)


@pytest.fixture(scope='module')
def propelled():
    return _run(Platform(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=60.0), configured=0.0)


def test_speed_of_a_propelled_vehicle(propelled):
    """7 min at 0.8 m/s, configured 0: the ADCP's reference layer gives 0.8 m/s."""
    proc, speeds = propelled
    assert speeds.size and speeds[-1, 0] == pytest.approx(0.8, abs=0.04)
    assert speeds[-1, 1] < 0.03
    status = proc.extra_status()
    assert status['propulsion_check'] == 'disagrees' and status['propulsion_source'] == 'measured'


def test_speed_of_a_drifting_vehicle_and_the_disagreement_flag(drifting):
    """A drifting vehicle configured with asv_down.yaml's 0.8 m/s: measured ~0, used, and flagged."""
    proc, speeds = drifting
    assert speeds.size and abs(speeds[-1, 0]) < 0.04
    status = proc.extra_status()
    assert status['propulsion_check'] == 'disagrees'
    assert status['propulsion_source'] == 'measured'
    assert abs(float(status['speed_through_water_mps'])) < 0.04
    assert any('disagrees with the measured speed' in w for w in proc.warnings)
    from diagnostic_msgs.msg import DiagnosticStatus
    proc.counts['flagged'] = 0
    assert proc.health() == (DiagnosticStatus.WARN,
                             'propulsion_mps disagrees with the measured speed through the water')


def test_configured_source_keeps_the_parameter():
    proc = Correction({'propulsion_mps': 0.8, 'propulsion_source': 'configured'})
    proc._speed_estimate = {'speed': 0.0, 'std': 0.01, 'across': 0.0, 'pings': 100}
    assert proc._propulsion_at(ns(0.0)) == 0.8
    assert proc.propulsion_check() == 'disagrees'
    proc.params['propulsion_source'] = 'measured'
    assert proc._propulsion_at(ns(0.0)) == 0.0


def test_spectrum_node_takes_the_measured_speed():
    """The spectrum node's encounter speed: the correction node's measurement while it is younger
    than the window, else propulsion_mps; 'configured' always the parameter."""
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from wavebias_ros.ros.nodes.spectrum_processor import SpectrumProcessor
    from wavebias_ros.ros.wire.messages import ns_to_stamp
    proc = SpectrumProcessor({'propulsion_mps': 0.8, 'asynchronous': False, 'window_s': 600.0})
    assert proc._speed_at(ns(0.0)) == 0.8 and proc.speed_used[1] == 'parameter'
    msg = TwistWithCovarianceStamped()
    msg.header.stamp = ns_to_stamp(ns(100.0))
    msg.twist.twist.linear.x = 0.02
    assert proc.handle(OUT_SPEED, msg, ns(100.0)) == []
    assert proc._speed_at(ns(140.0)) == 0.8  # not yet: a minute's lag
    assert proc._speed_at(ns(200.0)) == pytest.approx(0.02) and proc.speed_used[1] == 'measured'
    assert proc._speed_at(ns(800.0)) == 0.8  # older than the window
    proc.params['propulsion_source'] = 'configured'
    assert proc._speed_at(ns(200.0)) == 0.8
