"""AhrsProcessor and SpectrumProcessor fed messages directly (no DDS): outputs, stamps, counts,
flags on bad input, parameters, the asynchronous estimate, and the AHRS -> spectrum chain on a
simulated surface vehicle."""
import copy
import dataclasses
import math
import time

import numpy as np
import pytest

from wavebias_ros.evaluation import attitude_scores, heave_scores
from wavebias_ros.ros.nodes.ahrs_processor import AhrsProcessor
from wavebias_ros.ros.wire.messages import stamp_to_ns
from wavebias_ros.ros.wire.pointcloud import read_cloud
from wavebias_ros.ros.nodes.processor import ParameterError
from wavebias_ros.ros.nodes.spectrum_processor import SpectrumProcessor
from wavebias_ros.scenarios import SCENARIOS, simulate_scenario

SEA_STATE_KEYS = {'hs_m', 'tp_s', 'peak_direction_deg', 'mean_direction_deg', 'spread_deg',
                  'stokes_surface_east_mps', 'stokes_surface_north_mps', 'gamma', 'window_s', 'quality'}
SPECTRUM_FIELDS = ['frequency', 'energy', 'a1', 'b1', 'a2', 'b2', 'direction', 'spread', 'check',
                   'energy_std', 'a1_std', 'b1_std', 'a2_std', 'b2_std']
SPECTRUM_OUTPUTS = ['wavebias/spectrum', 'wavebias/spectrum/directional', 'wavebias/tilt_response',
                    'wavebias/sea_state']
DURATION = 520.0


@pytest.fixture(scope='module')
def stream():
    """(topic, msg, stamp_ns) of the IMU, magnetometer and truth topics of a short asv_down run."""
    from wavebias_ros.ros.bag.scenario import scenario_messages
    sc = SCENARIOS['asv_down']
    sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, adcp_rate=0.01))
    data = simulate_scenario(sc, DURATION, seed=5)
    keep = ('imu/data_raw', 'imu/mag', 'truth/motion', 'truth/attitude')
    return data, [m for m in scenario_messages(data) if m[0] in keep]


def _run(proc, messages, topics=None):
    out = []
    for topic, msg, ns in messages:
        if topics is None or topic in topics:
            out.extend((topic, ns, o) for o in proc.handle(topic, msg, ns))
    return out


def _kv(arr):
    return {kv.key: kv.value for kv in arr.status[0].values}


# --- the AHRS node -----------------------------------------------------------------------------

def test_ahrs_outputs_stamps_and_counts(stream):
    data, msgs = stream
    first = [m for m in msgs if m[0] in ('imu/data_raw', 'imu/mag') and m[2] < msgs[0][2] + 40e9]
    proc = AhrsProcessor({'publish_decimation': 5, 'motion_before_settled': True})
    out = _run(proc, first)
    # by default the motion waits for the filters to settle (the start-up transient)
    default = _run(AhrsProcessor({'publish_decimation': 5}), first)
    assert not [o for _, _, (ot, o) in default if ot == 'wavebias/motion']
    assert len([o for _, _, (ot, o) in default if ot == 'wavebias/attitude']) == \
        len([o for _, _, (ot, o) in out if ot == 'wavebias/attitude'])
    imu_ns = [ns for topic, _, ns in first if topic == 'imu/data_raw']
    t0 = imu_ns[0]
    after = [ns for ns in imu_ns if ns - t0 >= 10e9]  # outputs start after the 10 s levelling
    expected = after[::5]
    att = [(ns, o) for topic, ns, (ot, o) in out if ot == 'wavebias/attitude']
    mot = [(ns, o) for topic, ns, (ot, o) in out if ot == 'wavebias/motion']
    assert [stamp_to_ns(o.header.stamp) for _, o in att] == expected
    assert [stamp_to_ns(o.header.stamp) for _, o in mot] == expected
    assert all(ns == stamp_to_ns(o.header.stamp) for ns, o in att)
    a, m = att[-1][1], mot[-1][1]
    assert type(a).__name__ == 'Imu' and type(m).__name__ == 'Odometry'
    assert a.header.frame_id == 'enu' and m.header.frame_id == 'enu' and m.child_frame_id == 'base_link'
    q = np.array([a.orientation.w, a.orientation.x, a.orientation.y, a.orientation.z])
    assert np.linalg.norm(q) == pytest.approx(1.0)
    cov = np.array(a.orientation_covariance).reshape(3, 3)
    assert np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)
    pc = np.array(m.pose.covariance).reshape(6, 6)
    assert np.all(np.diag(pc) > 0)
    assert proc.counts['flagged'] == 0 and proc.counts['dropped'] == 0
    st = {kv.key: kv.value for kv in proc.status(0).values}
    assert st['initialized'] == 'True' and st['magnetometer'] == 'True'
    # deterministic: the same messages give the same outputs
    again = _run(AhrsProcessor({'publish_decimation': 5}), first)
    assert [o.orientation.x for _, _, (ot, o) in again if ot == 'wavebias/attitude'] == \
        [o.orientation.x for _, o in att]


def test_ahrs_flags_bad_input_and_carries_on(stream):
    data, msgs = stream
    imu = [m for m in msgs if m[0] in ('imu/data_raw', 'imu/mag') and m[2] < msgs[0][2] + 30e9]
    bad = list(imu)
    i_imu = [i for i, m in enumerate(bad) if m[0] == 'imu/data_raw']
    i_mag = [i for i, m in enumerate(bad) if m[0] == 'imu/mag']
    # a NaN IMU sample, a repeated stamp, a stamp going backwards, a NaN magnetometer sample
    k = i_imu[800]
    nan_msg = copy.deepcopy(bad[k][1])
    nan_msg.angular_velocity.x = float('nan')
    bad[k] = ('imu/data_raw', nan_msg, bad[k][2])
    rep = bad[i_imu[900]]
    back = copy.deepcopy(bad[i_imu[950]][1])
    back.header.stamp = bad[i_imu[940]][1].header.stamp
    nan_mag = copy.deepcopy(bad[i_mag[100]][1])
    nan_mag.magnetic_field.z = float('nan')
    bad.insert(i_imu[900] + 1, rep)
    bad.insert(i_imu[950] + 2, ('imu/data_raw', back, bad[i_imu[950] + 1][2]))
    bad.insert(i_mag[100], ('imu/mag', nan_mag, bad[i_mag[100]][2]))
    proc = AhrsProcessor({})
    out = _run(proc, bad)
    assert proc.counts['flagged'] == 4 and proc.counts['dropped'] == 0
    stamps = [stamp_to_ns(o.header.stamp) for _, _, (ot, o) in out if ot == 'wavebias/attitude']
    assert len(stamps) == len(set(stamps)) and stamps == sorted(stamps)
    assert stamp_to_ns(nan_msg.header.stamp) not in stamps
    assert all(np.isfinite(o.orientation.x) for _, _, (ot, o) in out if ot == 'wavebias/attitude')
    assert len(proc.warnings) >= 3
    # a gap longer than max_gap_s: flagged, re-initialised, silent for the levelling window
    t_gap = stamp_to_ns(imu[i_imu[-1]][1].header.stamp)
    later = [m for m in msgs if m[0] == 'imu/data_raw' and t_gap + 3e9 <= m[2] < t_gap + 20e9]
    out2 = _run(proc, later)
    assert proc.counts['flagged'] == 5 and proc.restarts == 1
    first_out = min(stamp_to_ns(o.header.stamp) for _, _, (_, o) in out2)
    assert first_out - later[0][2] >= 10e9 - 1e6
    assert proc.status(0).level != b'\x00'  # WARN after flagged input



def test_ahrs_delayed_motion_is_published_delay_s_after_its_stamp(stream):
    data, msgs = stream
    proc = AhrsProcessor({'publish_decimation': 5})  # delay_s 180, delayed_block_s 30 (defaults)
    out = _run(proc, msgs, topics=('imu/data_raw', 'imu/mag'))
    dl = [(ns, o) for _, ns, (ot, o) in out if ot == 'wavebias/motion_delayed']
    rt = {stamp_to_ns(o.header.stamp): o for _, ns, (ot, o) in out if ot == 'wavebias/motion'}
    assert len(dl) > 1000
    lag = np.array([ns - stamp_to_ns(o.header.stamp) for ns, o in dl])
    assert np.all(np.abs(lag - 180e9) <= 1e6)  # released with the IMU sample 180 s later
    stamps = np.array([stamp_to_ns(o.header.stamp) for _, o in dl])
    assert np.all(np.diff(stamps) > 0) and np.median(np.diff(stamps)) == pytest.approx(0.1e9, rel=0.01)
    o = dl[-1][1]
    assert o.header.frame_id == 'enu' and o.child_frame_id == 'base_link'
    pc = np.array(o.pose.covariance).reshape(6, 6)
    assert np.all(np.diag(pc)[:3] > 0) and np.all(np.diag(pc)[3:] == -1.0)
    # against the truth: the delayed heave beats the real-time one
    truth = {stamp_to_ns(m.header.stamp): m.pose.pose.position.z for t, m, _ in msgs if t == 'truth/motion'}
    tt = np.array(sorted(truth))
    zt = np.array([truth[k] for k in tt])
    zd = np.array([o.pose.pose.position.z for _, o in dl])
    err_d = zd - np.interp(stamps, tt, zt)
    common = [k for k in stamps if k in rt]
    err_rt = np.array([rt[k].pose.pose.position.z for k in common]) - np.interp(common, tt, zt)
    assert np.sqrt(np.mean(err_d ** 2)) < 0.02 and np.sqrt(np.mean(err_d ** 2)) < np.sqrt(np.mean(err_rt ** 2))
    off = _run(AhrsProcessor({'publish_decimation': 5, 'delay_s': 0.0}), msgs[:20000], topics=('imu/data_raw',))
    assert not any(ot == 'wavebias/motion_delayed' for _, _, (ot, _) in off)

def test_ahrs_parameters_are_checked():
    for bad in ({'lever_arm': [0.0, 1.0]}, {'publish_decimation': 0}, {'highpass_design': 'elliptic'},
                {'tilt_time_constant_s': -5.0}, {'mounting_rpy_deg': [0, 0, float('nan')]}, {'nope': 1},
                {'delay_s': -1.0}, {'delay_s': 40.0, 'delayed_block_s': 30.0}):
        with pytest.raises(ParameterError, match=sorted(bad)[-1]):
            AhrsProcessor(bad)
    p = AhrsProcessor({'lever_arm': [0, 0, -0.5], 'declination_deg': 3})  # ints are fine
    assert p.params['declination_deg'] == 3.0
    assert set(AhrsProcessor.OUTPUTS) == {'wavebias/attitude', 'wavebias/motion', 'wavebias/motion_delayed',
                                          'wavebias/heave'}
    for bad in ({'adaptive_heave_window_s': 100.0}, {'accel_noise_density': 0.0}):
        with pytest.raises(ParameterError, match=sorted(bad)[-1]):
            AhrsProcessor(bad)


# --- the spectrum node -------------------------------------------------------------------------

def _truth_motion(msgs):
    return [m for m in msgs if m[0] == 'truth/motion']


def test_spectrum_outputs_from_truth_motion(stream):
    data, msgs = stream
    motion = [('wavebias/motion', m, ns) for _, m, ns in _truth_motion(msgs)]
    proc = SpectrumProcessor({'window_s': 300.0, 'update_s': 60.0, 'asynchronous': False,
                              'motion_highpass_period_s': 0.0, 'gamma': '-0.5'})
    out = _run(proc, motion)
    clouds = [(ns, o) for _, ns, (ot, o) in out if ot == 'wavebias/spectrum']
    states = [(ns, o) for _, ns, (ot, o) in out if ot == 'wavebias/sea_state']
    t0 = motion[0][2]
    span = (motion[-1][2] - t0) * 1e-9
    assert len(clouds) == len(states) == 1 + int((span - 300.0) // 60.0)
    assert (clouds[0][0] - t0) * 1e-9 == pytest.approx(300.0, abs=0.11)  # as soon as the window is full
    for ns, c in clouds:
        assert stamp_to_ns(c.header.stamp) == ns
    c = clouds[-1][1]
    assert c.height == 1 and c.header.frame_id == 'enu'
    assert [f.name for f in c.fields] == SPECTRUM_FIELDS
    assert all(f.datatype == 7 for f in c.fields)  # float32
    cols = read_cloud(c, required=SPECTRUM_FIELDS)
    f = cols['frequency'].ravel()
    assert f.min() >= 0.04 - 1e-6 and f.max() <= 0.5 + 1e-6 and np.all(np.diff(f) > 0)
    kv = _kv(states[-1][1])
    assert SEA_STATE_KEYS <= set(kv)
    assert states[-1][1].status[0].name == 'wavebias: sea state'
    # the truth carries the true attitude of this hydrostatic surface vehicle: gamma is estimated.
    # At 0.8 m/s with the waves it meets them at the encounter frequency and its excursion is
    # amplified (eq. 62): read as intrinsic, gamma comes out near -gamma_p (about -1.06)
    assert kv['gamma_source'] == 'estimated' and float(kv['window_s']) == 300.0
    assert complex(kv['gamma']) == pytest.approx(-1.0, abs=0.1)
    assert float(kv['gamma_coherence']) > 0.9
    assert 0.0 <= float(kv['quality']) <= 1.0
    tilt = [o for _, ns, (ot, o) in out if ot == 'wavebias/tilt_response'][-1]
    tc = read_cloud(tilt, required=['frequency', 'gamma_real', 'gamma_imag', 'coherence'])
    assert np.allclose(tc['frequency'], f)
    peak = int(np.nanargmax(cols['energy']))
    assert tc['gamma_real'].ravel()[peak] == pytest.approx(-1.0, abs=0.1)
    assert abs(tc['gamma_imag'].ravel()[peak]) < 0.1
    d = [o for _, ns, (ot, o) in out if ot == 'wavebias/spectrum/directional'][-1]
    dc = read_cloud(d, required=['frequency', 'direction', 'density'])
    assert d.height > 1 and d.width == 72
    m0 = np.sum(dc['density']) * 5.0 * (dc['frequency'][1, 0] - dc['frequency'][0, 0])
    assert 4 * np.sqrt(m0) == pytest.approx(float(kv['hs_m']), rel=0.1)  # plus its f^-5 tail
    # without the estimate, the configured gamma
    proc2 = SpectrumProcessor({'window_s': 300.0, 'update_s': 600.0, 'asynchronous': False,
                               'motion_highpass_period_s': 0.0, 'gamma': '-0.5', 'estimate_gamma': False})
    kv2 = _kv([o for _, ns, (ot, o) in _run(proc2, motion) if ot == 'wavebias/sea_state'][-1])
    assert kv2['gamma'] == '-0.5' and kv2['gamma_source'] == 'configured' and kv2['gamma_estimated'] == 'nan'
    # the estimate matches the record
    tr = data.truth
    t_end = (states[-1][0] - t0) * 1e-9
    w = (tr['time'] > t_end - 300.0) & (tr['time'] <= t_end + 1e-6)
    assert float(kv['hs_m']) == pytest.approx(4 * tr['displacement'][w, 2].std(), rel=0.06)
    assert abs((float(kv['mean_direction_deg']) - 250.0 + 180) % 360 - 180) < 12.0
    assert proc.counts['flagged'] == 0


def test_spectrum_flags_bad_motion(stream):
    data, msgs = stream
    motion = [('wavebias/motion', m, ns) for _, m, ns in _truth_motion(msgs)][:400]
    proc = SpectrumProcessor({'asynchronous': False})
    bad = copy.deepcopy(motion[100][1])
    bad.pose.pose.position.z = float('inf')
    seq = motion[:100] + [('wavebias/motion', bad, motion[100][2])] + motion[101:200] + [motion[150]]
    gap = copy.deepcopy(motion[399][1])
    gap.header.stamp.sec += 30  # a 30 s gap: a new window
    seq += motion[200:399] + [('wavebias/motion', gap, motion[399][2])]
    assert _run(proc, seq) == []
    assert proc.counts['flagged'] == 3 and proc.counts['dropped'] == 0
    assert proc.estimator.resets == 1


def test_spectrum_parameters_are_checked():
    for bad in ({'gamma': 'wobbly'}, {'gamma': True}, {'asynchronous': 'yes'}, {'window_s': 0.0},
                {'f_max': 2.0}, {'platform_depth_m': 30.0, 'water_depth_m': 20.0}, {'method': 'magic'},
                {'method': 'tilt', 'gamma': 'none'}, {'directional_method': 'imlm'}, {'min_coherence': 1.5},
                {'n_directions': 3}):
        with pytest.raises(ParameterError):
            SpectrumProcessor(bad)


def test_spectrum_asynchronous_estimate_is_published_from_tick(stream):
    data, msgs = stream
    motion = [('wavebias/motion', m, ns) for _, m, ns in _truth_motion(msgs)]
    n = next(i for i, (_, _, ns) in enumerate(motion) if ns - motion[0][2] >= 300e9) + 1
    proc = SpectrumProcessor({'window_s': 300.0, 'asynchronous': True, 'motion_highpass_period_s': 0.0})
    try:
        assert _run(proc, motion[:n]) == []  # handle never waits for the estimate
        out, deadline = [], time.monotonic() + 20.0
        while not out and time.monotonic() < deadline:
            out = proc.tick(0)
            time.sleep(0.01)
        assert [t for t, _ in out] == SPECTRUM_OUTPUTS
        assert stamp_to_ns(out[0][1].header.stamp) == motion[n - 1][2]
        assert proc.tick(0) == []
    finally:
        proc.close()


# --- the chain --------------------------------------------------------------------------------

def test_ahrs_to_spectrum_chain_on_a_surface_vehicle(stream):
    data, msgs = stream
    ahrs = AhrsProcessor({'publish_decimation': 5})  # 10 Hz motion, the truth's rate
    spec = SpectrumProcessor({'window_s': 300.0, 'asynchronous': False})
    spec_truth = SpectrumProcessor({'window_s': 300.0, 'asynchronous': False, 'motion_highpass_period_s': 0.0})
    est_att, est_heave, states, truth_states = {}, {}, [], []
    true_att, true_heave = {}, {}
    t0 = msgs[0][2]
    for topic, msg, ns in msgs:
        if topic in ('imu/data_raw', 'imu/mag'):
            for ot, o in ahrs.handle(topic, msg, ns):
                if ot == 'wavebias/attitude':
                    q = o.orientation
                    est_att[ns] = (q.w, q.x, q.y, q.z)
                elif ot == 'wavebias/motion':
                    est_heave[ns] = o.pose.pose.position.z
                    states += [x for x in spec.handle(ot, o, ns) if x[0] == 'wavebias/sea_state']
        elif topic == 'truth/motion':
            true_heave[ns] = msg.pose.pose.position.z
            truth_states += [x for x in spec_truth.handle('wavebias/motion', msg, ns)
                             if x[0] == 'wavebias/sea_state']
        elif topic == 'truth/attitude':
            q = msg.orientation
            true_att[ns] = (q.w, q.x, q.y, q.z)
    late = sorted(k for k in set(est_heave) & set(true_heave) if k - t0 >= 200e9)
    hv = heave_scores([est_heave[k] for k in late], [true_heave[k] for k in late])
    at = attitude_scores(np.array([est_att[k] for k in late]), np.array([true_att[k] for k in late]))
    kv, kv_t = _kv(states[-1][1]), _kv(truth_states[-1][1])
    b = data.imu['accel_bias']
    tilt_b = np.degrees([b[1] / 9.81, -b[0] / 9.81])  # the tilt an accelerometer bias causes (not observable)
    print(f"\nchain asv_down ({DURATION:.0f} s, after 200 s): roll {at['roll_rms_deg']:.3f} pitch "
          f"{at['pitch_rms_deg']:.3f} heading {at['heading_rms_deg']:.3f} deg (accelerometer-bias tilt "
          f"{tilt_b.round(3)} deg); heave "
          f"{hv['heave_rms_percent']:.1f}% of {hv['heave_std_m']:.3f} m; last window: Hs {kv['hs_m']} "
          f"(truth motion {kv_t['hs_m']}) Tp {kv['tp_s']} ({kv_t['tp_s']}) mean dir {kv['mean_direction_deg']} "
          f"({kv_t['mean_direction_deg']}) spread {kv['spread_deg']} ({kv_t['spread_deg']})")
    assert hv['heave_rms_percent'] < 15.0
    assert abs(at['roll_rms_deg'] - abs(tilt_b[0])) < 0.1 and abs(at['pitch_rms_deg'] - abs(tilt_b[1])) < 0.1
    assert at['heading_rms_deg'] < 1.5
    # the motion (and so the spectrum) waits for the AHRS's filters to settle, the truth does not
    assert len(truth_states) >= len(states) >= 1
    assert float(kv['hs_m']) == pytest.approx(float(kv_t['hs_m']), rel=0.10)
    assert abs((float(kv['mean_direction_deg']) - 250.0 + 180) % 360 - 180) < 10.0
    assert abs(float(kv['spread_deg']) - float(kv_t['spread_deg'])) < 5.0
    assert math.isfinite(float(kv['stokes_surface_east_mps']))


def test_ahrs_heading_from_the_gps_course_without_a_magnetometer(stream):
    """asv_down (0.8 m/s) with its magnetometer left out: the start-up yaw is arbitrary, the GPS
    course sets it and keeps it, within the crab angle the surface current gives
    (atan(cross-track current / speed), a few degrees here)."""
    from wavebias_ros.ros.bag.scenario import scenario_messages
    data, _ = stream
    msgs = [m for m in scenario_messages(data) if m[0] in ('imu/data_raw', 'gps/vel', 'truth/attitude')]

    def heading_error(params):
        proc = AhrsProcessor(dict(params, publish_decimation=5, delay_s=0.0))
        est, true = {}, {}
        for topic, msg, ns in msgs:
            if topic == 'truth/attitude':
                q = msg.orientation
                true[ns] = (q.w, q.x, q.y, q.z)
            else:
                for ot, o in proc.handle(topic, msg, ns):
                    if ot == 'wavebias/attitude':
                        q = o.orientation
                        est[ns] = (q.w, q.x, q.y, q.z)
        late = sorted(k for k in set(est) & set(true) if k - msgs[0][2] >= 200e9)
        return attitude_scores(np.array([est[k] for k in late]), np.array([true[k] for k in late])), proc

    with_gps, proc = heading_error({})
    without, _ = heading_error({'gps_heading': 'never'})
    print(f"\nno magnetometer: heading RMS error {with_gps['heading_rms_deg']:.2f} deg with the GPS course "
          f"({proc.gps_heading_updates} updates), {without['heading_rms_deg']:.1f} deg without")
    assert proc.gps_heading_updates >= 10
    assert with_gps['heading_rms_deg'] < 6.0
    assert without['heading_rms_deg'] > 20.0
    b = data.imu['accel_bias']
    tilt_b = np.degrees([b[1] / 9.81, -b[0] / 9.81])  # the accelerometer-bias tilt (not observable)
    assert abs(with_gps['roll_rms_deg'] - abs(tilt_b[0])) < 0.1
    assert abs(with_gps['pitch_rms_deg'] - abs(tilt_b[1])) < 0.1
    assert {kv.key: kv.value for kv in proc.status(0).values}['gps_heading_updates'] == str(proc.gps_heading_updates)


def test_ahrs_aiding_topics_reach_the_estimator(stream):
    """gps/vel (with gps_aiding) and pressure (sensor_msgs/FluidPressure) aid the motion; the
    diagnostics count them; bad pressures are flagged and dropped; with the aiding off the
    motion is the unaided one."""
    from sensor_msgs.msg import FluidPressure
    from wavebias_ros.ros.wire.messages import ns_to_stamp
    from wavebias_ros.ros.bag.scenario import scenario_messages
    data, _ = stream
    msgs = [m for m in scenario_messages(data) if m[0] in ('imu/data_raw', 'imu/mag', 'gps/vel')]
    t0 = msgs[0][2]
    msgs = [m for m in msgs if m[2] - t0 < 300e9]
    extra = []
    for k, ns in enumerate(range(t0, t0 + 300_000_000_000, 1_000_000_000)):
        p = 101325.0 + 1025.0 * 9.81 * (2.0 + 0.001 * k)  # sinking at 1 mm/s
        extra.append(('pressure', FluidPressure(fluid_pressure=p if k != 50 else float('nan'), variance=100.0), ns))
    for _, m, ns in extra:
        m.header.stamp = ns_to_stamp(ns)
    merged = sorted(msgs + extra, key=lambda m: m[2])

    def run(params):
        proc = AhrsProcessor(dict(params, publish_decimation=10, delay_s=0.0, motion_before_settled=True))
        out = _run(proc, merged)
        motion = np.array([[o.twist.twist.linear.x, o.pose.pose.position.z] for _, _, (ot, o) in out
                           if ot == 'wavebias/motion'])
        return proc, motion

    aided, m_aided = run({'gps_aiding': True})
    plain, m_plain = run({'gps_aiding': False, 'pressure_aiding': False})
    kv = {v.key: v.value for v in aided.status(0).values}
    n_gps = sum(1 for m in merged if m[0] == 'gps/vel')
    assert int(kv['gps_aiding_fixes']) >= n_gps - 25  # all but those before the levelling
    assert kv['gps_aiding_active'] == 'True'
    assert int(kv['pressure_samples']) >= 280
    assert float(kv['depth_m']) == pytest.approx(2.299, abs=2e-3)
    assert aided.counts['flagged'] >= 1  # the NaN pressure
    assert 'gps_aiding_fixes' not in {v.key for v in plain.status(0).values}
    assert m_aided.shape == m_plain.shape and not np.allclose(m_aided[:, 0], m_plain[:, 0])
    # aiding parameters are checked at start-up, naming themselves
    for name, bad in (('gps_time_constant_s', -1.0), ('pressure_crossover_s', 0.0), ('gps_lever_arm', [1.0])):
        with pytest.raises(ParameterError, match=name):
            AhrsProcessor({name: bad})


def test_ahrs_publishes_the_adaptive_heave_beside_the_motion(stream):
    """wavebias/heave: one per wavebias/motion, same stamp; before the adaptive heave's first
    solve (600 s) its heave is the motion's; with adaptive_heave off it is not published."""
    data, msgs = stream
    imu = [m for m in msgs if m[0] in ('imu/data_raw', 'imu/mag')]
    out = _run(AhrsProcessor({'publish_decimation': 10, 'delay_s': 0.0}), imu)
    motion = [o for _, _, (ot, o) in out if ot == 'wavebias/motion']
    heave = [o for _, _, (ot, o) in out if ot == 'wavebias/heave']
    assert motion and len(heave) == len(motion)
    for m, h in zip(motion, heave):
        assert h.header.stamp == m.header.stamp and h.header.frame_id == m.header.frame_id
        assert h.pose.pose.position.z == m.pose.pose.position.z
        assert h.pose.pose.position.x == m.pose.pose.position.x
        assert h.pose.covariance[14] == pytest.approx(m.pose.covariance[14])
    off = _run(AhrsProcessor({'publish_decimation': 10, 'delay_s': 0.0, 'adaptive_heave': False}), imu)
    assert not [o for _, _, (ot, o) in off if ot == 'wavebias/heave']
