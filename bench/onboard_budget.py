"""The onboard budget: what the live suite costs at 1x real time, per node.

Sensors are simulated in this process and published at 1x with the sensor-data QoS (best
effort), as vehicle drivers do: a raw IMU (REP-145) at 100, 400 or 1000 Hz with a wave motion
(8 s roll, pitch and heave), a magnetometer (10 Hz with a 100 Hz IMU, 50 Hz above), GPS
velocity (1 Hz with a 100 Hz IMU, 5 Hz above) and ADCP pings at 2 Hz (4 beams x 50 cells). The
three nodes run as they are deployed, in a child process: ``wavebias run`` (one process, the
nodes composed) or each node in its own process (``python -m wavebias_ros.ros.nodes.entry_points NAME``),
with the EventsExecutor or ``--executor single``. The AHRS publishes its outputs at 20 Hz
(``publish_decimation`` = IMU rate / 20) unless ``--decimation`` says otherwise.

Printed per case, over ``--duration`` s after ``--warmup`` s:
- % of one core (user + system, /proc) of each node process, and per node the share spent
  in its processor's handle/tick (``cpu_s`` of its diagnostics); for one process the rest is
  the shell (DDS, rclpy, decoding, publishing);
- messages per second in and out of each node (its diagnostics' received / published);
- dropped messages: published by the simulator minus taken by the nodes (IMU, magnetometer,
  GPS, pings), and pings without their profile;
- latency from a ping published to its ``wavebias/profile/bias_corrected`` received here (p50,
  p99, max).
The spectrum node is set to a 60 s window updated every 30 s so that estimates run during the
short cases; the cost of one estimate on the deployed 600 s window is printed apart.

Targets (issue 14): the three nodes at a 100 Hz IMU <= 8% of one core in all (aim 4%), at
400 Hz <= 20%; ping -> profile p50 < 5 ms and p99 < 20 ms at 400 Hz; 0 drops.

Run: .venv/bin/python bench/onboard_budget.py [--rates 100,400,1000] [--layouts composed,processes]
     [--executors events] [--duration 60] [--warmup 20] [--levers] [--imu-depth N]
"""
import argparse
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import numpy as np  # noqa: E402
from bench_common import machine_line, pct, proc_cpu_seconds, stop_subprocess  # noqa: E402

NODES = ('ahrs_node', 'spectrum_node', 'correction_node')
N_CELLS = 50
WAVE_PERIOD = 8.0
G = 9.81


def rss_mb(pid):
    """Resident set size (MB) of a process."""
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return float('nan')


class WaveSensors:
    """Sensor messages of a platform in an 8 s swell: roll 3 deg, pitch 2 deg, heave 0.5 m,
    heading 60 deg, 0.8 m/s through the water; white noise on every sensor."""

    def __init__(self, seed=1):
        from wavebias_ros.beam_geometry import ADCPHead
        self.rng = np.random.default_rng(seed)
        self.offsets = ADCPHead(4, 20.0, 'down', 2.0 + np.arange(N_CELLS) * 1.0).cell_offsets()
        self.w = 2 * math.pi / WAVE_PERIOD
        dip = math.radians(60.0)
        self.b_enu = 50e-6 * np.array([0.0, math.cos(dip), -math.sin(dip)])
        self.yaw = math.radians(30.0)      # ENU yaw of heading 60 deg

    def _attitude(self, t):
        w = self.w
        roll, pitch = math.radians(3.0) * math.sin(w * t), math.radians(2.0) * math.cos(w * t)
        droll, dpitch = math.radians(3.0) * w * math.cos(w * t), -math.radians(2.0) * w * math.sin(w * t)
        return roll, pitch, droll, dpitch

    def _rotation(self, roll, pitch):
        from wavebias_ros.rotations import matrix_from_rpy
        return matrix_from_rpy(roll, pitch, self.yaw)   # ENU <- body (REP-103)

    def imu(self, stamp_ns, t):
        from sensor_msgs.msg import Imu
        from wavebias_ros.ros.wire.messages import ns_to_stamp
        roll, pitch, droll, dpitch = self._attitude(t)
        R = self._rotation(roll, pitch)
        heave_acc = -0.5 * self.w ** 2 * math.sin(self.w * t)
        f_body = R.T @ np.array([0.0, 0.0, G + heave_acc]) + self.rng.normal(0.0, 1e-2, 3)
        gyro = np.array([droll, dpitch, 0.0]) + self.rng.normal(0.0, 1e-3, 3)
        m = Imu()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = 'imu_link'
        m.orientation_covariance[0] = -1.0
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in gyro)
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in f_body)
        return m

    def mag(self, stamp_ns, t):
        from sensor_msgs.msg import MagneticField
        from wavebias_ros.ros.wire.messages import ns_to_stamp
        roll, pitch, _, _ = self._attitude(t)
        b = self._rotation(roll, pitch).T @ self.b_enu + self.rng.normal(0.0, 0.5e-6, 3)
        m = MagneticField()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = 'imu_link'
        m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z = (float(v) for v in b)
        return m

    def gps(self, stamp_ns, t):
        from geometry_msgs.msg import TwistWithCovarianceStamped
        from wavebias_ros.ros.wire.messages import ns_to_stamp
        m = TwistWithCovarianceStamped()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = 'enu'
        orbital = 0.4 * math.cos(self.w * t)
        m.twist.twist.linear.x = 0.8 * math.sin(math.radians(60)) + orbital + float(self.rng.normal(0, 0.05))
        m.twist.twist.linear.y = 0.8 * math.cos(math.radians(60)) + float(self.rng.normal(0, 0.05))
        for i in (0, 7, 14):
            m.twist.covariance[i] = 0.05 ** 2
        return m

    def ping(self, stamp_ns, t):
        from std_msgs.msg import Header
        from wavebias_ros.ros.wire.messages import ns_to_stamp
        from wavebias_ros.ros.wire.pointcloud import make_cloud
        off = self.offsets
        vel = 0.1 + self.rng.normal(0.0, 0.03, off.shape[:2])
        fields = {'x': off[..., 0], 'y': off[..., 1], 'z': off[..., 2], 'velocity': vel}
        return make_cloud(Header(stamp=ns_to_stamp(stamp_ns), frame_id='adcp_link'), fields,
                          {k: np.float32 for k in fields})


IMU_DEPTH = None   # --imu-depth: the AHRS's IMU queue (qos_overrides), default the node's


def params_yaml(imu_rate, decimation, window_s, update_s):
    depth = '' if IMU_DEPTH is None else f"\n    qos_overrides./imu/data_raw.subscription.depth: {IMU_DEPTH}"
    return f"""ahrs_node:
  ros__parameters:{depth}
    publish_decimation: {decimation}
    accel_noise_density: 9.81e-4
    init_duration_s: 5.0
    motion_before_settled: true   # the motion flows from the start: its cost is in the budget
spectrum_node:
  ros__parameters:
    window_s: {window_s}
    update_s: {update_s}
    platform_depth_m: 0.3
    propulsion_mps: 0.8
correction_node:
  ros__parameters:
    platform_depth_m: 0.3
    propulsion_mps: 0.8
    gamma: hydrostatic
"""


LEGACY = False   # --legacy: a revision before 'wavebias run --executor' (its own layout and executor)


def start_nodes(layout, executor, params, env, logdir):
    """The node processes: {label: Popen}."""
    procs = {}
    if layout == 'composed':
        cmd = [sys.executable, '-m', 'wavebias_ros.cli', 'run', '--params-file', str(params)]
        if not LEGACY:
            cmd += ['--executor', executor]
        log = open(Path(logdir) / 'suite.log', 'wb')
        procs['suite'] = (subprocess.Popen(cmd, env=env, cwd=str(ROOT), stdout=log, stderr=subprocess.STDOUT), log)
    else:
        for name in NODES:
            module = 'wavebias_ros.ros.nodes' if LEGACY else 'wavebias_ros.ros.nodes.entry_points'
            cmd = [sys.executable, '-m', module, name]
            if not LEGACY:
                cmd += ['--executor', executor]
            cmd += ['--ros-args', '--params-file', str(params)]
            log = open(Path(logdir) / f'{name}.log', 'wb')
            procs[name] = (subprocess.Popen(cmd, env=env, cwd=str(ROOT), stdout=log, stderr=subprocess.STDOUT), log)
    return procs


def run_case(imu_rate, layout, executor, duration, warmup, decimation=None, window_s=60.0, update_s=30.0,
             rss_every=None, progress=True):
    """One case at 1x; returns a dict of figures."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Imu, MagneticField, PointCloud2

    from wavebias_ros.ros.nodes.graph import ros_context
    from wavebias_ros.ros.wire.messages import stamp_to_ns
    from rclpy.experimental import EventsExecutor   # the probe's own (--legacy checkouts have no node.spin)

    mag_rate = 10.0 if imu_rate <= 100 else 50.0
    gps_rate = 1.0 if imu_rate <= 100 else 5.0
    ping_rate = 2.0
    decimation = decimation or max(1, int(round(imu_rate / 20.0)))
    reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    r = {'imu_rate': imu_rate, 'layout': layout, 'executor': executor, 'decimation': decimation,
         'mag_rate': mag_rate, 'gps_rate': gps_rate}
    with tempfile.TemporaryDirectory(prefix='wavebias_budget_') as tmp, ros_context() as ctx:
        params = Path(tmp) / 'params.yaml'
        params.write_text(params_yaml(imu_rate, decimation, window_s, update_s))
        env = dict(os.environ, ROS_DOMAIN_ID=str(ctx.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        env.pop('WAVEBIAS_ROS_DOMAIN_ID', None)
        procs = start_nodes(layout, executor, params, env, tmp)
        try:
            io = ctx.create_node('budget_io')
            diags = {}                 # node -> (wall, {key: value}) latest
            diag_marks = {}
            arrivals = {}              # ping stamp -> wall arrival of its bias-corrected profile
            lock = threading.Lock()

            def on_diag(msg):
                now = time.monotonic()
                with lock:
                    for st in msg.status:
                        name = st.name.split('/', 1)[-1]
                        if name in NODES:
                            diags[name] = (now, {kv.key: kv.value for kv in st.values})

            def on_profile(msg):
                now = time.monotonic()
                with lock:
                    arrivals[stamp_to_ns(msg.header.stamp)] = now
            io.create_subscription(DiagnosticArray, 'wavebias/diagnostics', on_diag, reliable)
            io.create_subscription(PointCloud2, 'wavebias/profile/bias_corrected', on_profile, reliable)
            ex = EventsExecutor(context=ctx)
            ex.add_node(io)
            stop = threading.Event()

            def spin():
                while ctx.ok() and not stop.is_set():
                    ex.spin_once(timeout_sec=0.05)
            th = threading.Thread(target=spin, daemon=True)
            th.start()
            sensor = qos_profile_sensor_data
            pubs = {'imu': io.create_publisher(Imu, 'imu/data_raw', sensor),
                    'mag': io.create_publisher(MagneticField, 'imu/mag', sensor),
                    'gps': io.create_publisher(TwistWithCovarianceStamped, 'gps/vel', sensor),
                    'ping': io.create_publisher(PointCloud2, 'adcp/pings', sensor)}
            deadline = time.monotonic() + 60.0
            while not all(p.get_subscription_count() for p in pubs.values()):
                if time.monotonic() > deadline or any(p.poll() is not None for p, _ in procs.values()):
                    raise SystemExit('onboard_budget: the nodes did not come up; logs in ' + tmp)
                time.sleep(0.05)
            time.sleep(2.0)            # the remaining discovery (diagnostics, profiles)
            src = WaveSensors()
            periods = {'imu': 1.0 / imu_rate, 'mag': 1.0 / mag_rate, 'gps': 1.0 / gps_rate, 'ping': 1.0 / ping_rate}
            makers = {'imu': src.imu, 'mag': src.mag, 'gps': src.gps, 'ping': src.ping}
            nexts = {k: 0.0 for k in periods}
            sent = {k: 0 for k in periods}
            sent_at_mark = None
            ping_sent = {}             # stamp -> wall time published
            t0_wall = time.monotonic()
            epoch = time.time_ns()
            total = warmup + duration
            cpu_mark = None
            rss = []
            next_rss = 0.0
            last_report = 0.0
            while True:
                k = min(nexts, key=nexts.get)
                t = nexts[k]
                if t >= total:
                    break
                due = t0_wall + t
                now = time.monotonic()
                if due > now:
                    time.sleep(due - now)
                if cpu_mark is None and t >= warmup:
                    cpu_mark = ({n: proc_cpu_seconds(p.pid) for n, (p, _) in procs.items()}, time.monotonic())
                    with lock:
                        diag_marks = dict(diags)
                    sent_at_mark = dict(sent)
                stamp = epoch + int(t * 1e9)
                msg = makers[k](stamp, t)
                if k == 'ping':
                    ping_sent[stamp] = time.monotonic()
                pubs[k].publish(msg)
                sent[k] += 1
                nexts[k] = (sent[k]) * periods[k]
                if rss_every and t >= next_rss:
                    rss.append((t, {n: rss_mb(p.pid) for n, (p, _) in procs.items()}))
                    next_rss += rss_every
                if progress and time.monotonic() - last_report > 30.0:
                    last_report = time.monotonic()
                    print(f'  ... {t:.0f}/{total:.0f} s', file=sys.stderr, flush=True)
            cpu_end = ({n: proc_cpu_seconds(p.pid) for n, (p, _) in procs.items()}, time.monotonic())
            with lock:
                diag_rates = dict(diags)
            time.sleep(3.0)            # the last pings' profiles, a diagnostics record
            with lock:
                diag_end = dict(diags)
                got = dict(arrivals)
            stop.set()
            th.join(2.0)
            ex.shutdown()
        finally:
            codes = {n: stop_subprocess(p, log) for n, (p, log) in procs.items()}
    wall = cpu_end[1] - cpu_mark[1]
    r['wall_s'] = wall
    r['process_cpu_pct'] = {n: 100.0 * (cpu_end[0][n] - cpu_mark[0][n]) / wall for n in cpu_end[0]}
    per_node = {}
    for n in NODES:
        if n not in diag_end or n not in diag_marks:
            continue
        (w1, v1), (w0, v0) = diag_rates[n], diag_marks[n]
        dw = max(w1 - w0, 1e-9)
        v_end = diag_end[n][1]
        per_node[n] = {'handle_pct': 100.0 * (float(v1.get('cpu_s', 'nan')) - float(v0.get('cpu_s', 'nan'))) / dw,
                       'in_per_s': (int(v1['received']) - int(v0['received'])) / dw,
                       'out_per_s': (int(v1['published']) - int(v0['published'])) / dw,
                       'dropped': int(v_end['dropped']), 'received': int(v_end['received']),
                       'flagged': int(v_end['flagged']), 'pings': int(v_end.get('pings', 0))}
    r['nodes'] = per_node
    r['sent'] = sent
    ahrs = per_node.get('ahrs_node', {})
    corr = per_node.get('correction_node', {})
    r['input_drops'] = (sent['imu'] + sent['mag'] + sent['gps']) - ahrs.get('received', 0)
    r['ping_drops'] = sent['ping'] - corr.get('pings', 0)
    lat = [1e3 * (got[s] - w) for s, w in ping_sent.items() if s in got and w - t0_wall >= warmup]
    r['profiles_missing'] = sum(1 for s in ping_sent if s not in got)
    r['latency_ms'] = (pct(lat, 50), pct(lat, 99), max(lat) if lat else float('nan'), len(lat))
    r['exit_codes'] = codes
    r['rss'] = rss
    return r


def spectrum_estimate_cost(rate_hz=20.0, window_s=600.0, repeats=3):
    """CPU (ms) of one spectrum estimate on ``window_s`` of motion at ``rate_hz`` (the
    deployed window), in this process."""
    from wavebias_ros.ros.nodes.spectrum_processor import SpectrumProcessor
    p = SpectrumProcessor({'window_s': window_s, 'update_s': 60.0, 'asynchronous': False,
                           'platform_depth_m': 0.3, 'propulsion_mps': 0.8})
    est = p.estimator
    rng = np.random.default_rng(2)
    w = 2 * math.pi / WAVE_PERIOD
    n = int(window_s * rate_hz) + 1
    t = np.arange(n) / rate_hz
    for i in range(n):
        est.append(t[i], 0.4 * math.cos(w * t[i]) + rng.normal(0, 0.01), 0.2 * math.sin(w * t[i]),
                   0.5 * math.sin(w * t[i]), 0.03 * math.sin(w * t[i]), 0.02 * math.cos(w * t[i]))
    best = math.inf
    for _ in range(repeats):
        c0 = time.process_time()
        est.estimate()
        best = min(best, time.process_time() - c0)
    return 1e3 * best


def propelled_estimate_cost(window_s=600.0, speed=1.5, repeats=3):
    """CPU (s) of one spectrum estimate of a propelled surface vehicle on a broadband sea, in
    this process: `wave_spectrum.estimate_spectrum` (what the spectrum node runs) on ``window_s``
    of the true motion at the node's 2 Hz of `SCENARIOS['asv_down']` (JONSWAP Hs 2 m, Tp 9 s,
    30 deg spread) at ``speed`` m/s, whose per-direction encounter mapping is most of the cost
    (the one-wave motion of `spectrum_estimate_cost` leaves it almost nothing to map)."""
    import dataclasses
    from wavebias_ros.scenarios import SCENARIOS
    from wavebias_ros.semi_analytical_model import platform_kinematics
    from wavebias_ros.wave_spectrum import estimate_spectrum
    sc = SCENARIOS['asv_down']
    plat = dataclasses.replace(sc.platform, propulsion=speed)
    t = np.arange(0.0, window_s, 0.5)
    kin = platform_kinematics(sc.sea.wavefield(np.random.default_rng(1)), plat, t)
    best = math.inf
    for _ in range(repeats):
        c0 = time.process_time()
        estimate_spectrum(t, kin.displacement, window_s=window_s, platform_depth=plat.depth,
                          propulsion=plat.propulsion_vector)
        best = min(best, time.process_time() - c0)
    return best


def print_case(r):
    nodes = r['nodes']
    total = sum(r['process_cpu_pct'].values())
    procs = ', '.join(f'{n} {v:.2f}%' for n, v in r['process_cpu_pct'].items())
    print(f"\n## IMU {r['imu_rate']:g} Hz, magnetometer {r['mag_rate']:g} Hz, GPS {r['gps_rate']:g} Hz, "
          f"ADCP 2 Hz (4 x {N_CELLS}); {r['layout']}, {r['executor']} executor, AHRS outputs every "
          f"{r['decimation']} samples ({r['imu_rate'] / r['decimation']:g} Hz); {r['wall_s']:.0f} s")
    print(f'  CPU of the node processes: {total:.2f}% of one core ({procs})')
    print('  node              handle+tick  in msg/s  out msg/s  dropped  flagged')
    for n in NODES:
        v = nodes.get(n)
        if v is None:
            print(f'  {n:16s}  (no diagnostics)')
            continue
        print(f"  {n:16s}  {v['handle_pct']:9.2f}%  {v['in_per_s']:8.1f}  {v['out_per_s']:9.1f}  {v['dropped']:7d}  "
              f"{v['flagged']:7d}")
    if r['layout'] == 'composed' and not LEGACY:
        shell = total - sum(v['handle_pct'] for v in nodes.values())
        print(f'  the shell (DDS, rclpy, decoding, publishing, timers): {shell:.2f}%')
    p50, p99, mx, n = r['latency_ms']
    print(f"  inputs dropped: {r['input_drops']} of {r['sent']['imu'] + r['sent']['mag'] + r['sent']['gps']}; "
          f"pings not taken: {r['ping_drops']} of {r['sent']['ping']}; pings without a profile: "
          f"{r['profiles_missing']}")
    print(f'  ping -> bias-corrected profile: p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {mx:.2f} ms ({n} pings)')
    return total


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rates', default='100,400,1000')
    ap.add_argument('--layouts', default='composed,processes')
    ap.add_argument('--executors', default='events')
    ap.add_argument('--duration', type=float, default=60.0)
    ap.add_argument('--warmup', type=float, default=20.0)
    ap.add_argument('--decimation', type=int, default=None, help='AHRS publish_decimation (default: rate / 20)')
    ap.add_argument('--levers', action='store_true',
                    help='also at 400 Hz: the SingleThreadedExecutor, and outputs at the IMU rate')
    ap.add_argument('--legacy', action='store_true',
                    help="the checkout under test predates 'wavebias run --executor' (for a before/after "
                         "figure: run this script from that checkout with PYTHONPATH set to it)")
    ap.add_argument('--imu-depth', type=int, default=None,
                    help="the AHRS's IMU subscription queue (default: the node's, 200)")
    args = ap.parse_args(argv)
    global LEGACY, IMU_DEPTH
    LEGACY = args.legacy
    IMU_DEPTH = args.imu_depth
    print(machine_line('onboard budget (bench/onboard_budget.py)'))
    cost = spectrum_estimate_cost()
    print(f'spectrum estimate on the deployed 600 s window (20 Hz motion): {cost:.0f} ms of CPU, '
          f'{100 * cost / 1e3 / 60.0:.2f}% of one core at one estimate a minute')
    pcost = propelled_estimate_cost()
    print(f'spectrum estimate of a vehicle at 1.5 m/s on a broadband sea (asv_down\'s, the 600 s window, the '
          f'per-direction encounter mapping): {1e3 * pcost:.0f} ms of CPU, {100 * pcost / 60.0:.2f}% of one core '
          'at one estimate a minute')
    cases = [(float(rate), layout, ex, args.decimation)
             for rate in args.rates.split(',') for layout in args.layouts.split(',') for ex in args.executors.split(',')]
    if args.levers:
        cases += [(400.0, 'composed', 'single', None), (400.0, 'processes', 'single', None),
                  (400.0, 'composed', 'events', 1), (400.0, 'processes', 'events', 1)]
    summary = []
    for rate, layout, ex, dec in cases:
        r = run_case(rate, layout, ex, args.duration, args.warmup, decimation=dec)
        total = print_case(r)
        summary.append((r, total))
    print('\n## against the targets')
    for r, total in summary:
        target = 8.0 if r['imu_rate'] <= 100 else (20.0 if r['imu_rate'] <= 400 else None)
        p50, p99, _, _ = r['latency_ms']
        drops = r['input_drops'] + r['ping_drops'] + r['profiles_missing']
        line = (f"  {r['imu_rate']:6g} Hz {r['layout']:9s} {r['executor']:6s} dec {r['decimation']:3d}: "
                f"{total:6.2f}% of a core")
        if target:
            line += f' (target {target:g}%: ratio {target / total:.2f})'
        line += f'; p50 {p50:.2f} ms, p99 {p99:.2f} ms'
        if r['imu_rate'] == 400:
            line += f' (targets 5 / 20 ms: ratios {5 / p50:.2f} / {20 / p99:.2f})'
        line += f'; drops {drops}'
        print(line)
    return 0


if __name__ == '__main__':
    sys.exit(main())
