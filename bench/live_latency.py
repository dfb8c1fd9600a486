"""Live latency of the node suite: ADCP ping published -> bias-corrected profile received.

On one isolated DDS graph (a fresh domain id from `graph.unique_domain_id`,
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), with real time (no sim time):

* the three nodes (AHRS, spectrum, correction) with their default parameters except
  ``input_reliability: reliable`` and the AHRS ``publish_decimation`` of
  config/asv_down.yaml (5; ``--decimation``), run either
  - ``--mode inprocess`` (default): as `ProcessorNode`s in this process, all three on one
    rclpy SingleThreadedExecutor spun in a background thread (the layout of ``wavebias
    run``), or
  - ``--mode subprocess``: in a child process, ``wavebias run --params-file <tmp.yaml>``
    (exactly the deployed executable; the child only shares the domain id and the
    discovery range);
* a sensor simulator node in this process's main thread publishes, paced by the
  monotonic clock with header stamps = now: ``imu/data_raw`` (sensor_msgs/Imu at 200 Hz,
  specific force (0, 0, 9.81) m/s^2 plus noise, gyro noise), ``imu/mag`` (10 Hz, a fixed
  50 uT field at 60 deg inclination plus noise), once the AHRS has levelled (its default
  10 s) ``adcp/pings`` at ~2 Hz (4 beams x 50 cells, built like
  `scenario_bag.ping_message`: float32 x, y, z from ``ADCPHead(4, 20.0, 'down',
  ranges).cell_offsets()``, velocity), and once at the start a ``wavebias/spectrum``
  built from the true spectrum of scenario asv_down with `scenario_bag.spectrum_cloud`
  (``--spectrum-period S`` re-publishes it every S s, as the spectrum node would), so the
  bias correction runs. The ping instants are jittered (0.5 s +- 50 ms): a real ADCP's
  clock has no fixed phase to the IMU's, and a fixed phase would bias the figure (see the
  attitude wait below);
* a probe node in this process, on its own SingleThreadedExecutor thread, subscribes to
  ``wavebias/profile/bias_corrected`` (and ``wavebias/attitude``).

For each ping the latency is the wall time (perf_counter) from just before ``publish`` to
the probe callback receiving the bias-corrected profile with the ping's stamp. The first
``--warmup-pings`` pings (default 10, while the first bias prediction is computed) are
not counted. Printed: median, p90, p99, max (ms) against the targets median < 5 ms and
p99 < 20 ms (ratio = target / measured, >= 1 meets it), lost pings, the share of valid
bias-corrected cells, and a split of the latency into the wait for the first attitude
sample whose stamp is at or after the ping's (the correction node holds a ping until the
attitude covers its stamp; with the AHRS publishing every ``decimation``-th IMU sample
this wait is uniform in [0, decimation / imu_rate], 12.5 ms on average for 5 at 200 Hz)
and the rest (ping processing, bias subtraction, publishing, DDS transport, the probe's
executor), using the attitude's arrival at the probe as a proxy for its arrival at the
correction node. Also printed: how far the publisher fell behind its IMU schedule
(a host that wakes a sleeping thread late delays the IMU, hence the attitude that
releases a ping: on the 2-core VM this was written on, sleeping threads are woken 10-200
ms late now and then even without ROS), the CPU used and the VM steal time.

Run: .venv/bin/python bench/live_latency.py [--mode inprocess|subprocess] [--pings 300]
     [--ping-rate 2] [--decimation 5] [--spectrum-period 0]
About 12 s of levelling + warm-up, then pings / ping-rate s (150 s for the defaults).
"""
import argparse
import bisect
import math
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from bench_common import machine_line, proc_cpu_seconds, steal_seconds, pct, stop_subprocess  # noqa: E402

TARGET_MEDIAN_MS = 5.0
TARGET_P99_MS = 20.0
IMU_RATE = 200.0
MAG_RATE = 10.0
N_CELLS = 50








def self_cpu_seconds():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


# ------------------------------------------------------------------ sensor messages

class Sensors:
    """Builds the simulated sensor messages (stamps set by the caller)."""

    def __init__(self, seed=1):
        from wavebias_ros.beam_geometry import ADCPHead
        self.rng = np.random.default_rng(seed)
        self.offsets = ADCPHead(4, 20.0, 'down', 2.0 + np.arange(N_CELLS) * 1.0).cell_offsets()
        yaw = math.radians(30.0)                       # heading 60 deg
        b_enu = 50e-6 * np.array([0.0, math.cos(math.radians(60)), -math.sin(math.radians(60))])
        c, s = math.cos(yaw), math.sin(yaw)
        self.mag_body = np.array([c * b_enu[0] + s * b_enu[1], -s * b_enu[0] + c * b_enu[1], b_enu[2]])

    def imu(self, stamp_ns):
        from sensor_msgs.msg import Imu
        from wavebias_ros.ros.wire.messages import ns_to_stamp
        m = Imu()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = 'imu_link'
        m.orientation_covariance[0] = -1.0
        g = self.rng.normal(0.0, 1e-3, 3)
        a = self.rng.normal(0.0, 1e-2, 3)
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in g)
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (
            float(a[0]), float(a[1]), 9.81 + float(a[2]))
        m.angular_velocity_covariance[0] = m.angular_velocity_covariance[4] = \
            m.angular_velocity_covariance[8] = 1e-6
        m.linear_acceleration_covariance[0] = m.linear_acceleration_covariance[4] = \
            m.linear_acceleration_covariance[8] = 1e-4
        return m

    def mag(self, stamp_ns):
        from sensor_msgs.msg import MagneticField
        from wavebias_ros.ros.wire.messages import ns_to_stamp
        m = MagneticField()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = 'imu_link'
        b = self.mag_body + self.rng.normal(0.0, 0.5e-6, 3)
        m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z = (float(v) for v in b)
        return m

    def ping(self, stamp_ns):
        from std_msgs.msg import Header
        from wavebias_ros.ros.wire.messages import ns_to_stamp
        from wavebias_ros.ros.wire.pointcloud import make_cloud
        off = self.offsets
        vel = 0.1 + self.rng.normal(0.0, 0.03, off.shape[:2])
        fields = {'x': off[..., 0], 'y': off[..., 1], 'z': off[..., 2], 'velocity': vel}
        return make_cloud(Header(stamp=ns_to_stamp(stamp_ns), frame_id='adcp_link'), fields,
                          {k: np.float32 for k in fields})

    @staticmethod
    def spectrum(stamp_ns):
        from wavebias_ros.ros.bag.scenario import spectrum_cloud
        from wavebias_ros.scenarios import SCENARIOS
        return spectrum_cloud(SCENARIOS['asv_down'].sea.spectrum(), stamp_ns)


# ------------------------------------------------------------------ the nodes under test

def start_inprocess(ctx, decimation):
    from rclpy.parameter import Parameter

    from wavebias_ros.ros.nodes.node import ProcessorNode
    from wavebias_ros.ros.nodes.suite import processor_classes
    nodes = []
    for cls in processor_classes():
        overrides = [Parameter('input_reliability', value='reliable')]
        if cls.NAME == 'ahrs_node':
            overrides.append(Parameter('publish_decimation', value=int(decimation)))
        nodes.append(ctx.track(ProcessorNode(cls, context=ctx, parameter_overrides=overrides)))
    ex = ctx.create_executor(nodes=nodes)
    th = ctx.spin_in_background(ex, 'nodes')
    return nodes, th


def start_subprocess(ctx, decimation, tmpdir):
    params = Path(tmpdir) / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    input_reliability: reliable\n'
                      f'ahrs_node:\n  ros__parameters:\n    publish_decimation: {int(decimation)}\n')
    exe = Path(sys.executable).parent / 'wavebias'
    cmd = [str(exe), 'run', '--params-file', str(params)] if exe.exists() else \
        [sys.executable, '-m', 'wavebias_ros.cli', 'run', '--params-file', str(params)]
    env = dict(os.environ, ROS_DOMAIN_ID=str(ctx.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.pop('WAVEBIAS_ROS_DOMAIN_ID', None)
    log = open(Path(tmpdir) / 'wavebias_run.log', 'wb')
    proc = subprocess.Popen(cmd, env=env, cwd=str(ROOT), stdout=log, stderr=subprocess.STDOUT)
    return proc, cmd, log



# ------------------------------------------------------------------ measurement



def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--mode', choices=('inprocess', 'subprocess'), default='inprocess')
    ap.add_argument('--pings', type=int, default=300, help='pings measured (after the warm-up)')
    ap.add_argument('--warmup-pings', type=int, default=10)
    ap.add_argument('--ping-rate', type=float, default=2.0, help='Hz (1-2 Hz for an ADCP)')
    ap.add_argument('--decimation', type=int, default=5,
                    help="AHRS publish_decimation (5: config/asv_down.yaml)")
    ap.add_argument('--spectrum-period', type=float, default=0.0,
                    help='re-publish the spectrum every S s (0: once, at the start)')
    args = ap.parse_args(argv)
    sys.stdout.reconfigure(line_buffering=True)

    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, MagneticField, PointCloud2

    from wavebias_ros.ros.nodes.graph import ros_context, wait_for_matched
    from wavebias_ros.ros.wire.messages import stamp_to_ns
    from wavebias_ros.ros.wire.pointcloud import read_cloud

    print(machine_line('wavebias live latency (ping -> wavebias/profile/bias_corrected)'))
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    sensors = Sensors()
    profiles = {}          # ping stamp -> (arrival perf_counter, msg)
    attitude = []          # (stamp_ns, arrival perf_counter), in arrival order
    rc = None

    with tempfile.TemporaryDirectory(prefix='wavebias_latency_') as tmp, ros_context() as ctx:
        # the probe first (its executor thread), then the nodes, then the sensors
        probe = ctx.create_node('latency_probe')

        def on_profile(msg):
            t = time.perf_counter()
            profiles[stamp_to_ns(msg.header.stamp)] = (t, msg)

        def on_attitude(msg):
            attitude.append((stamp_to_ns(msg.header.stamp), time.perf_counter()))
        sub_prof = probe.create_subscription(PointCloud2, 'wavebias/profile/bias_corrected', on_profile, qos)
        sub_att = probe.create_subscription(Imu, 'wavebias/attitude', on_attitude, qos)
        ctx.spin_in_background(ctx.create_executor(nodes=[probe]), 'probe')

        sim = ctx.create_node('sensor_sim')
        pub_imu = sim.create_publisher(Imu, 'imu/data_raw', qos)
        pub_mag = sim.create_publisher(MagneticField, 'imu/mag', qos)
        pub_ping = sim.create_publisher(PointCloud2, 'adcp/pings', qos)
        pub_spec = sim.create_publisher(PointCloud2, 'wavebias/spectrum', qos)

        child = None
        if args.mode == 'inprocess':
            start_inprocess(ctx, args.decimation)
            where = ('one process: the three ProcessorNodes on one SingleThreadedExecutor in a background '
                     'thread; the sensor publisher in the main thread; the probe subscriber on its own '
                     'SingleThreadedExecutor thread')
            cpu_of = self_cpu_seconds
        else:
            proc, cmd, log = start_subprocess(ctx, args.decimation, tmp)
            child = (proc, log)
            where = (f'two processes: the nodes in a child, {" ".join(Path(c).name if i == 0 else c for i, c in enumerate(cmd))} '
                     '(one SingleThreadedExecutor, as deployed); this process: the sensor publisher in the '
                     'main thread, the probe subscriber on its own SingleThreadedExecutor thread')

            def cpu_of():
                return proc_cpu_seconds(proc.pid)
        print(f'# domain {ctx.domain_id}, ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")}; '
              f'{where}')
        print(f'# IMU {IMU_RATE:g} Hz, mag {MAG_RATE:g} Hz, pings ~{args.ping_rate:g} Hz (4 beams x {N_CELLS} cells), '
              f'AHRS publish_decimation {args.decimation} (attitude at {IMU_RATE / args.decimation:g} Hz), '
              f'spectrum {"once" if not args.spectrum_period else f"every {args.spectrum_period:g} s"}; '
              'reliable QoS; real time')
        try:
            ok = wait_for_matched([pub_imu, pub_mag, pub_ping, pub_spec], [sub_prof, sub_att], timeout=30.0)
            if not ok:
                raise SystemExit('live_latency: the nodes did not appear on the graph within 30 s')
            pub_spec.publish(sensors.spectrum(time.time_ns()))
            t_spec = time.perf_counter()

            # --- paced publishing
            period_imu, period_mag = 1.0 / IMU_RATE, 1.0 / MAG_RATE
            period_ping = 1.0 / args.ping_rate
            rng = np.random.default_rng(7)
            t0 = time.perf_counter()
            next_imu = next_mag = t0
            next_ping = None                    # set once the AHRS publishes
            n_imu = 0
            lags, stalls = [], []             # publisher lag behind the IMU schedule; (t, lag) > 10 ms
            slow_pub = 0.0                    # the longest IMU publish() call
            sent = {}                           # ping stamp -> publish perf_counter
            order = []
            n_total = args.warmup_pings + args.pings
            cpu0 = wall0 = None
            deadline = t0 + 60.0                # levelling must be over by then
            while len(order) < n_total:
                targets = [next_imu, next_mag] + ([next_ping] if next_ping is not None else [])
                t_next = min(targets)
                now = time.perf_counter()
                if t_next > now:
                    time.sleep(t_next - now)
                now = time.perf_counter()
                if now >= next_imu:
                    if cpu0 is not None:         # pacing figures over the measured window only
                        lag = now - next_imu
                        lags.append(lag)
                        if lag > 0.010 and (len(lags) < 2 or lags[-2] <= 0.010):
                            stalls.append((now - wall0, lag))     # the start of a stall
                    m = sensors.imu(time.time_ns())
                    tp = time.perf_counter()
                    pub_imu.publish(m)
                    slow_pub = max(slow_pub, time.perf_counter() - tp)
                    n_imu += 1
                    next_imu += period_imu
                if now >= next_mag:
                    pub_mag.publish(sensors.mag(time.time_ns()))
                    next_mag += period_mag
                if next_ping is None:
                    if attitude:
                        next_ping = now + 0.5
                    elif now > deadline:
                        raise SystemExit('live_latency: no wavebias/attitude within 60 s (AHRS not levelling?)')
                elif now >= next_ping:
                    msg = sensors.ping(0)
                    stamp = time.time_ns()
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                    t_pub = time.perf_counter()
                    pub_ping.publish(msg)
                    sent[stamp] = t_pub
                    order.append(stamp)
                    if len(order) == args.warmup_pings:
                        cpu0, wall0, steal0 = cpu_of(), time.perf_counter(), steal_seconds()
                    next_ping += period_ping * (1.0 + rng.uniform(-0.1, 0.1))
                if args.spectrum_period and now - t_spec >= args.spectrum_period:
                    pub_spec.publish(sensors.spectrum(time.time_ns()))
                    t_spec = now
            # let the last profiles come in, IMU still running (the last ping needs newer attitude)
            drain_end = time.perf_counter() + 3.0
            while time.perf_counter() < drain_end and not all(s in profiles for s in order):
                time.sleep(max(0.0, next_imu - time.perf_counter()))
                pub_imu.publish(sensors.imu(time.time_ns()))
                next_imu += period_imu
            cpu1, wall1, steal1 = cpu_of(), time.perf_counter(), steal_seconds()
            imu_rate = n_imu / (wall1 - t0)
        finally:
            if child is not None:
                rc = stop_subprocess(*child)
                log_text = (Path(tmp) / 'wavebias_run.log').read_text(errors='replace')

    # --- results
    measured = order[args.warmup_pings:]
    lat, wait, rest, valid_frac, any_valid = [], [], [], [], 0
    att_stamps = [s for s, _ in attitude]
    for s in measured:
        if s not in profiles:
            continue
        t_arr, msg = profiles[s]
        t_pub = sent[s]
        lat.append(1e3 * (t_arr - t_pub))
        i = bisect.bisect_left(att_stamps, s)
        if i < len(attitude):
            t_att = attitude[i][1]
            wait.append(1e3 * max(0.0, t_att - t_pub))
            rest.append(1e3 * (t_arr - max(t_att, t_pub)))
        valid = read_cloud(msg, required=('valid',))['valid']
        valid_frac.append(float(np.mean(valid)))
        any_valid += bool(np.any(valid))
    lost = len(measured) - len(lat)
    lat = np.array(lat)
    print()
    print(f'pings measured {len(measured)} (after {args.warmup_pings} warm-up pings), profiles received {len(lat)}, '
          f'lost {lost}; IMU published at {imu_rate:.1f} Hz')
    if lags:
        lg = 1e3 * np.array(lags)
        print(f'publisher lag behind the IMU schedule, measured window (ms): median {pct(lg, 50):.2f}  '
              f'p99 {pct(lg, 99):.2f}  max {lg.max():.2f}; {int(np.sum(lg > 1e3 * period_imu))} of {lg.size} '
              f'IMU samples more than one period late; stalls > 10 ms: {len(stalls)}'
              + (' at ' + ', '.join(f'{t:.1f} s ({1e3 * d:.0f} ms)' for t, d in stalls[:10]) if stalls else '')
              + f'; longest IMU publish() call {1e3 * slow_pub:.2f} ms')
    if len(lat):
        med, p90, p99, mx = pct(lat, 50), pct(lat, 90), pct(lat, 99), float(lat.max())
        print(f'latency ping publish -> bias_corrected received (ms): median {med:.2f}  p90 {p90:.2f}  '
              f'p99 {p99:.2f}  max {mx:.2f}  mean {lat.mean():.2f}  min {lat.min():.2f}')
        print(f'{"target":28s} {"measured":>10s} {"target":>8s} {"ratio":>7s}  (ratio = target / measured, >= 1 meets it)')
        print(f'{"median":28s} {med:8.2f}ms {TARGET_MEDIAN_MS:6.0f}ms {TARGET_MEDIAN_MS / med:7.2f}')
        print(f'{"p99":28s} {p99:8.2f}ms {TARGET_P99_MS:6.0f}ms {TARGET_P99_MS / p99:7.2f}')
    if wait:
        w, r = np.array(wait), np.array(rest)
        print(f'split: wait for the first attitude at/after the ping stamp to reach the probe (IMU phase + AHRS '
              f'processing + transport; ms): median {pct(w, 50):.2f}  '
              f'p90 {pct(w, 90):.2f}  p99 {pct(w, 99):.2f}  max {w.max():.2f} '
              f'(the phase alone: uniform over 0..{1e3 * args.decimation / IMU_RATE:.1f} ms)')
        print(f'       the rest: processing + publishing + transport (ms): median {pct(r, 50):.2f}  '
              f'p90 {pct(r, 90):.2f}  p99 {pct(r, 99):.2f}  max {r.max():.2f}')
    if valid_frac:
        print(f'bias-corrected cells valid: {100 * np.mean(valid_frac):.1f}% on average; '
              f'{any_valid}/{len(valid_frac)} profiles with valid cells'
              + ('' if any_valid else '  <-- the bias correction path did NOT run'))
    if cpu0 is not None:
        span = wall1 - wall0
        whose = 'this process (nodes + publisher + probe)' if args.mode == 'inprocess' else 'the nodes\' process'
        print(f'CPU of {whose} over the measured {span:.0f} s: {cpu1 - cpu0:.2f} s = '
              f'{100 * (cpu1 - cpu0) / span:.0f}% of one core; VM steal time {1e3 * (steal1 - steal0):.0f} ms '
              '(all CPUs; > 0: the hypervisor took CPU time away)')
    if child is not None:
        print(f'child exit status {rc}')
        if rc not in (0, 130, -signal.SIGINT):
            print('--- child output (tail) ---')
            print('\n'.join(log_text.splitlines()[-20:]))


if __name__ == '__main__':
    main()
