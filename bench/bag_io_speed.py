"""Bag reading and writing: the repository's MCAP code (ros/bag/bagfile.py) against the mcap
library's reader and writer, on the same bag, against the time `wavebias process` takes.

    .venv/bin/python bench/bag_io_speed.py [BAG] [--params-file YAML]

Prints us per record for each and the share of the process time each would take (the
hand-written reader and writer are kept while the library's would cost more than 10% of
`wavebias process` time: issue 17). mcap is a test requirement (requirements-test.txt).
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('bag', nargs='?', default=str(ROOT / 'bags' / 'asv_down.mcap'))
    ap.add_argument('--params-file', default=str(ROOT / 'config' / 'asv_down.yaml'))
    a = ap.parse_args()
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from wavebias_ros.ros.bag.bagfile import BagReader, BagWriter
    from wavebias_ros.ros.nodes.suite import process_bag

    tmp = tempfile.mkdtemp()
    t0 = time.perf_counter()
    process_bag(a.bag, os.path.join(tmp, 'out.mcap'), a.params_file)
    t_process = time.perf_counter() - t0
    out = os.path.join(tmp, 'out.mcap')

    t0 = time.perf_counter()
    records = [(r[0], r[1], r[2], r[3]) for r in BagReader(out).messages()]
    t_ours_read = time.perf_counter() - t0
    n = len(records)

    t0 = time.perf_counter()
    with open(out, 'rb') as fh:
        m = sum(1 for _ in make_reader(fh).iter_messages(log_time_order=True))
    t_lib_read = time.perf_counter() - t0
    assert m == n, (m, n)

    types = BagReader(out).topics()
    t0 = time.perf_counter()
    with BagWriter(os.path.join(tmp, 'ours.mcap')) as w:
        for topic, ty in types.items():
            w.add_topic(topic, ty)
        for topic, _, t_ns, raw in records:
            w.write(topic, raw, t_ns)
    t_ours_write = time.perf_counter() - t0

    t0 = time.perf_counter()
    with open(os.path.join(tmp, 'lib.mcap'), 'wb') as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile='ros2', library='bench')
        ids = {}
        for topic, ty in types.items():
            sid = w.register_schema(name=ty, encoding='ros2msg', data=b'')
            ids[topic] = w.register_channel(topic=topic, message_encoding='cdr', schema_id=sid)
        for topic, _, t_ns, raw in records:
            w.add_message(channel_id=ids[topic], log_time=t_ns, data=raw, publish_time=t_ns)
        w.finish()
    t_lib_write = time.perf_counter() - t0

    # process reads the input (the records without outputs) and writes the output (all records)
    n_in = sum(1 for _ in BagReader(a.bag).messages())
    print(f'{a.bag}: process {t_process:.2f} s; output bag {n} records, input {n_in}')
    ours_io = (1e6 * t_ours_read / n * n_in + 1e6 * t_ours_write / n * n) / 1e6
    for name, read, write in (('ours', t_ours_read, t_ours_write), ('mcap library', t_lib_read, t_lib_write)):
        r_us, w_us = 1e6 * read / n, 1e6 * write / n
        io = (r_us * n_in + w_us * n) / 1e6
        share = io / (t_process - ours_io + io)      # with this reader and writer in process
        print(f'  {name:13s} read {r_us:5.2f} us/record, write {w_us:5.2f} us/record: '
              f'{100 * share:4.1f}% of the process time for its reading and writing')

if __name__ == '__main__':
    main()
