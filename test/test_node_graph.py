"""The correction node on a real DDS graph: topic flow, one output per ping (bad pings too),
diagnostics, bad parameters failing at start-up with their name."""
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from wavebias_ros.beam_geometry import ADCPHead


def _ping(stamp_ns, head, rng, frame='adcp_link'):
    from std_msgs.msg import Header

    from wavebias_ros.ros.wire.messages import ns_to_stamp
    from wavebias_ros.ros.wire.pointcloud import make_cloud
    off = head.cell_offsets()
    vel = rng.normal(0, 0.05, off.shape[:2])
    fields = {'x': off[..., 0], 'y': off[..., 1], 'z': off[..., 2], 'velocity': vel}
    return make_cloud(Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame), fields,
                      {k: np.float32 for k in fields})


def _attitude(stamp_ns):
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Header

    from wavebias_ros.ros.wire.messages import ns_to_stamp
    m = Imu(header=Header(stamp=ns_to_stamp(stamp_ns), frame_id='enu'))
    m.orientation.w = 1.0
    return m


def test_correction_node_gives_one_message_per_ping_on_each_output(ros_context):
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Imu, PointCloud2
    from diagnostic_msgs.msg import DiagnosticArray

    from wavebias_ros.ros.nodes.correction_processor import CorrectionProcessor
    from wavebias_ros.ros.nodes.graph import spin_until, wait_for_matched
    from wavebias_ros.ros.nodes.node import OUTPUT_QOS, ProcessorNode

    node = ProcessorNode(CorrectionProcessor, context=ros_context, parameter_overrides=[
        Parameter('input_reliability', value='reliable'), Parameter('platform_depth_m', value=0.5)])
    ros_context.track(node)
    io = ros_context.create_node('io')
    pub_ping = io.create_publisher(PointCloud2, 'adcp/pings', OUTPUT_QOS)
    pub_att = io.create_publisher(Imu, 'wavebias/attitude', OUTPUT_QOS)
    got = {t: [] for t in ('wavebias/profile/attitude_corrected', 'wavebias/profile/bias_corrected',
                           'wavebias/profile/bias')}
    diags = []
    subs = [io.create_subscription(PointCloud2, t, (lambda t: lambda m: got[t].append(m))(t), OUTPUT_QOS)
            for t in got]
    subs.append(io.create_subscription(DiagnosticArray, 'wavebias/diagnostics', diags.append, OUTPUT_QOS))
    ex = ros_context.create_executor(nodes=[node, io])
    assert wait_for_matched([pub_ping, pub_att], subs[:3], timeout=10.0, executor=ex)
    head = ADCPHead(4, 20.0, 'down', np.arange(1.0, 21.0))
    rng = np.random.default_rng(0)
    t0 = 1_780_272_000 * 10 ** 9
    n = 20
    for i in range(n + 5):  # attitude first, covering every ping
        pub_att.publish(_attitude(t0 + i * 500_000_000))
    for i in range(n):
        pub_ping.publish(_ping(t0 + i * 500_000_000, head, rng))
    bad = _ping(t0 + n * 500_000_000, head, rng)
    bad.data = bad.data[:-7]  # wrong size: malformed
    pub_ping.publish(bad)
    ok = spin_until(ex, lambda: all(len(v) >= n + 1 for v in got.values()) and diags, timeout=15.0)
    assert ok, {t: len(v) for t, v in got.items()}
    time.sleep(0.2)
    ex.spin_once(timeout_sec=0.1)
    assert all(len(v) == n + 1 for v in got.values())  # exactly one per ping, the bad one included
    stamps = [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in got['wavebias/profile/attitude_corrected']]
    assert stamps == [t0 + i * 500_000_000 for i in range(n + 1)]
    assert got['wavebias/profile/attitude_corrected'][-1].width == 0  # flagged: nothing could be read
    assert node.processor.counts['flagged'] >= 1 and node.processor.counts['dropped'] == 0
    status = diags[-1].status[0]
    assert status.name == 'wavebias/correction_node'


def test_bad_parameters_fail_at_start_up_naming_themselves(ros_context):
    from rclpy.parameter import Parameter

    from wavebias_ros.ros.nodes.correction_processor import CorrectionProcessor
    from wavebias_ros.ros.nodes.node import ProcessorNode
    from wavebias_ros.ros.nodes.processor import ParameterError

    with pytest.raises(ParameterError, match='bin_mapping'):
        ProcessorNode(CorrectionProcessor, context=ros_context,
                      parameter_overrides=[Parameter('bin_mapping', value='sideways')])
    with pytest.raises(ParameterError, match='bogus_parameter'):
        ProcessorNode(CorrectionProcessor, context=ros_context,
                      parameter_overrides=[Parameter('bogus_parameter', value=1.0)])


def test_node_executable_reports_a_bad_parameter_and_exits_2(tmp_path):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID='99')
    out = subprocess.run([sys.executable, '-m', 'wavebias_ros.ros.nodes.entry_points', 'correction_node',
                          '--ros-args', '-p', 'attitude_timeout_s:=-1.0'],
                         capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 2
    assert 'attitude_timeout_s' in out.stderr
    # the composed suite's executable too, a node's parameter given by its node name
    out = subprocess.run([sys.executable, '-m', 'wavebias_ros.ros.nodes.entry_points', 'wavebias_suite',
                          '--ros-args', '-p', 'spectrum_node:window_s:=-5.0'],
                         capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 2
    assert 'window_s' in out.stderr and 'spectrum_node' in out.stderr


def _imu(stamp_ns, rng):
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Header

    from wavebias_ros.ros.wire.messages import ns_to_stamp
    m = Imu(header=Header(stamp=ns_to_stamp(stamp_ns), frame_id='imu_link'))
    m.orientation_covariance[0] = -1.0            # REP-145: no orientation in a raw IMU message
    w = rng.normal(0, 1e-3, 3)
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in w)
    a = rng.normal(0, 1e-2, 3) + (0.0, 0.0, 9.81)  # at rest, level: the specific force is up
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in a)
    return m


@pytest.mark.parametrize('layout', ['composed', 'processes'])
def test_wavebias_run_starts_the_three_nodes_and_stops_on_ctrl_c(ros_context, layout):
    """``wavebias run`` (one process, the nodes composed) and ``wavebias run --processes``:
    the three nodes come up; composed, a raw IMU stream and pings give bias-corrected profiles
    whose attitude the AHRS handed over in-process; in processes, the correction node takes
    an attitude published from outside. SIGINT stops them with status 0."""
    import signal

    from sensor_msgs.msg import Imu, PointCloud2

    from wavebias_ros.ros.nodes.graph import spin_until
    from wavebias_ros.ros.nodes.node import OUTPUT_QOS
    from wavebias_ros.ros.wire.pointcloud import read_cloud

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(ros_context.domain_id))
    cmd = [sys.executable, '-m', 'wavebias_ros.cli', 'run', '--params-file', os.path.join(root, 'config', 'asv_down.yaml')]
    if layout == 'processes':
        cmd.append('--processes')
    cmd += ['--', '-p', 'ahrs_node:init_duration_s:=1.0', '-p', 'correction_node:attitude_timeout_s:=30.0']
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        io = ros_context.create_node('io_run')
        ex = ros_context.create_executor(nodes=[io])
        assert spin_until(ex, lambda: {'ahrs_node', 'spectrum_node', 'correction_node'} <= set(io.get_node_names()),
                          timeout=60.0), io.get_node_names()
        pub_ping = io.create_publisher(PointCloud2, 'adcp/pings', OUTPUT_QOS)
        side = 'imu/data_raw' if layout == 'composed' else 'wavebias/attitude'
        pub_side = io.create_publisher(Imu, side, OUTPUT_QOS)
        got = []
        io.create_subscription(PointCloud2, 'wavebias/profile/attitude_corrected', got.append, OUTPUT_QOS)
        assert spin_until(ex, lambda: pub_ping.get_subscription_count() and pub_side.get_subscription_count(), 30.0)
        head = ADCPHead(4, 20.0, 'down', np.arange(1.0, 11.0))
        rng = np.random.default_rng(1)
        # the nodes subscribe best effort (sensor-data QoS, their default): keep publishing until
        # five profiles with an attitude have come back
        now = time.time_ns()
        period = 20_000_000 if layout == 'composed' else 100_000_000   # 50 Hz raw IMU, 10 Hz attitude
        deadline = time.monotonic() + 60.0
        i = 0

        def attitude_corrected():
            return [m for m in got if read_cloud(m, required=('valid',))['valid'].any()]
        while len(attitude_corrected()) < 5 and time.monotonic() < deadline:
            for k in range(5):
                t = now + (5 * i + k) * period
                pub_side.publish(_imu(t, rng) if layout == 'composed' else _attitude(t))
            pub_ping.publish(_ping(now + (5 * i + 2) * period, head, rng))
            i += 1
            spin_until(ex, lambda: False, timeout=5 * period / 1e9)
        assert len(attitude_corrected()) >= 5, (len(got), i)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(f'wavebias run did not stop on SIGINT: {err[-2000:]}')
    assert proc.returncode == 0, err[-2000:]
