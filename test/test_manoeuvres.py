"""Manoeuvring platforms in the simulator: the track's heading, speed and position, the IMU and the
ADCP beams of a turning platform, and the constant-heading case unchanged."""
import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.directions import heading_to_yaw, rotation_z
from wavebias_ros.manoeuvres import Leg, Track, circles, figure_eight, survey_lines
from wavebias_ros.platform import Platform
from wavebias_ros.scenarios import SCENARIOS, simulate_scenario
from wavebias_ros.semi_analytical_model import (platform_kinematics, platform_motion, process_beams,
                                               sample_beams)
from wavebias_ros.spectra import DirectionalSpectrum, jonswap
from wavebias_ros.wave_kinematics import WaveField


@pytest.fixture(scope='module')
def sea():
    f = np.linspace(0.05, 0.3, 12)
    spec = DirectionalSpectrum.from_frequency_spectrum(f, jonswap(f, 1.5, 8.0), 250.0, 30.0, 8)
    return spec.to_wavefield(rng=np.random.default_rng(1))


def _wrap(deg):
    """Angles (deg) wrapped to [-180, 180)."""
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def _turn():
    """10 s straight at heading 30, a 90 deg turn to starboard at 3 deg/s, 10 s straight."""
    return Track(30.0, 1.0, [Leg(10.0), Leg(30.0, 3.0), Leg(10.0)])


def test_survey_lines_heading_rate_and_exact_position():
    tr = survey_lines(heading=60.0, speed=1.0, leg_duration=600.0, n_legs=3, turn_rate=3.0)
    assert tr.duration == pytest.approx(3 * 600 + 2 * 60)
    t = np.array([0.0, 599.0, 630.0, 660.0, 1259.0, 1290.0, 1320.0, 1919.0])
    assert _wrap(tr.heading(t) - [60, 60, 150, 240, 240, 150, 60, 60]) == pytest.approx(0, abs=1e-9)
    # starboard turn: compass heading grows, REP-103 yaw falls; then a port turn
    assert tr.yaw_rate([630.0, 1290.0]) == pytest.approx(np.deg2rad([-3.0, 3.0]))
    assert tr.speed(t) == pytest.approx(np.ones(t.size))
    # the closed-form position is the integral of the velocity (trapezoid, 0.05 s)
    tt = np.arange(0.0, tr.duration + 1e-9, 0.05)
    v = tr.velocity(tt)
    x_num = np.concatenate([[[0, 0]], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.05, axis=0)])
    assert np.abs(tr.position(tt) - x_num).max() < 1e-4
    # reciprocal lines side by side, 2 U / r apart: back on the first line's heading, offset 2 diameters
    end = tr.position(tr.duration)
    fwd = np.array([np.cos(heading_to_yaw(60.0)), np.sin(heading_to_yaw(60.0))])
    stbd = np.array([np.cos(heading_to_yaw(150.0)), np.sin(heading_to_yaw(150.0))])
    assert end @ fwd == pytest.approx(600.0, abs=1e-6)
    assert end @ stbd == pytest.approx(2 * 2 * 1.0 / np.deg2rad(3.0), abs=1e-6)


def test_figure_eight_and_circles_and_speed_ramps():
    tr = figure_eight(heading=0.0, speed=1.0, turn_rate=2.4)
    assert tr.duration == pytest.approx(300.0)
    assert tr.position(tr.duration) == pytest.approx([0.0, 0.0], abs=1e-9)  # closes on itself
    assert _wrap(tr.heading([75.0, 150.0, 225.0]) - [180.0, 0.0, 180.0]) == pytest.approx(0, abs=1e-9)
    c = circles(90.0, 2.0, 6.0, 60.0)
    r = np.linalg.norm(c.position(np.linspace(0, 60, 50)) - [0.0, -2.0 / np.deg2rad(6.0)], axis=1)
    assert r == pytest.approx(2.0 / np.deg2rad(6.0))
    ramp = Track(0.0, 0.5, [Leg(20.0, 1.0, end_speed=1.5)])
    assert ramp.speed([0.0, 10.0, 20.0]) == pytest.approx([0.5, 1.0, 1.5])
    tt = np.arange(0.0, 20.0, 1e-3)
    acc_num = np.gradient(ramp.velocity(tt), tt, axis=0)
    assert np.abs(ramp.acceleration(tt) - acc_num)[1:-1].max() < 1e-6
    with pytest.raises(ValueError):
        Leg(0.0)
    with pytest.raises(ValueError):
        survey_lines(0.0, 1.0, 60.0, 2, turn_rate=0.0)
    with pytest.raises(TypeError):
        Platform(track='survey')


def test_a_constant_track_reproduces_the_constant_heading_model(sea):
    plat = Platform(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=60.0)
    on_track = dataclasses.replace(plat, track=Track.constant(60.0, 0.8))
    assert (on_track.heading, on_track.propulsion) == pytest.approx((60.0, 0.8))
    t = np.arange(0.0, 40.0, 0.02)
    k0 = platform_kinematics(sea, plat, t, stokes_drift=[0.02, 0.01])
    k1 = platform_kinematics(sea, on_track, t, stokes_drift=[0.02, 0.01])
    for name in ('position', 'velocity', 'acceleration', 'attitude', 'angular_velocity', 'specific_force'):
        a, b = getattr(k0, name), getattr(k1, name)
        assert np.abs(a - b).max() <= 1e-11 * max(1.0, np.abs(a).max()), name
    head = ADCPHead(4, 20.0, 'down', 2.0 + np.arange(10.0))
    for kw in ({}, {'linearised': True, 'sweep': False}):
        b0 = sample_beams(sea, plat, head, t[::50], **kw).beams
        b1 = sample_beams(sea, on_track, head, t[::50], **kw).beams
        assert np.abs(b0 - b1).max() < 1e-12


def test_gyro_integrates_to_the_heading_change_over_a_turn(sea):
    plat = Platform(depth=0.3, tilt='hydrostatic', track=_turn())
    dt = 0.005
    t = np.arange(0.0, 50.0 + dt / 2, dt)
    kin = platform_kinematics(sea, plat, t)
    # the body-frame rate integrated (midpoint) from the true start attitude
    R = Rotation.from_matrix(kin.attitude[0])
    w_mid = 0.5 * (kin.angular_velocity[1:] + kin.angular_velocity[:-1])
    for w in w_mid:
        R = R * Rotation.from_rotvec(w * dt)
    err = Rotation.from_matrix(kin.attitude[-1]) * R.inv()
    assert np.rad2deg(err.magnitude()) < 0.01
    heading = lambda M: 90.0 - np.rad2deg(np.arctan2(M[1, 0], M[0, 0]))  # noqa: E731
    # the heading of body x changed by the turn's 90 deg (the tilt moves it a little)
    assert (heading(R.as_matrix()) - heading(kin.attitude[0])) % 360 == pytest.approx(90.0, abs=1.0)
    # in the middle of the turn the earth-frame rate about z averages the turn rate
    mid = (t > 15) & (t < 35)
    w_enu = np.einsum('tab,tb->ta', kin.attitude, kin.angular_velocity)
    assert w_enu[mid, 2].mean() == pytest.approx(-np.deg2rad(3.0), rel=0.02)


def test_specific_force_and_velocity_stay_consistent_in_a_turn(sea):
    plat = Platform(depth=0.3, tilt='hydrostatic', track=_turn())
    dt = 0.01
    t = np.arange(0.0, 50.0, dt)
    kin = platform_kinematics(sea, plat, t)
    # R f = a + g z, with a the tangential + centripetal acceleration of the track plus the waves
    f_enu = np.einsum('tab,tb->ta', kin.attitude, kin.specific_force)
    assert np.abs(f_enu - kin.acceleration - [0, 0, sea.g]).max() < 1e-10
    centripetal = np.linalg.norm(plat.track.acceleration(t[(t > 15) & (t < 35)]), axis=1)
    assert centripetal == pytest.approx(1.0 * np.deg2rad(3.0))
    # velocity and acceleration are the time derivatives of the position, the slow change of
    # gamma_p with the heading included (away from the leg joints, where the turn rate steps)
    away = np.abs(t[:, None] - [10.0, 40.0]).min(1) > 2.5 * dt
    v_num = np.gradient(kin.position, dt, axis=0)
    a_num = np.gradient(kin.velocity, dt, axis=0)
    inner = away & (t > t[0]) & (t < t[-1])
    assert np.abs(v_num - kin.velocity)[inner].max() < 1e-4 * np.abs(kin.velocity[:, 2]).max()
    assert np.abs(a_num - kin.acceleration)[inner].max() < 1e-4 * np.abs(kin.acceleration).max()


def test_the_adiabatic_trajectory_follows_the_exact_field_in_a_slow_turn():
    """The platform's velocity from the exact field at its analytic position equals the time
    derivative of that position to first order in ak: the adiabatic amplitudes solve
    dx/dt = u_p(t) + u(x, t) while the heading changes."""
    wf = WaveField.monochromatic(0.02, 8.0, direction=250.0)
    plat = Platform(depth=5.0, tilt='inertial', track=Track(0.0, 1.5, [Leg(20.0), Leg(60.0, 3.0)]))
    dt = 0.01
    t = np.arange(0.0, 80.0, dt)
    pos, vel, _, _ = platform_motion(wf, plat, t, trig='double')
    v_num = np.gradient(pos, dt, axis=0)
    wave = vel - np.c_[plat.track.velocity(t), np.zeros(t.size)]
    inner = (np.abs(t - 20.0) > 1.0) & (t > t[0]) & (t < t[-1])  # the turn starts at 20 s
    err = np.abs(v_num - vel)[inner].max(0) / np.abs(wave).max()
    # the neglected term is of order (r / omega_e)(k U / omega_e) ~ 1e-2 here (1.5 m/s, 3 deg/s,
    # 8 s waves; 0.6 % measured for the survey_legs turn), the O(ak) second order 1e-3
    assert err.max() < 0.01
    assert np.abs(v_num - vel)[(t > 1.0) & (t < 19.0)].max() / np.abs(wave).max() < 2e-3  # straight


def test_adcp_beams_turn_with_the_heading():
    calm = WaveField.monochromatic(1e-9, 8.0)
    track = _turn()
    plat = Platform(depth=0.3, tilt='hydrostatic', track=track)
    head = ADCPHead(4, 20.0, 'down', 2.0 + np.arange(5.0))
    t = np.arange(0.0, 50.0, 1.0)
    # a sheared current: the platform drifts with it at its own depth, the cells see it at theirs
    current = lambda z: (0.3 + 0.02 * np.asarray(z), -0.1 - 0.01 * np.asarray(z))  # noqa: E731
    smp = sample_beams(calm, plat, head, t, current=current)
    dz = head.cell_offsets()[0, :, 2]  # (nc,) the cells' heights below the head
    shear = np.stack([0.02 * dz, -0.01 * dz, 0 * dz], 1)  # (nc, 3)
    for i, tt in enumerate(t):
        e_enu = head.beam_vectors @ rotation_z(track.yaw(tt)).T  # (nb, 3) the beams turn
        rel = shear - np.r_[track.velocity(tt), 0.0]  # (nc, 3)
        assert smp.beams[i] == pytest.approx(e_enu @ rel.T, abs=1e-7)
    # processed with the instantaneous heading, the relative velocity is the current minus
    # the instantaneous through-the-water velocity, in the earth frame, at every ping
    v = process_beams(smp, head, plat, frame='uncorrected')
    expect = shear[None] - np.c_[track.velocity(t), np.zeros(t.size)][:, None, :]
    assert v == pytest.approx(expect, abs=1e-7)
    # and the frame-rotation switch off leaves the beams on the heading alone
    fixed = sample_beams(calm, plat, head, t, rotation=False, sweep=False, current=current)
    assert fixed.beams == pytest.approx(smp.beams, abs=1e-7)


def test_manoeuvring_scenarios_simulate_with_their_heading_in_the_truth():
    assert {'survey_legs', 'figure_eight'} <= set(SCENARIOS)
    assert SCENARIOS['figure_eight'].duration == 300.0
    assert SCENARIOS['survey_legs'].duration >= SCENARIOS['survey_legs'].platform.track.duration
    base = SCENARIOS['survey_legs']
    # the same vehicle on shorter lines (100 s), to keep the test short: the first line and its turn
    sc = dataclasses.replace(base, platform=dataclasses.replace(
        base.platform, track=survey_lines(60.0, 1.0, leg_duration=100.0, n_legs=2, turn_rate=3.0)),
        sensors=dataclasses.replace(base.sensors, imu_rate=10.0, truth_rate=5.0))
    d = simulate_scenario(sc, duration=160.0, seed=0)
    tr = d.truth
    assert tr['heading'][tr['time'] < 100] == pytest.approx(60.0)
    assert tr['heading'][-1] == pytest.approx((60.0 + 3.0 * (tr['time'][-1] - 100.0)) % 360, abs=1e-6)
    yaw = np.rad2deg(np.arctan2(tr['attitude'][:, 1, 0], tr['attitude'][:, 0, 0]))
    assert (90.0 - yaw[-1]) % 360 == pytest.approx(tr['heading'][-1], abs=3.0)  # plus the tilt
    # the magnetometer turns with the heading: the horizontal field in the body frame rotates
    m = d.mag['field']
    ang = np.rad2deg(np.arctan2(m[:, 1], m[:, 0]))
    assert np.ptp(ang[d.mag['time'] > 100]) > 100
    # the truth's wave velocity is the platform's minus its instantaneous propulsion and drift
    assert np.abs(tr['wave_velocity'][:, :2].mean(0)) == pytest.approx([0, 0], abs=0.05)
    assert tr['propulsion'][-1] == pytest.approx(d.scenario.platform.track.velocity(tr['time'][-1]))
    assert tr['propulsion_mean'] == pytest.approx(d.scenario.platform.track.velocity(d.imu['time']).mean(0))
    b = tr['bias'][0]
    assert b['total'].shape == (30, 3) and np.all(np.isfinite(b['total']))
    assert b['total'][-1, :2] == pytest.approx(-tr['platform_stokes'][:2], rel=0.2)


def test_simulate_writes_a_figure_eight_bag_with_the_heading_in_its_truth(tmp_path):
    from wavebias_ros.cli import main
    from wavebias_ros.rotations import matrix_from_quaternion
    from wavebias_ros.ros.bag.bagfile import BagReader
    from wavebias_ros.ros.bag.scenario import START_NS

    out = tmp_path / 'f8.mcap'
    assert main(['simulate', '--scenario', 'figure_eight', '--duration', '40', '-o', str(out)]) == 0
    track = SCENARIOS['figure_eight'].platform.track
    stamps, headings, sea = [], [], None
    for m in BagReader(out).messages(topics=['truth/attitude', 'truth/sea_state']):
        msg = BagReader.deserialize(m.type_name, m.data)
        if m.topic == 'truth/sea_state':
            sea = {kv.key: float(kv.value) for kv in msg.status[0].values}
            continue
        o = msg.orientation
        R = matrix_from_quaternion(np.array([o.w, o.x, o.y, o.z]))
        stamps.append((m.log_time_ns - START_NS) * 1e-9)
        headings.append(90.0 - np.rad2deg(np.arctan2(R[1, 0], R[0, 0])))
    stamps, headings = np.array(stamps), np.array(headings)
    assert stamps.size == 400
    # body x turns with the track (2.4 deg/s to starboard), to within the wave tilt's effect
    assert np.abs(_wrap(headings - track.heading(stamps))).max() < 3.0
    assert _wrap(headings[-1] - headings[0]) == pytest.approx(2.4 * stamps[-1], abs=3.0)
    # the sea state's propulsion is the run's mean through-the-water velocity
    mean = track.velocity(np.arange(0.0, 40.0, 1.0 / SCENARIOS['figure_eight'].sensors.imu_rate)).mean(0)
    assert [sea['propulsion_east_mps'], sea['propulsion_north_mps']] == pytest.approx(mean, abs=1e-5)
    assert sea['manoeuvring'] == 1.0 and sea['speed_through_water_mps'] == pytest.approx(1.0)


def test_a_manoeuvring_bag_carries_its_velocity_and_evaluate_subtracts_the_pings_own(tmp_path):
    """truth/platform_velocity is the track's through-the-water velocity at the truth's times, and
    `wavebias evaluate` takes the mean over the scored pings (not the run's): on one leg of
    reciprocal lines, that leg's velocity, where the run's mean is about zero."""
    from wavebias_ros.cli import main
    from wavebias_ros.cli.evaluate import _propulsion_of
    from wavebias_ros.ros.bag.bagfile import BagReader
    from wavebias_ros.ros.bag.scenario import START_NS

    out = tmp_path / 'f8.mcap'
    assert main(['simulate', '--scenario', 'figure_eight', '--duration', '20', '-o', str(out)]) == 0
    track = SCENARIOS['figure_eight'].platform.track
    t, v = [], []
    for m in BagReader(out).messages(topics=['truth/platform_velocity']):
        msg = BagReader.deserialize(m.type_name, m.data)
        t.append((m.log_time_ns - START_NS) * 1e-9)
        v.append((msg.twist.linear.x, msg.twist.linear.y))
    t, v = np.array(t), np.array(v)
    assert t.size == 200
    assert v == pytest.approx(track.velocity(t), abs=1e-9)

    lines = survey_lines(heading=60.0, speed=1.0, leg_duration=600.0, n_legs=2, turn_rate=3.0)
    tt = np.arange(0.0, 1260.0, 0.1)
    d = {'platform_velocity': [(int(s * 1e9), *lines.velocity(s)) for s in tt]}
    ts = {'propulsion_east_mps': 0.0, 'propulsion_north_mps': 0.0, 'hs_m': 2.0}
    leg1 = (np.arange(100.0, 500.0, 1.0) * 1e9)
    got = _propulsion_of(d, leg1, ts)
    assert [got['propulsion_east_mps'], got['propulsion_north_mps']] == pytest.approx(
        [np.sin(np.radians(60.0)), np.cos(np.radians(60.0))], abs=1e-6)
    assert got['hs_m'] == 2.0
    assert _propulsion_of({'platform_velocity': []}, leg1, ts) is ts      # a constant platform's


def test_report_takes_the_manoeuvring_platforms_velocity_over_its_pings_as_evaluate_does(tmp_path):
    """`wavebias report` reads truth/platform_velocity, and the truth of a head's mean profile
    subtracts the mean over that head's pings (as `wavebias evaluate`), not the run's mean."""
    from wavebias_ros import report
    from wavebias_ros.cli import main
    from wavebias_ros.ros.bag.processed import collect
    from wavebias_ros.ros.bag.scenario import START_NS

    out = tmp_path / 'f8.mcap'
    assert main(['simulate', '--scenario', 'figure_eight', '--duration', '20', '-o', str(out)]) == 0
    pv = collect(out)['truth_platform_velocity']
    t = (pv['stamp_ns'] - START_NS) * 1e-9
    assert t.size == 200
    assert pv['velocity'] == pytest.approx(SCENARIOS['figure_eight'].platform.track.velocity(t), abs=1e-9)

    lines = survey_lines(heading=60.0, speed=1.0, leg_duration=600.0, n_legs=2, turn_rate=3.0)
    tt = np.arange(0.0, 1260.0, 0.1)
    data = {'truth_current': (np.array([-50.0, 0.0]), np.array([0.0, 0.0]), np.array([0.0, 0.0])),
            'truth_sea_state': {'platform_depth_m': '0.3'},
            'truth_platform_velocity': {'stamp_ns': (tt * 1e9).astype(np.int64), 'velocity': lines.velocity(tt)}}
    head = {'reference': np.zeros(5), 'z0': np.full(5, -0.3)}
    leg1 = (np.arange(100.0, 500.0, 1.0) * 1e9).astype(np.int64)
    truth = report._truth_profile(head, data, np.array([-5.0, -10.0]), leg1)
    # a still current: the truth is minus the leg's own velocity, where the run's mean is ~0
    assert truth == pytest.approx(-np.tile([np.sin(np.radians(60.0)), np.cos(np.radians(60.0))], (2, 1)),
                                  abs=1e-6)
    assert report._truth_profile(head, dict(data, truth_platform_velocity=None), np.array([-5.0]), leg1) == \
        pytest.approx(np.zeros((1, 2)), abs=1e-12)
