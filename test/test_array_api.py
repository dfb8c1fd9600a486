"""The attitude and the spectrum from plain arrays, without ROS: `wave_ahrs.run_batch` and
`wave_spectrum.estimate_spectrum` are the nodes' own code, so on the same samples they give
the nodes' outputs bit for bit (the AHRS node's attitude and its covariance; the spectrum
node's first spectrum, as the float32 of its cloud)."""
import math

import numpy as np
import pytest

pytest.importorskip('rclpy')


@pytest.fixture(scope='module')
def processed(tmp_path_factory):
    from wavebias_ros.ros.bag.scenario import write_scenario_bag
    from wavebias_ros.ros.nodes.suite import process_bag
    from wavebias_ros.scenarios import simulate_scenario
    d = tmp_path_factory.mktemp('arrays')
    write_scenario_bag(simulate_scenario('float_up', duration=150, seed=4), d / 'in.mcap')
    (d / 'params.yaml').write_text("""
ahrs_node:
  ros__parameters:
    publish_decimation: 1
    motion_before_settled: true
spectrum_node:
  ros__parameters:
    window_s: 60.0
    update_s: 30.0
    platform_depth_m: 20.0
""")
    process_bag(d / 'in.mcap', d / 'out.mcap', d / 'params.yaml')
    return d / 'out.mcap'


def _messages(path, topic, decode):
    from wavebias_ros.ros.bag.bagfile import BagReader
    return [decode(bytes(m.data)) for m in BagReader(path).records([topic])]


def test_attitude_from_arrays_is_the_ahrs_node(processed):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    from wavebias_ros.ros.wire.cdr import decode_imu, decode_magnetic_field
    from wavebias_ros.ros.wire.messages import stamp_to_ns
    from wavebias_ros.wave_ahrs import run_batch

    imu = _messages(processed, 'imu/data_raw', decode_imu)
    mag = _messages(processed, 'imu/mag', decode_magnetic_field)
    att = _messages(processed, 'wavebias/attitude', lambda raw: deserialize_message(raw, Imu))
    ns = np.array([stamp_to_ns(m.header.stamp) for m in imu])
    t = (ns - ns[0]) * 1e-9                           # the node's time: from its first sample
    gyro = np.array([(m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z) for m in imu])
    accel = np.array([(m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z)
                      for m in imu])
    mt = np.array([(stamp_to_ns(m.header.stamp) - ns[0]) * 1e-9 for m in mag])
    mv = np.array([(m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z) for m in mag])
    # the bag holds each magnetometer sample after the IMU sample of the same stamp, so the node
    # uses it with the next one: hand run_batch each to the first IMU sample after its time
    out = run_batch(t, gyro, accel, mt + 1e-6, mv, accel_noise_density=2e-3)
    q = np.array([(m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z) for m in att])
    cov = np.array([np.reshape(m.orientation_covariance, (3, 3)) for m in att])
    assert len(q) > 1000 and out.quaternion.shape == (len(q), 4)
    assert np.array_equal(out.quaternion, q)
    assert np.array_equal(out.covariance, cov)


def test_spectrum_from_arrays_is_the_spectrum_node(processed):
    from rclpy.serialization import deserialize_message
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2

    from wavebias_ros.ros.nodes.spectrum_processor import SpectrumProcessor, _tilt_of
    from wavebias_ros.ros.wire.messages import stamp_to_ns
    from wavebias_ros.ros.wire.pointcloud import read_cloud
    from wavebias_ros.wave_spectrum import estimate_spectrum

    motion = _messages(processed, 'wavebias/motion', lambda raw: deserialize_message(raw, Odometry))
    first = _messages(processed, 'wavebias/spectrum', lambda raw: deserialize_message(raw, PointCloud2))[0]
    end = stamp_to_ns(first.header.stamp)             # the estimate's window ends at its stamp
    ns = np.array([stamp_to_ns(m.header.stamp) for m in motion])
    keep = ns <= end
    t = (ns[keep] - ns[0]) * 1e-9
    xyz = np.array([(m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z)
                    for m, k in zip(motion, keep) if k])
    tilt = np.array([_tilt_of(m.pose) for m, k in zip(motion, keep) if k])
    assert np.all(np.isfinite(tilt))
    # the node's settings (its parameters file), among them the AHRS filter it divides out
    est = SpectrumProcessor({'window_s': 60.0, 'update_s': 30.0, 'platform_depth_m': 20.0,
                             'asynchronous': False}).estimator
    window = t >= t[-1] - 60.0 - 1e-9
    start = max(int(np.argmax(window)) - 1, 0)        # as the estimator keeps one sample before
    e = estimate_spectrum(t[start:], xyz[start:], tilt=tilt[start:], window_s=60.0,
                          f_min=est.f_min, f_max=est.f_max, platform_depth=est.platform_depth,
                          water_depth=est.water_depth, segment_s=est.segment_s,
                          sample_rate=est.sample_rate, noise_floor=est.noise_floor,
                          motion_response=est.motion_response, n_directions=est.n_directions,
                          stokes_tail_hz=est.stokes_tail_hz, gravity=est.g,
                          directional_method=est.directional_method, horizontal=est.horizontal,
                          gamma_prior=est.gamma_prior, min_coherence=est.min_coherence,
                          min_hs=est.min_hs, smooth_bins=est.smooth_bins)
    cloud = read_cloud(first, required=('frequency', 'energy', 'a1', 'b1'))
    band = (e.frequency >= est.f_min) & (e.frequency <= est.f_max)   # the cloud's frequencies
    for name in ('frequency', 'energy', 'a1', 'b1'):
        node = cloud[name].ravel()
        ours = np.asarray(getattr(e, name), dtype=float)[band].astype(np.float32)
        assert np.array_equal(node, ours, equal_nan=True), name
    assert math.isfinite(e.hs) and e.hs > 0.5
