"""What one message costs in the live shell, piece by piece (microseconds, this machine).

The suite's physics costs tens of microseconds per IMU sample; rclpy costs more than that for
every message, so the live shell (`wavebias_ros.ros.nodes.node`) chooses its pieces by these figures:
- decoding a sensor_msgs/Imu: rclpy's ``deserialize_message`` against `cdr.decode_imu`;
- serializing outputs: rclpy's ``serialize_message`` against `cdr.serialize`, and building the
  message objects (Imu, Odometry);
- publishing: a message object, CDR bytes, with and without a matched subscriber; the
  ``get_subscription_count`` check that skips the publication of a message no one hears;
- delivering: one message published and taken by a subscription in the same process, CPU of
  the whole round, with rclpy's SingleThreadedExecutor and with its EventsExecutor;
- an ADCP ping as a PointCloud2 (4 beams x 50 cells, 5 fields): `pointcloud.make_cloud` and
  `pointcloud.read_cloud`.
Each figure is the median of repeated timings (best of 3 runs for the loops).

Run: .venv/bin/python bench/message_costs.py
"""
import os
import sys
import time
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import numpy as np  # noqa: E402
from bench_common import machine_line  # noqa: E402


def per_call_us(fn, n=20000, runs=3):
    best = float('inf')
    for _ in range(runs):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def delivery_cpu_us(ctx, kind, n=3000):
    """CPU per message (us) of publish + take + callback in one process and thread."""
    from sensor_msgs.msg import Imu

    from wavebias_ros.ros.nodes.node import make_executor, OUTPUT_QOS
    node = ctx.create_node(f'deliver_{kind}')
    pub = node.create_publisher(Imu, f'deliver_{kind}', OUTPUT_QOS)
    got = [0]
    node.create_subscription(Imu, f'deliver_{kind}', lambda raw: got.__setitem__(0, got[0] + 1), OUTPUT_QOS,
                             raw=True)
    ex = make_executor(kind, context=ctx)
    ex.add_node(node)
    deadline = time.monotonic() + 10
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    m = Imu()
    c0 = time.process_time()
    for i in range(n):
        pub.publish(m)
        while got[0] <= i:
            ex.spin_once(timeout_sec=1.0)
    cpu = (time.process_time() - c0) / n * 1e6
    ex.shutdown()
    return cpu


def main():
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Header

    from wavebias_ros.beam_geometry import ADCPHead
    from wavebias_ros.ros.wire.cdr import decode_imu, serialize
    from wavebias_ros.ros.nodes.graph import ros_context
    from wavebias_ros.ros.wire.messages import ns_to_stamp
    from wavebias_ros.ros.nodes.node import OUTPUT_QOS
    from wavebias_ros.ros.wire.pointcloud import make_cloud, read_cloud

    print(machine_line('message costs (bench/message_costs.py)'))
    imu = Imu()
    imu.header.stamp = ns_to_stamp(1_700_000_000_123_456_789)
    imu.header.frame_id = 'imu_link'
    raw = serialize_message(imu)
    odo = Odometry()
    rows = [('decode Imu: rclpy deserialize_message', per_call_us(lambda: deserialize_message(raw, Imu))),
            ('decode Imu: cdr.decode_imu', per_call_us(lambda: decode_imu(raw))),
            ('build Imu()', per_call_us(Imu)),
            ('build Odometry()', per_call_us(Odometry)),
            ('serialize Imu: rclpy serialize_message', per_call_us(lambda: serialize_message(imu))),
            ('serialize Imu: cdr.serialize', per_call_us(lambda: serialize(imu))),
            ('serialize Odometry: rclpy serialize_message', per_call_us(lambda: serialize_message(odo))),
            ('serialize Odometry: cdr.serialize', per_call_us(lambda: serialize(odo)))]
    with ros_context() as ctx:
        node = ctx.create_node('costs')
        lone = node.create_publisher(Imu, 'costs_lone', OUTPUT_QOS)
        rows += [('publish an Imu object, no subscriber', per_call_us(lambda: lone.publish(imu), 5000)),
                 ('publish Imu bytes, no subscriber', per_call_us(lambda: lone.publish(raw), 5000)),
                 ('get_subscription_count', per_call_us(lone.get_subscription_count))]
        for kind in ('single', 'events'):
            rows.append((f'publish + take + callback, same process, {kind} executor (CPU)',
                         delivery_cpu_us(ctx, kind)))
    off = ADCPHead(4, 20.0, 'down', 2.0 + np.arange(50.0)).cell_offsets()
    rng = np.random.default_rng(0)
    fields = {'x': off[..., 0], 'y': off[..., 1], 'z': off[..., 2], 'velocity': rng.normal(0, 0.1, off.shape[:2]),
              'correlation': rng.uniform(50, 100, off.shape[:2])}
    header = Header(frame_id='adcp_link')
    cloud = make_cloud(header, fields, {k: np.float32 for k in fields})
    rows += [('make_cloud, a 4 x 50 ping (5 fields)', per_call_us(lambda: make_cloud(header, fields), 2000)),
             ('read_cloud, a 4 x 50 ping', per_call_us(lambda: read_cloud(cloud), 2000))]
    width = max(len(r[0]) for r in rows)
    for name, us in rows:
        print(f'  {name:{width}s}  {us:8.1f} us')
    return 0


if __name__ == '__main__':
    sys.exit(main())
