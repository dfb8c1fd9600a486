"""``wavebias convert FILE -o BAG.mcap``: a recorded instrument file to a rosbag2 MCAP bag.

The file goes through the driver's own processor (`AdcpDriverProcessor`, as
``adcp_driver_node`` with ``transport: file``, ``file_rate: 0``), so the bag holds the
driver's topics and messages: ``adcp/pings``, ``adcp/attitude``, ``pressure``,
``adcp/temperature``, ``adcp/bottom_track`` (those the instrument gives) and the driver's
``wavebias/diagnostics`` (with an ensemble, at most once a second of data, and at the
end). Stamps and log times are the instrument's clock (``time_source: instrument``); an
ensemble without a usable time is left out (counted as flagged).

The attitude written with ``--attitude-from-instrument`` is the instrument's: its heading
is magnetic unless the instrument applied a declination (``--declination-deg``); it has
no rates and no specific force (covariance[0] = -1), which the correction node does not
use. The mounting matters for the depths of the cells (the correction node places them
with ``mounting_rpy_deg``), not for the rotation of the velocities (the two mountings
cancel).

The suite needs the vehicle's attitude: the correction node rotates every ping with
``wavebias/attitude`` (the AHRS node's output from the vehicle IMU), and the spectrum
node works from ``wavebias/motion``. A converted bag has neither, so ``wavebias
process`` on it gives, for every ping, profiles flagged invalid for want of attitude.
``--attitude-from-instrument`` also writes ``wavebias/attitude`` from the instrument's own
attitude (heading, pitch, roll or its AHRS matrix), one sample per ensemble with the
ping's stamp: ENU <- base_link = (ENU <- head) (head <- base_link), the mounting given by
``--mounting-rpy-deg`` (the correction node's ``mounting_rpy_deg``). Then the pings are
attitude-corrected; the bias is still not predicted (no motion, hence no spectrum).
"""

from typing import Sequence

from ..ros.wire import topics

HELP = 'convert a recorded ADCP file (PD0 or AD2CP) to a rosbag2 MCAP bag on the driver\'s topics'

ATTITUDE_TOPIC = topics.ATTITUDE
DIAGNOSTICS_TOPIC = topics.DIAGNOSTICS
DIAGNOSTICS_PERIOD_NS = 1_000_000_000
READ_CHUNK = 65536


def add_arguments(parser):
    parser.add_argument('file', metavar='FILE', help='recorded instrument file (.000/.pd0 or .ad2cp)')
    parser.add_argument('-o', '--output', required=True, metavar='BAG.mcap', help='output bag')
    parser.add_argument('--format', choices=('auto', 'pd0', 'ad2cp'), default='auto',
                        help='file format (default: detected from the first valid record)')
    parser.add_argument('--frame-id', default='adcp_link', help='frame of the head (default adcp_link)')
    parser.add_argument('--record-types', default='all', metavar='TYPES',
                        help="ensemble record types to write: 'all' or e.g. 'burst,average'")
    parser.add_argument('--atmospheric-pressure', type=float, default=101325.0, metavar='PA',
                        help='added to the gauge pressure on the pressure topic (default 101325)')
    parser.add_argument('--declination-deg', type=float, default=0.0, metavar='DEG',
                        help="added to the instrument's magnetic heading (east positive)")
    parser.add_argument('--attitude-from-instrument', action='store_true',
                        help="also write wavebias/attitude from the instrument's own attitude, so "
                             "wavebias process can attitude-correct the pings without a vehicle IMU")
    parser.add_argument('--mounting-rpy-deg', type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=('ROLL', 'PITCH', 'YAW'),
                        help='with --attitude-from-instrument: base_link <- head rotation (deg), '
                             "the correction node's mounting_rpy_deg")
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.add_argument('--quiet', action='store_true', help='no progress line')


def driver_params(args_or_dict):
    """The driver processor's parameters for converting a file."""
    get = args_or_dict.get if isinstance(args_or_dict, dict) else \
        (lambda k, d=None: getattr(args_or_dict, k, d))
    return {'transport': 'file', 'file_path': str(get('file')), 'file_rate': 0.0,
            'format': get('format', 'auto'), 'frame_id': get('frame_id', 'adcp_link'),
            'record_types': get('record_types', 'all'), 'time_source': 'instrument',
            'atmospheric_pressure': float(get('atmospheric_pressure', 101325.0)),
            'declination_deg': float(get('declination_deg', 0.0))}


def body_attitude(imu_msg, mount_T):
    """A ``wavebias/attitude`` Imu (header ``enu``, ENU <- base_link) from an
    ``adcp/attitude`` message (ENU <- head): R_body = R_head @ mount^T."""
    import numpy as np
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Header

    from ..adcp_processing import matrix_to_quaternion, quaternion_to_matrix
    o = imu_msg.orientation
    R = quaternion_to_matrix(np.array([o.x, o.y, o.z, o.w])) @ mount_T
    q = matrix_to_quaternion(R)
    msg = Imu(header=Header(stamp=imu_msg.header.stamp, frame_id='enu'))
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in q)
    msg.angular_velocity_covariance[0] = -1.0
    msg.linear_acceleration_covariance[0] = -1.0
    return msg


def convert_file(path, out_path, params=None, attitude_from_instrument=False,
                 mounting_rpy_deg=(0.0, 0.0, 0.0), progress=None, overwrite=False, logger=None):
    """Convert ``path`` to the bag ``out_path``; returns a dict of counts (``ensembles``,
    ``written``, per topic, and the parser's statistics)."""
    import os

    import numpy as np

    from ..adcp_processing import rpy_to_matrix
    from ..ros.nodes.adcp_driver_processor import ATTITUDE, AdcpDriverProcessor
    from ..ros.bag.bagfile import BagWriter
    from ..ros.wire.cdr import serialize

    params = dict(params or driver_params({'file': path}))
    params['file_path'] = str(path)
    proc = AdcpDriverProcessor(params, logger=logger)
    mount_T = rpy_to_matrix(*np.deg2rad(np.asarray(mounting_rpy_deg, float))).T
    size = max(os.path.getsize(path), 1)
    counts = {'written': 0, 'by_topic': {}}
    state = {'next_diag': None, 'last_diag': 0, 'last_t': 0}
    with BagWriter(out_path, overwrite=overwrite) as writer:
        for topic, type_name in proc.OUTPUTS.items():
            writer.add_topic(topic, type_name)
        if attitude_from_instrument:
            writer.add_topic(ATTITUDE_TOPIC, 'sensor_msgs/msg/Imu')
        writer.add_topic(DIAGNOSTICS_TOPIC, 'diagnostic_msgs/msg/DiagnosticArray')

        def write(topic, msg, t_ns):
            writer.write(topic, serialize(msg), t_ns)
            counts['written'] += 1
            counts['by_topic'][topic] = counts['by_topic'].get(topic, 0) + 1

        def diagnostics_at(t_ns):
            """At most one status a second, and only with data (no catching up over gaps)."""
            if state['next_diag'] is None or t_ns >= state['next_diag']:
                write(DIAGNOSTICS_TOPIC, _diagnostics(proc, t_ns), t_ns)
                state['next_diag'] = t_ns + DIAGNOSTICS_PERIOD_NS
                state['last_diag'] = t_ns

        def emit(ensembles):
            for ens in ensembles:
                out = proc.messages(ens)
                if not out:
                    continue
                t_ns = _stamp_ns(out[0][1])
                state['last_t'] = max(state['last_t'], t_ns)
                diagnostics_at(t_ns)
                for topic, msg in out:
                    write(topic, msg, t_ns)
                    proc.counts['published'] += 1
                    if attitude_from_instrument and topic == ATTITUDE:
                        write(ATTITUDE_TOPIC, body_attitude(msg, mount_T), t_ns)

        done = 0
        with open(path, 'rb') as f:
            while True:
                data = f.read(READ_CHUNK)
                if not data:
                    break
                done += len(data)
                emit(proc.feed(data))
                if progress is not None:
                    progress(done / size, f'{proc.counts["received"]} ensembles')
        emit(proc.flush())
        if state['next_diag'] is not None:       # the final counts
            t_last = max(state['last_t'], state['last_diag'] + 1)
            write(DIAGNOSTICS_TOPIC, _diagnostics(proc, t_last), t_last)
    if progress is not None:
        progress(1.0, f'{proc.counts["received"]} ensembles')
    counts.update(ensembles=proc.counts['received'], format=proc.decoder.format,
                  flagged=proc.counts['flagged'], parser=proc.parser_stats(),
                  driver=dict(proc.driver_counts))
    return counts


def _stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _diagnostics(proc, t_ns):
    from diagnostic_msgs.msg import DiagnosticArray

    from ..ros.wire.messages import ns_to_stamp
    arr = DiagnosticArray()
    arr.header.stamp = ns_to_stamp(t_ns)
    arr.status = [proc.status(None)]
    return arr


def run(args):
    """The command line's adapter: the parsed arguments -> `convert`."""
    return convert(args.file, args.output, format=args.format, frame_id=args.frame_id,
                   record_types=args.record_types, atmospheric_pressure=args.atmospheric_pressure,
                   declination_deg=args.declination_deg, attitude_from_instrument=args.attitude_from_instrument,
                   mounting_rpy_deg=tuple(args.mounting_rpy_deg), overwrite=args.overwrite, quiet=args.quiet)


def convert(file: str, output: str, *, format: str = 'auto', frame_id: str = 'adcp_link',
            record_types: str = 'all', atmospheric_pressure: float = 101325.0, declination_deg: float = 0.0,
            attitude_from_instrument: bool = False, mounting_rpy_deg: Sequence[float] = (0.0, 0.0, 0.0),
            overwrite: bool = False, quiet: bool = False) -> int:
    """Convert the recorded instrument file ``file`` into the bag ``output`` (`convert_file`)
    and print what was written; returns the exit status (1: no ensemble; 2: an error)."""
    import logging
    import sys
    import time

    from ..progress import Progress
    from ..ros.bag.bagfile import BagError
    from ..ros.nodes.processor import ParameterError

    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.WARNING, format='wavebias convert: %(message)s')
    t0 = time.monotonic()
    try:
        params = driver_params(dict(file=file, format=format, frame_id=frame_id, record_types=record_types,
                                    atmospheric_pressure=atmospheric_pressure, declination_deg=declination_deg))
        counts = convert_file(file, output, params,
                              attitude_from_instrument=attitude_from_instrument,
                              mounting_rpy_deg=mounting_rpy_deg,
                              progress=None if quiet else Progress('convert'),
                              overwrite=overwrite, logger=logging.getLogger('wavebias'))
    except (BagError, ParameterError, OSError) as exc:
        print(f'wavebias convert: error: {exc}', file=sys.stderr)
        return 2
    dt = time.monotonic() - t0
    p = counts['parser']
    print(f"converted {file} ({counts['format'] or 'format not recognised'}): "
          f"{counts['ensembles']} ensembles in {dt:.1f} s, wrote {counts['written']} messages to {output}")
    for topic, n in sorted(counts['by_topic'].items()):
        print(f'  {topic:24s} {n:7d}')
    print(f"  parser: {p.get('records', 0)} records, {p.get('bad_checksums', 0)} bad checksums, "
          f"{p.get('bad_records', 0)} bad records, {p.get('skipped_bytes', 0)} bytes skipped, "
          f"{p.get('unknown_records', 0)} records of unknown kinds")
    if counts['ensembles'] == 0:
        print('wavebias convert: error: no ensemble found in the file', file=sys.stderr)
        return 1
    return 0
