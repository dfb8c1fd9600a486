"""ADCP parse speed (records/s, MB/s) of both parsers, and the driver's latency.

Parse speed: streams built from real records of the recordings in
../shared/data/instruments beside the repository (``--data``), fed to `Pd0Parser` / `Ad2cpParser` in 64 KiB
chunks (``--chunk``), best of ``--repeat`` runs:

* the recordings as they are (their own beams and cells);
* synthetic streams of four-beam, 50-cell ensembles, the target's case: a real record
  rebuilt with 50 cells -- PD0: an ensemble of RDI_test01.000 (WorkHorse, beam
  coordinates), its fixed leader's cell count set to 50, velocity (int16, +-1 m/s),
  correlation, echo intensity and percent good regenerated for 50 cells, the header
  offsets, the ensemble number and the checksum rewritten; AD2CP: a burst record of
  BenchFile01.ad2cp (Signature500, beam coordinates), its cell count set to 50,
  velocity, amplitude and correlation regenerated, the altimeter and AST blocks kept, data
  size and both checksums rewritten. ``--records`` of them (each with its own random
  velocities and ensemble number), checked to decode as 4 x 50 with no error.

Latency: the driver (`AdcpDriverNode`, in this process, on its own executor thread) is a
TCP client of a server in this process on 127.0.0.1; a subscriber node (own executor
thread) receives ``adcp/pings``. The server sends ``--latency-records`` synthetic 4 x 50
records, one every 1 / ``--latency-rate`` s, each with one ``sendall``; the latency of a
record is the time (perf_counter) from the return of that ``sendall`` (its last byte
written) to the subscriber's callback for its ping (matched in order: TCP and the reliable
subscription keep it; a count mismatch is reported). The first 10 are not counted.

Run: .venv/bin/python bench/adcp_parse_speed.py [--records 20000] [--repeat 3]
     [--latency-records 300] [--latency-rate 20] [--no-latency]
About 30 s with the defaults.
"""
import argparse
import os
import socket
import struct
import sys
import time
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from bench_common import machine_line, pct  # noqa: E402

TARGET_RECORDS_PER_S = 20000.0
N_BEAMS, N_CELLS = 4, 50
DEFAULT_DATA = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'instruments'
DATA = DEFAULT_DATA   # --data replaces it
RECORDINGS = {'pd0': ('RDI_test01.000', 'RDI_7f79.000', 'RDI_withBT.000', 'sentinelv_b5.pd0'),
              'ad2cp': ('BenchFile01.ad2cp', 'Sig1000_online.ad2cp', 'Sig100_avg.ad2cp', 'Sig500_Echo.ad2cp')}


# ====================================================================== synthetic records

def first_record(data, fmt, record_id=None):
    """Offset and length of the first valid record (AD2CP: of ID ``record_id``)."""
    p = 0
    while p + 12 <= len(data):
        n = record_length(data, p, fmt)
        if n and (fmt == 'pd0' or data[p + 2] == record_id):
            return p, n
        p += n or 1
    raise ValueError(f'no {fmt} record found')


def record_length(data, p, fmt):
    if fmt == 'pd0':
        if data[p] != 0x7F or data[p + 1] not in (0x7F, 0x79):
            return 0
        n = struct.unpack_from('<H', data, p + 2)[0]
        if n < 6 or p + n + 2 > len(data) or sum(data[p:p + n]) & 0xFFFF != struct.unpack_from('<H', data, p + n)[0]:
            return 0
        return n + 2
    if data[p] != 0xA5 or data[p + 1] not in (10, 12):
        return 0
    size = struct.unpack_from('<H' if data[p + 1] == 10 else '<I', data, p + 4)[0]
    return data[p + 1] + size if p + data[p + 1] + size <= len(data) else 0


def pd0_record(template, rng, number, n_cells=N_CELLS):
    """A PD0 ensemble like ``template`` (beam coordinates, fixed + variable leader, velocity,
    correlation, echo intensity, percent good) with ``n_cells`` cells of random data."""
    ndt = template[5]
    offsets = struct.unpack_from(f'<{ndt}H', template, 6)
    nb = template[offsets[0] + 8]
    parts = []
    for i, off in enumerate(offsets):
        end = offsets[i + 1] if i + 1 < ndt else struct.unpack_from('<H', template, 2)[0] - 2
        type_id = struct.unpack_from('<H', template, off)[0]
        part = bytearray(template[off:end])
        if type_id == 0x0000:
            part[9] = n_cells
        elif type_id == 0x0080:
            struct.pack_into('<H', part, 2, number & 0xFFFF)
            part[11] = (number >> 16) & 0xFF
        elif type_id == 0x0100:
            vel = rng.integers(-1000, 1000, nb * n_cells).astype('<i2')
            part = bytearray(struct.pack('<H', type_id) + vel.tobytes())
        elif type_id in (0x0200, 0x0300, 0x0400):
            part = bytearray(struct.pack('<H', type_id) + rng.integers(0, 256, nb * n_cells, dtype=np.uint8).tobytes())
        parts.append(bytes(part))
    head_len = 6 + 2 * ndt
    new_offsets, pos = [], head_len
    for part in parts:
        new_offsets.append(pos)
        pos += len(part)
    n_bytes = pos + 2                                          # + the reserved word
    body = (b'\x7f\x7f' + struct.pack('<HBB', n_bytes, 0, ndt) + struct.pack(f'<{ndt}H', *new_offsets)
            + b''.join(parts) + b'\x00\x00')
    return body + struct.pack('<H', sum(body) & 0xFFFF)


def ad2cp_record(template, rng, number, n_cells=N_CELLS):
    """An AD2CP burst record like ``template`` (DF3, velocity, amplitude, correlation and
    what follows them) with ``n_cells`` cells of random data."""
    from wavebias_ros.ad2cp import checksum
    h = template[1]
    data = template[h:]
    off = data[1]
    word = struct.unpack_from('<H', data, 30)[0]
    nb, nc_old = word >> 12, word & 0x3FF
    head = bytearray(data[:off])
    struct.pack_into('<H', head, 30, (word & ~0x3FF) | n_cells)
    struct.pack_into('<I', head, 72, number & 0xFFFFFFFF)
    rest = data[off + nb * nc_old * 4:]                        # int16 velocity + uint8 amplitude, correlation
    vel = rng.integers(-2000, 2000, nb * n_cells).astype('<i2').tobytes()
    amp = rng.integers(60, 160, nb * n_cells, dtype=np.uint8).tobytes()
    corr = rng.integers(30, 100, nb * n_cells, dtype=np.uint8).tobytes()
    payload = bytes(head) + vel + amp + corr + rest
    header = bytearray(struct.pack('<BBBBHHH', 0xA5, 10, template[2], 0x10, len(payload), checksum(payload), 0))
    struct.pack_into('<H', header, 8, checksum(bytes(header[:8])))
    return bytes(header) + payload


def synthetic_stream(fmt, n, seed=1):
    """``n`` synthetic 4-beam 50-cell records of ``fmt`` and the bytes of one of them."""
    rng = np.random.default_rng(seed)
    if fmt == 'pd0':
        data = (DATA / 'RDI_test01.000').read_bytes()
        p, length = first_record(data, 'pd0')
        make = pd0_record
    else:
        data = (DATA / 'BenchFile01.ad2cp').read_bytes()
        p, length = first_record(data, 'ad2cp', record_id=0x15)
        make = ad2cp_record
    template = data[p:p + length]
    distinct = [make(template, rng, i) for i in range(64)]
    records = [distinct[i % 64] for i in range(n)]
    return b''.join(records), records


def parser(fmt):
    if fmt == 'pd0':
        from wavebias_ros.pd0 import Pd0Parser
        return Pd0Parser()
    from wavebias_ros.ad2cp import Ad2cpParser
    return Ad2cpParser()


# ====================================================================== parse speed

def parse_speed(fmt, stream, chunk, repeat):
    """(records/s, MB/s, ensembles, stats) of the best of ``repeat`` runs over ``stream``."""
    best = None
    for _ in range(repeat):
        p = parser(fmt)
        ensembles = 0
        t0 = time.perf_counter()
        for i in range(0, len(stream), chunk):
            ensembles += len(p.feed(stream[i:i + chunk]))
        ensembles += len(p.flush())
        dt = time.perf_counter() - t0
        if best is None or dt < best[0]:
            best = (dt, ensembles, p.stats)
    dt, ensembles, stats = best
    return stats.records / dt, len(stream) / dt / 1e6, ensembles, stats


def check_synthetic(fmt, record):
    p = parser(fmt)
    ens = p.feed(record) + p.flush()
    shape = ens[0].beam_velocity.shape if ens else None
    ok = shape == (N_BEAMS, N_CELLS) and p.stats.bad_checksums == 0 and p.stats.bad_records == 0
    if not ok:
        raise SystemExit(f'synthetic {fmt} record does not decode as {N_BEAMS} x {N_CELLS}: '
                         f'{shape}, {p.stats}')


def run_parse_speed(args):
    print(f'## parse speed (chunks of {args.chunk} bytes, best of {args.repeat})')
    print(f"{'stream':44s} {'records':>8s} {'MB':>7s} {'records/s':>11s} {'MB/s':>7s}  "
          f"{'target':>8s} {'ratio':>6s}")
    results = {}
    for fmt in ('pd0', 'ad2cp'):
        stream, records = synthetic_stream(fmt, args.records)
        check_synthetic(fmt, records[0])
        rate, mbs, _, stats = parse_speed(fmt, stream, args.chunk, args.repeat)
        results[fmt] = (rate, mbs)
        name = f'{fmt} synthetic {N_BEAMS} beams x {N_CELLS} cells ({len(records[0])} B)'
        print(f'{name:44s} {stats.records:8d} {len(stream) / 1e6:7.2f} {rate:11.0f} {mbs:7.1f}  '
              f'{TARGET_RECORDS_PER_S:8.0f} {rate / TARGET_RECORDS_PER_S:6.2f}')
        for name in RECORDINGS[fmt]:
            path = args.data / name
            if not path.is_file():
                continue
            data = path.read_bytes()
            rate, mbs, ens, stats = parse_speed(fmt, data, args.chunk, args.repeat)
            print(f'  {name:42s} {stats.records:8d} {len(data) / 1e6:7.2f} {rate:11.0f} {mbs:7.1f}  '
                  f'({ens} ensembles)')
    return results


# ====================================================================== latency

def run_latency(args):
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from wavebias_ros.ros.nodes import graph
    from wavebias_ros.ros.nodes.adcp_transport import AdcpDriverNode

    print(f'## latency: last byte written (TCP, 127.0.0.1) -> ping received by a subscriber, '
          f'{args.latency_records} records at {args.latency_rate:g} Hz')
    print(f"{'format':8s} {'pings':>6s} {'median ms':>10s} {'p90 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}")
    out = {}
    for fmt in ('pd0', 'ad2cp'):
        _, records = synthetic_stream(fmt, args.latency_records, seed=2)
        with graph.ros_context() as ctx:
            server = socket.create_server(('127.0.0.1', 0))
            port = server.getsockname()[1]
            node = AdcpDriverNode(context=ctx, parameter_overrides=[
                Parameter('transport', value='tcp'), Parameter('tcp_host', value='127.0.0.1'),
                Parameter('tcp_port', value=port), Parameter('format', value=fmt)])
            ctx.track(node)
            sink = ctx.create_node('latency_sink')
            received = []
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
            sub = sink.create_subscription(PointCloud2, 'adcp/pings',
                                           lambda m: received.append(time.perf_counter()), qos)
            ctx.spin_in_background(ctx.create_executor(nodes=[node]), name='driver')
            ctx.spin_in_background(ctx.create_executor(nodes=[sink]), name='sink')
            graph.wait_for_matched(subscriptions=[sub], timeout=10.0)
            server.settimeout(10.0)
            conn, _ = server.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sent = []
            t0 = time.perf_counter()
            for i, rec in enumerate(records):
                due = t0 + i / args.latency_rate
                while time.perf_counter() < due:
                    time.sleep(max(0.0, min(0.002, due - time.perf_counter())))
                conn.sendall(rec)
                sent.append(time.perf_counter())
            graph.wait_for(lambda: len(received) >= len(sent), 5.0)
            conn.close()
            server.close()
        n = min(len(sent), len(received))
        lat = (np.array(received[:n]) - np.array(sent[:n]))[10:] * 1e3
        out[fmt] = lat
        note = '' if len(received) == len(sent) else f'  ({len(sent)} sent, {len(received)} received)'
        print(f'{fmt:8s} {lat.size:6d} {pct(lat, 50):10.2f} {pct(lat, 90):8.2f} {pct(lat, 99):8.2f} '
              f'{lat.max():8.2f}{note}')
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--data', type=Path, default=DEFAULT_DATA, help='folder of the instrument recordings')
    ap.add_argument('--records', type=int, default=20000, help='synthetic records per format')
    ap.add_argument('--chunk', type=int, default=65536, help='bytes per feed')
    ap.add_argument('--repeat', type=int, default=3, help='runs per stream (best kept)')
    ap.add_argument('--latency-records', type=int, default=300)
    ap.add_argument('--latency-rate', type=float, default=20.0, help='records per second')
    ap.add_argument('--no-latency', action='store_true')
    args = ap.parse_args(argv)
    global DATA
    DATA = args.data
    if not DATA.is_dir():
        print(f'no instrument recordings in {DATA}: nothing to measure')
        return 1
    print(machine_line('ADCP parse speed and driver latency'))
    run_parse_speed(args)
    if not args.no_latency:
        run_latency(args)
    return 0


if __name__ == '__main__':
    sys.exit(main())
