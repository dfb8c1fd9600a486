"""What a processed bag holds, as numpy arrays (`collect`): what ``wavebias report`` draws and
``wavebias process -o OUTDIR`` condenses into the fleet summary.

Reads an output bag of ``wavebias process`` (or ``wavebias replay --record``) with the
repository's MCAP reader: the point clouds, IMU and odometry messages with fast CDR
decoders (`cdr.decode_point_cloud2`, `cdr.decode_imu`, `_decode_odometry` below), the
few diagnostic arrays and GPS velocities with ``rclpy.serialization`` (imported only when
the bag is read). What it collects is handed, as plain numpy arrays, to
`wavebias_ros.report`, which draws the figures (docs/interfaces.md has the topics):

* per ADCP head (pings grouped by the head frame of ``adcp/pings`` and the number of
  cells): the predicted bias components (``wavebias/profile/bias``), the attitude- and
  bias-corrected profiles, a *raw* profile rebuilt from ``adcp/pings`` (beam -> head frame
  with the head's least-squares inverse, then rotated to ENU by the heading of
  ``wavebias/attitude`` alone: no tilt correction, mounting rotation assumed identity), and
  ``truth/bias`` when present;
* the spectra (``wavebias/spectrum``, ``truth/spectrum``; fields read by name, extra
  ones ignored, missing ones tolerated), the sea states, the attitude and heave series
  (with their truth), ``wavebias/diagnostics`` and ``truth/current``.
"""

from ..wire import topics

_CLOUD = 'sensor_msgs/msg/PointCloud2'
BIAS_COMPONENTS = ('motion', 'sweep', 'rotation', 'total')
PROFILE_TOPICS = (topics.PROFILE_ATTITUDE_CORRECTED, topics.PROFILE_BIAS_CORRECTED)
TOPICS = (
    topics.ADCP_PINGS, topics.GPS_VEL,
    topics.PROFILE_ATTITUDE_CORRECTED, topics.PROFILE_BIAS_CORRECTED, topics.PROFILE_BIAS,
    topics.SPECTRUM, topics.SEA_STATE, topics.ATTITUDE, topics.MOTION,
    topics.MOTION_DELAYED, topics.HEAVE, topics.DIAGNOSTICS,
    topics.TRUTH_CURRENT, topics.TRUTH_BIAS, topics.TRUTH_SPECTRUM, topics.TRUTH_SEA_STATE, topics.TRUTH_ATTITUDE, topics.TRUTH_MOTION,
    topics.TRUTH_PLATFORM_VELOCITY,
)


# ---------------------------------------------------------------------------- decoding

def _decode_odometry(raw):
    """nav_msgs/msg/Odometry bytes (little-endian plain CDR) -> (stamp_ns, position (3,),
    orientation (w, x, y, z), linear velocity (3,)); ValueError for anything else."""
    import struct
    enc, sec, nsec, n = struct.unpack_from('<4siII', raw, 0)
    if enc[:2] != b'\x00\x01':
        raise ValueError('not little-endian plain CDR')
    pos = 16 + n                              # end of header.frame_id
    pos = 4 + ((pos - 4 + 3) & ~3)            # child_frame_id length, 4-aligned (payload-relative)
    (m,) = struct.unpack_from('<I', raw, pos)
    pos = 4 + ((pos + 4 + m - 4 + 7) & ~7)    # pose.pose.position, 8-aligned
    d = struct.unpack_from('<7d', raw, pos)
    v = struct.unpack_from('<3d', raw, pos + 8 * (7 + 36))
    if pos + 8 * (7 + 36 + 6 + 36) > len(raw):
        raise ValueError('Odometry bytes end inside the message')
    return sec * 1_000_000_000 + nsec, d[0:3], (d[6], d[3], d[4], d[5]), v


class _Decoder:
    """Fast decoders where the repository has them, rclpy otherwise (imported on first use)."""

    def __init__(self):
        from ..wire import cdr
        self.cdr = cdr
        self._rclpy = None

    def rclpy(self, type_name, raw):
        if self._rclpy is None:
            from rclpy.serialization import deserialize_message
            from ..wire.messages import get_message
            self._rclpy = (deserialize_message, get_message)
        deserialize_message, get_message = self._rclpy
        return deserialize_message(bytes(raw), get_message(type_name))

    def cloud(self, type_name, raw):
        try:
            return self.cdr.decode_point_cloud2(raw)
        except Exception:  # noqa: BLE001 - anything the fast path cannot read
            return self.rclpy(type_name, raw)

    def imu(self, type_name, raw):
        try:
            return self.cdr.decode_imu(raw)
        except Exception:  # noqa: BLE001
            return self.rclpy(type_name, raw)

    def odometry(self, type_name, raw):
        try:
            return _decode_odometry(raw)
        except Exception:  # noqa: BLE001
            m = self.rclpy(type_name, raw)
            p, o, v = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear
            from ..wire.messages import stamp_to_ns
            return stamp_to_ns(m.header.stamp), (p.x, p.y, p.z), (o.w, o.x, o.y, o.z), (v.x, v.y, v.z)


def _stamp(header):
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _kv(status):
    return {kv.key: kv.value for kv in status.values}


def _level(value):
    if isinstance(value, (bytes, bytearray)):
        return int(value[0]) if value else 0
    return int(value)


# ---------------------------------------------------------------------------- collecting

class _HeadGeometryCache:
    def __init__(self):
        self._cache = {}

    def get(self, frame_id, x, y, z):
        from ...adcp_processing import head_geometry_from_cells
        key = (frame_id, x.shape, x.tobytes(), y.tobytes(), z.tobytes())
        hit = self._cache.get(key, self)
        if hit is self:
            try:
                hit = head_geometry_from_cells(x, y, z)
            except ValueError:
                hit = None
            if len(self._cache) > 32:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = hit
        return hit


def collect(path, progress=None):
    """Read what the report needs from the bag at ``path``; returns the dict described in
    `wavebias_ros.report` (numpy arrays, no message objects)."""
    import numpy as np

    from ...adcp_processing import beam_to_instrument
    from .bagfile import BagReader
    from ..wire.pointcloud import read_cloud

    reader = BagReader(path)
    types = reader.topics()
    wanted = [t for t in TOPICS if t in types]
    counts = {t: reader.message_count([t]) for t in sorted(types)}
    total = max(sum(counts.get(t, 0) for t in wanted), 1)
    start_ns, end_ns = reader.time_range()
    if start_ns is None:                      # an empty bag: figures say what is missing
        start_ns = end_ns = 0
    dec = _Decoder()
    geo_cache = _HeadGeometryCache()

    pings = {}             # stamp -> (frame_id, orientation, v_head (nc, 3), cell z offsets (nc,))
    profiles = {t: {} for t in PROFILE_TOPICS}   # stamp -> (z, uv (nc, 2), valid, reference)
    bias = {}              # stamp -> (z, {comp: (nc, 2)}, valid)
    truth_bias = {}        # frame_id -> list of (z, {comp: (nc, 2)}, valid)
    spectra, truth_spectra, sea, truth_sea = [], [], [], []
    current = None
    series = {k: ([], []) for k in ('attitude', 'truth_attitude')}
    odom = {k: ([], [], []) for k in ('motion', 'motion_delayed', 'heave', 'truth_motion')}
    gps = ([], [])
    platform_velocity = ([], [])   # truth/platform_velocity (a manoeuvring platform's)
    diagnostics = {}
    done = 0
    for topic, type_name, t_ns, raw in reader.messages(wanted):
        done += 1
        if progress is not None and done % 2000 == 0:
            progress(done / total, 'reading')
        try:
            if type_name == _CLOUD:
                msg = dec.cloud(type_name, raw)
                stamp = _stamp(msg.header)
                if topic == topics.ADCP_PINGS:
                    c = read_cloud(msg, required=('x', 'y', 'z', 'velocity'))
                    g = geo_cache.get(msg.header.frame_id, c['x'], c['y'], c['z'])
                    if g is None:
                        continue
                    v, _err, ok = beam_to_instrument(np.asarray(c['velocity'], float), g.beam_vectors)
                    v[~ok] = np.nan
                    pings[stamp] = (msg.header.frame_id, g.orientation, v, g.vertical_offsets.mean(0))
                elif topic in PROFILE_TOPICS:
                    c = read_cloud(msg, required=('z', 'u', 'v'))
                    uv = np.stack([c['u'].ravel(), c['v'].ravel()], 1).astype(float)
                    valid = c['valid'].ravel() != 0 if 'valid' in c else np.all(np.isfinite(uv), 1)
                    ref = int(c['reference'].ravel()[0]) if 'reference' in c and c['reference'].size else 0
                    profiles[topic][stamp] = (c['z'].ravel().astype(float), uv, valid, ref)
                elif topic in (topics.PROFILE_BIAS, topics.TRUTH_BIAS):
                    c = read_cloud(msg, required=('z',))
                    comps = {}
                    for name in BIAS_COMPONENTS:
                        if f'{name}_u' in c and f'{name}_v' in c:
                            comps[name] = np.stack([c[f'{name}_u'].ravel(), c[f'{name}_v'].ravel()],
                                                   1).astype(float)
                    if 'total' not in comps:
                        continue
                    valid = c['valid'].ravel() != 0 if 'valid' in c else np.all(np.isfinite(comps['total']), 1)
                    entry = (c['z'].ravel().astype(float), comps, valid)
                    if topic == topics.TRUTH_BIAS:
                        truth_bias.setdefault(msg.header.frame_id, []).append(entry)
                    else:
                        bias[stamp] = entry
                elif topic in (topics.SPECTRUM, topics.TRUTH_SPECTRUM):
                    c = read_cloud(msg, required=('frequency',))
                    fields = {k: np.asarray(v, float).ravel() for k, v in c.items() if v.ndim == 2}
                    (spectra if topic == topics.SPECTRUM else truth_spectra).append((stamp, fields))
                elif topic == topics.TRUTH_CURRENT:
                    c = read_cloud(msg, required=('z', 'u', 'v'))
                    current = (c['z'].ravel().astype(float), c['u'].ravel().astype(float),
                               c['v'].ravel().astype(float))
            elif topic in (topics.ATTITUDE, topics.TRUTH_ATTITUDE):
                m = dec.imu(type_name, raw)
                o = m.orientation
                key = 'attitude' if topic == topics.ATTITUDE else 'truth_attitude'
                series[key][0].append(_stamp(m.header))
                series[key][1].append((o.w, o.x, o.y, o.z))
            elif topic in (topics.MOTION, topics.MOTION_DELAYED, topics.HEAVE, topics.TRUTH_MOTION):
                stamp, p, _q, v = dec.odometry(type_name, raw)
                key = topic.split('/')[1] if topic.startswith('wavebias/') else 'truth_motion'
                odom[key][0].append(stamp)
                odom[key][1].append(p)
                odom[key][2].append(v)
            elif topic == topics.GPS_VEL:
                m = dec.rclpy(type_name, raw)
                gps[0].append(_stamp(m.header))
                gps[1].append((m.twist.twist.linear.x, m.twist.twist.linear.y))
            elif topic == topics.TRUTH_PLATFORM_VELOCITY:
                m = dec.rclpy(type_name, raw)
                platform_velocity[0].append(_stamp(m.header))
                platform_velocity[1].append((m.twist.linear.x, m.twist.linear.y))
            elif topic in (topics.SEA_STATE, topics.TRUTH_SEA_STATE):
                m = dec.rclpy(type_name, raw)
                if m.status:
                    (sea if topic == topics.SEA_STATE else truth_sea).append((_stamp(m.header), _kv(m.status[0])))
            elif topic == topics.DIAGNOSTICS:
                m = dec.rclpy(type_name, raw)
                stamp = _stamp(m.header)
                for s in m.status:
                    d = diagnostics.setdefault(s.name, {'stamp_ns': [], 'level': [], 'message': [], 'values': []})
                    d['stamp_ns'].append(stamp)
                    d['level'].append(_level(s.level))
                    d['message'].append(s.message)
                    d['values'].append(_kv(s))
        except (ValueError, KeyError, IndexError, TypeError, AttributeError):
            continue          # a malformed message: left out of the report
    if progress is not None:
        progress(1.0, 'reading')

    def arr(stamps, *cols):
        if not stamps:
            return None
        order = np.argsort(np.asarray(stamps, np.int64), kind='stable')
        out = {'stamp_ns': np.asarray(stamps, np.int64)[order]}
        for name, c in cols:
            out[name] = np.asarray(c, float).reshape(len(stamps), -1)[order]
        return out

    data = {
        'bag': str(path), 'start_ns': start_ns, 'end_ns': end_ns, 'truncated': bool(reader.truncated),
        'counts': counts,
        'spectra': [{'stamp_ns': s, 'fields': f} for s, f in sorted(spectra, key=lambda x: x[0])],
        'truth_spectrum': ({'stamp_ns': truth_spectra[-1][0], 'fields': truth_spectra[-1][1]}
                           if truth_spectra else None),
        'sea_state': sorted(sea, key=lambda x: x[0]),
        'truth_sea_state': truth_sea[-1][1] if truth_sea else None,
        'truth_current': current,
        'attitude': arr(series['attitude'][0], ('q', series['attitude'][1])),
        'truth_attitude': arr(series['truth_attitude'][0], ('q', series['truth_attitude'][1])),
        'diagnostics': diagnostics,
    }
    for key in odom:
        st, p, v = odom[key]
        data[key] = arr(st, ('position', p), ('velocity', v))
    data['truth_platform_velocity'] = arr(platform_velocity[0], ('velocity', platform_velocity[1]))
    gps_arr = arr(gps[0], ('velocity', gps[1]))
    data['heads'] = _heads(pings, profiles, bias, truth_bias, data['attitude'], gps_arr)
    return data


def _heads(pings, profiles, bias, truth_bias, attitude, gps):
    """Group the pings' profiles by head: (head frame, number of cells)."""
    import numpy as np

    from ...rotations import matrix_from_quaternion

    att_p, bc_p = profiles[PROFILE_TOPICS[0]], profiles[PROFILE_TOPICS[1]]
    groups = {}
    for stamp, (z, uv, valid, ref) in att_p.items():
        if z.size == 0:
            continue
        ping = pings.get(stamp)
        if ping is not None and ping[2].shape[0] == z.size:
            frame, orientation = ping[0], ping[1]
        else:
            frame = 'head'
            orientation = 'up' if z.size > 1 and z[-1] > z[0] else 'down'
        groups.setdefault((frame, orientation, z.size), []).append(stamp)

    yaw_t = yaw = None
    if attitude is not None and attitude['stamp_ns'].size:
        R = matrix_from_quaternion(attitude['q'])
        yaw_t = attitude['stamp_ns'].astype(float)
        yaw = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))

    heads = []
    for (frame, orientation, nc), stamps in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        stamps = np.array(sorted(stamps), np.int64)
        n = stamps.size
        nan2 = np.full((n, nc, 2), np.nan)
        h = {'name': frame, 'orientation': orientation, 'stamp_ns': stamps,
             'z': np.full((n, nc), np.nan), 'attitude_corrected': nan2.copy(), 'bias_corrected': nan2.copy(),
             'att_valid': np.zeros((n, nc), bool), 'corr_valid': np.zeros((n, nc), bool),
             'reference': np.zeros(n, np.uint8), 'raw': nan2.copy(), 'z0': np.full(n, np.nan),
             'bias': {c: nan2.copy() for c in BIAS_COMPONENTS}, 'bias_valid': np.zeros((n, nc), bool)}
        for i, s in enumerate(stamps):
            z, uv, valid, ref = att_p[s]
            h['z'][i], h['attitude_corrected'][i], h['att_valid'][i], h['reference'][i] = z, uv, valid, ref
            b = bc_p.get(s)
            if b is not None and b[0].size == nc:
                h['bias_corrected'][i], h['corr_valid'][i] = b[1], b[2]
            b = bias.get(s)
            if b is not None and b[0].size == nc:
                for c in BIAS_COMPONENTS:
                    if c in b[1]:
                        h['bias'][c][i] = b[1][c]
                h['bias_valid'][i] = b[2]
            p = pings.get(s)
            if p is not None and p[2].shape[0] == nc:
                with np.errstate(invalid='ignore'):
                    h['z0'][i] = float(np.nanmean(z - p[3])) if np.isfinite(z).any() else np.nan
                if yaw is not None:       # raw: head frame -> ENU by the heading alone
                    psi = np.interp(float(s), yaw_t, yaw)
                    c_, s_ = np.cos(psi), np.sin(psi)
                    v = p[2]
                    h['raw'][i] = np.stack([c_ * v[:, 0] - s_ * v[:, 1], s_ * v[:, 0] + c_ * v[:, 1]], 1)
        if gps is not None and np.any(h['reference'] == 1):
            # absolute profiles: reference the raw profile to the ground too (GPS velocity)
            t = stamps.astype(float)
            g = np.stack([np.interp(t, gps['stamp_ns'].astype(float), gps['velocity'][:, k]) for k in (0, 1)], 1)
            h['raw'] += np.where((h['reference'] == 1)[:, None, None], g[:, None, :], 0.0)
        h['raw_reference'] = 'gps' if np.any(h['reference'] == 1) and gps is not None else 'relative'
        if not np.isfinite(h['raw']).any():
            h['raw'] = None
        tb = truth_bias.get(frame)
        if tb is None and len(truth_bias) == 1:
            tb = next(iter(truth_bias.values()))
        tb = [e for e in tb or () if e[0].size == nc]
        if tb:
            h['truth_bias_z'] = np.nanmean(np.array([e[0] for e in tb]), 0)
            h['truth_bias'] = {}
            for c in BIAS_COMPONENTS:
                rows = [np.where(e[2][:, None], e[1][c], np.nan) for e in tb if c in e[1]]
                if rows:
                    h['truth_bias'][c] = np.array(rows)
        else:
            h['truth_bias_z'] = h['truth_bias'] = None
        heads.append(h)
    return heads
