"""Transducer misalignment calibration: bottom track against GPS (wavebias_ros.adcp_calibration,
``wavebias calibrate-adcp``) and the simulator's bottom track and head misalignment."""
from pathlib import Path

import numpy as np
import pytest

from wavebias_ros.adcp_calibration import (CalibrationError, bottom_track_calibration, bottom_track_to_enu,
                                           interpolate_velocity, water_track_calibration)
from wavebias_ros.directions import rotation_z
from wavebias_ros.scenarios import SCENARIOS, simulate_scenario


def _ar1(rng, n, sigma, tau):
    """Complex AR(1) noise of standard deviation sigma and correlation time tau (samples)."""
    a = np.exp(-1.0 / tau)
    e = rng.normal(size=(n, 2)) @ np.array([1.0, 1j]) * sigma * np.sqrt(1 - a * a)
    out = np.empty(n, complex)
    out[0] = e[0] / np.sqrt(1 - a * a)
    for i in range(1, n):
        out[i] = a * out[i - 1] + e[i]
    return out


def _synthetic(rng, angle_deg, amplitude, duration=1800.0, speed=1.0):
    """1 Hz pings of a vehicle on two reciprocal legs with wave orbital motion: GPS = c x BT plus
    white noise on both and a slow (correlated) GPS error."""
    t = np.arange(0.0, duration)
    heading = np.where(t < duration / 2, np.deg2rad(30.0), np.deg2rad(210.0))
    g = speed * (1 + 0.1 * np.sin(t / 200.0)) * np.exp(1j * heading) + 0.1 + 0.05j
    g = g + 0.3 * np.exp(1j * np.deg2rad(250.0)) * np.cos(2 * np.pi * t / 8.0 + rng.uniform(0, 6))
    c = amplitude * np.exp(1j * np.deg2rad(angle_deg))
    b = g / c + 0.02 * (rng.normal(size=t.size) + 1j * rng.normal(size=t.size))
    gps = g + 0.05 * (rng.normal(size=t.size) + 1j * rng.normal(size=t.size)) + _ar1(rng, t.size, 0.01, 120.0)
    return t, np.c_[b.real, b.imag], np.c_[gps.real, gps.imag], heading


def test_recovers_a_known_angle_and_amplitude_within_its_uncertainty():
    rng = np.random.default_rng(7)
    err, se, err_a, se_a = [], [], [], []
    for _ in range(40):
        angle, amp = rng.uniform(-4, 4), rng.uniform(0.97, 1.03)
        t, bt, gps, hd = _synthetic(rng, angle, amp)
        est = bottom_track_calibration(t, bt, gps, hd)
        assert est.n_ensembles == 30 and est.n_pings > 1700
        assert est.rejected['turn'] == 0   # the turn falls between ensembles
        assert 0.0 < est.angle_se_deg < 0.5 and 0.0 < est.amplitude_se < 0.01
        assert abs(est.angle_deg - angle) < 0.7 and abs(est.amplitude - amp) < 0.015
        err.append(est.angle_deg - angle)
        se.append(est.angle_se_deg)
        err_a.append(est.amplitude - amp)
        se_a.append(est.amplitude_se)
    for e, s in ((np.array(err), np.array(se)), (np.array(err_a), np.array(se_a))):
        # the reported standard error is the actual one (the slow GPS error included) ...
        assert 0.7 < s.mean() / np.sqrt(np.mean(e ** 2)) < 1.4
        # ... and covers: 1 sigma ~68%, 2 sigma ~95% (an estimated SE: a little less)
        assert 20 <= np.sum(np.abs(e) <= s) <= 36 and np.sum(np.abs(e) <= 2 * s) >= 30


def test_the_correction_adds_the_angle_to_the_mounting_yaw():
    rng = np.random.default_rng(3)
    t, bt, gps, hd = _synthetic(rng, 1.5, 1.0)
    est = bottom_track_calibration(t, bt, gps, hd)
    r, p, y = est.corrected_mounting_rpy_deg([180.0, 0.0, 90.0])
    assert (r, p) == (180.0, 0.0) and y == pytest.approx(90.0 + est.angle_deg)
    # rotating the head-frame bottom track with the corrected mounting removes the angle
    R = np.broadcast_to(np.eye(3), (t.size, 3, 3))
    v_head = np.c_[bt, np.zeros(t.size)]
    mount = rotation_z(np.deg2rad(est.angle_deg))
    again = bottom_track_calibration(t, bottom_track_to_enu(R, v_head, mount)[:, :2], gps, hd)
    assert abs(again.angle_deg) < 1e-9


def test_refuses_too_little_data_with_a_reason():
    rng = np.random.default_rng(1)
    t, bt, gps, hd = _synthetic(rng, 1.5, 1.0, duration=300.0)
    with pytest.raises(CalibrationError, match=r'too little bottom track at speed: \d usable ensembles of 60 s, at least 10 needed'):
        bottom_track_calibration(t, bt, gps, hd)
    t, bt, gps, hd = _synthetic(rng, 1.5, 1.0, speed=0.0)
    gps = gps - np.array([0.1, 0.05])    # drifting with no way on: below 0.5 m/s
    with pytest.raises(CalibrationError, match='slower than 0.5 m/s'):
        bottom_track_calibration(t, bt, gps, hd)
    t, bt, gps, hd = _synthetic(rng, 1.5, 1.0)
    bt_lost = bt.copy()
    bt_lost[200:] = np.nan                # the bottom out of range after 200 s
    with pytest.raises(CalibrationError, match='without bottom track.*200 of 1800 pings have a bottom lock'):
        bottom_track_calibration(t, bt_lost, gps, hd)
    with pytest.raises(CalibrationError, match='no bottom track'):
        bottom_track_calibration(t, np.full_like(bt, np.nan), gps, hd)
    with pytest.raises(CalibrationError, match='GPS'):
        bottom_track_calibration(t, bt, np.full_like(gps, np.nan), hd)
    t, bt, gps, hd = _synthetic(rng, 1.5, 1.0)
    turning = np.deg2rad(t * 0.5)        # a slow circle: 30 deg per ensemble
    with pytest.raises(CalibrationError, match='turning more than 10 deg'):
        bottom_track_calibration(t, bt, gps, turning)


def test_water_track_across_speed_and_heading_changes():
    """A survey of 10-minute legs at 1.0 and 1.8 m/s through the water, turning 90 deg between
    legs, in a current that drifts slowly: the water track (minus the relative velocity of a
    reference layer) fits G = c W + u only across the changes (eq. 6)."""
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 7200.0)
    leg = (t // 600).astype(int)
    heading = np.deg2rad(90.0 * leg)
    through_water = np.where(leg % 2, 1.8, 1.0) * np.exp(1j * heading)
    current = (0.3 + 0.1j) * (1 + 0.2 * np.sin(t / 3000.0))
    ground = through_water + current
    c = 0.99 * np.exp(1j * np.deg2rad(-2.0))
    w = through_water / c + 0.01 * (rng.normal(size=t.size) + 1j * rng.normal(size=t.size))
    gps = ground + 0.05 * (rng.normal(size=t.size) + 1j * rng.normal(size=t.size))
    est = water_track_calibration(t, w, gps, heading)
    assert est.n_ensembles >= 10          # pairs across the changes
    assert abs(est.angle_deg + 2.0) < max(3 * est.angle_se_deg, 0.1) and est.angle_se_deg < 0.3
    assert abs(est.amplitude - 0.99) < max(3 * est.amplitude_se, 0.003)
    # a steady leg has no change to fit: refused with the reason
    with pytest.raises(CalibrationError, match='too few manoeuvres for water track: 0 pairs'):
        water_track_calibration(t[:600], w[:600], gps[:600], heading[:600])


def test_interpolation_leaves_gaps_empty():
    ts = np.array([0.0, 1.0, 2.0, 10.0, 11.0])
    v = np.c_[ts, -ts]
    out = interpolate_velocity(np.array([0.5, 1.5, 5.0, 10.5, 12.0]), ts, v)
    assert out[:2, 0].tolist() == [0.5, 1.5] and out[3, 1] == -10.5
    assert np.isnan(out[2]).all() and np.isnan(out[4]).all()


def test_simulated_bottom_track_is_the_ground_velocity_in_the_true_head_frame():
    sc = SCENARIOS['asv_misaligned']
    d = simulate_scenario(sc, duration=60.0, seed=2)
    (bt,) = d.bottom_track
    head = sc.heads[0]
    assert bt['frame_id'] == head.frame_id and head.misalignment_deg == 1.5
    assert np.isfinite(bt['velocity']).all() and (bt['beams'] == 4).all()   # 25 m: always in range
    # into ENU through the true head (attitude x the 1.5 deg turn): the GPS's ground velocity
    i = np.searchsorted(d.truth['time'], bt['time'])
    R = d.truth['attitude'][i] @ rotation_z(np.deg2rad(1.5))
    v = bottom_track_to_enu(R, bt['velocity'])
    g = interpolate_velocity(bt['time'], d.gps['time'], d.gps['velocity'])
    err = v - g
    assert np.abs(err[:, :2].mean(0)).max() < 0.02 and err[:, :2].std() < 0.08   # GPS 5 cm/s, BT ~2 cm/s
    # with the nominal head instead the ground velocity is turned by -1.5 deg
    v0 = bottom_track_to_enu(d.truth['attitude'][i], bt['velocity'])
    turn = np.angle(np.sum(np.conj(v0[:, 0] + 1j * v0[:, 1]) * (v[:, 0] + 1j * v[:, 1])))
    assert np.rad2deg(turn) == pytest.approx(1.5, abs=0.05)
    # out of range: no lock
    shallow_sc = SCENARIOS['asv_misaligned']
    from dataclasses import replace
    deep = replace(shallow_sc, sensors=replace(shallow_sc.sensors, bt_max_range=20.0))
    assert not simulate_scenario(deep, duration=10.0, seed=2).bottom_track[0]['beams'].any()
    # the other scenarios have none
    assert simulate_scenario('asv_down', duration=10.0, seed=2).bottom_track == []


def test_cli_recovers_the_simulated_misalignment(tmp_path, capsys):
    import json

    from wavebias_ros.cli.main import main
    from wavebias_ros.ros.bag.bagfile import BagReader
    from wavebias_ros.ros.bag.scenario import write_scenario_bag

    path = tmp_path / 'misaligned.mcap'
    write_scenario_bag(simulate_scenario('asv_misaligned', duration=480.0, seed=4), path)
    assert BagReader(path).topics()['adcp/bottom_track'] == 'geometry_msgs/msg/TwistWithCovarianceStamped'
    args = ['calibrate-adcp', str(path), '--ensemble-s', '30', '--json']
    # against the true attitude: the method alone
    assert main(args + ['--attitude-topic', 'truth/attitude']) == 0
    truth = json.loads(capsys.readouterr().out)
    assert truth['n_ensembles'] == 16
    assert abs(truth['angle_deg'] - 1.5) < max(3 * truth['angle_se_deg'], 0.15)
    assert abs(truth['amplitude'] - 1.0) < max(3 * truth['amplitude_se'], 0.005)
    # the AHRS run over the bag's IMU: the angle holds the AHRS's own mean heading error too
    out = tmp_path / 'mount.yaml'
    config = Path(__file__).resolve().parent.parent / 'config' / 'asv_misaligned.yaml'
    assert main(args + ['--params-file', str(config), '-o', str(out)]) == 0
    ahrs = json.loads(capsys.readouterr().out)
    assert ahrs['attitude'].startswith('the AHRS run over the bag')
    assert abs(ahrs['angle_deg'] + ahrs['attitude_heading_error_deg'] - 1.5) < max(3 * ahrs['angle_se_deg'], 0.2)
    import yaml
    doc = yaml.safe_load(out.read_text())
    assert doc['correction_node']['ros__parameters']['mounting_rpy_deg'][2] == pytest.approx(ahrs['angle_deg'],
                                                                                            abs=1e-4)
    # a processed bag: its wavebias/attitude is used (the same AHRS: the same angle)
    from wavebias_ros.ros.nodes.suite import process_bag
    processed = tmp_path / 'processed.mcap'
    process_bag(str(path), str(processed), str(config))
    assert main(['calibrate-adcp', str(processed), '--ensemble-s', '30', '--json']) == 0
    again = json.loads(capsys.readouterr().out)
    assert again['attitude'] == 'wavebias/attitude'
    assert again['angle_deg'] == pytest.approx(ahrs['angle_deg'], abs=0.02)
    # water track needs speed or heading changes: a straight run at one speed is refused, with the reason
    assert main(['calibrate-adcp', str(processed), '--water-track', '--params-file', str(config)]) == 1
    assert 'too few manoeuvres for water track: 0 pairs' in capsys.readouterr().err


def test_cli_refuses_a_bag_without_bottom_track(tmp_path, capsys):
    from wavebias_ros.cli.main import main
    from wavebias_ros.ros.bag.scenario import write_scenario_bag

    path = tmp_path / 'asv.mcap'
    write_scenario_bag(simulate_scenario('asv_down', duration=20.0, seed=1), path)
    assert main(['calibrate-adcp', str(path)]) == 1
    assert 'the bag has no adcp/bottom_track' in capsys.readouterr().err
