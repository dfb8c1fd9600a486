"""``wavebias evaluate``: score a processed bag against its truth topics.

Per head (profiles grouped by their cell heights) and overall: the mean wave bias of the
attitude-corrected profile, the residual after bias correction (both against the true
Eulerian current, docs/interfaces.md), attitude and heave errors of the AHRS, Hs and Tp
errors of the spectrum. Profiles are averaged over the pings whose bias correction was
valid, the same pings for both.
"""

from ..ros.wire import topics

HELP = 'score a processed bag (wavebias process / replay --record) against its truth topics'

PROFILE_TOPICS = (topics.PROFILE_ATTITUDE_CORRECTED, topics.PROFILE_BIAS_CORRECTED)


def add_arguments(parser):
    parser.add_argument('bag', metavar='OUT.mcap', help='a bag with outputs and truth topics')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--skip', type=float, default=0.0, metavar='S',
                        help='ignore the first S seconds of the data, by header stamps (AHRS convergence)')


def _kv(status):
    return {kv.key: kv.value for kv in status.values}


def collect(path, skip_s=0.0):
    """Read what `evaluate` needs from a bag; returns a dict of arrays."""
    import numpy as np
    from rclpy.serialization import deserialize_message

    from ..ros.bag.bagfile import BagReader
    from ..ros.wire.messages import get_message, stamp_to_ns
    from ..ros.wire.pointcloud import read_cloud

    wanted = (topics.TRUTH_CURRENT, topics.TRUTH_SEA_STATE, topics.TRUTH_ATTITUDE, topics.TRUTH_MOTION, topics.TRUTH_BIAS,
              topics.ATTITUDE, topics.MOTION, topics.MOTION_DELAYED, topics.HEAVE, topics.SEA_STATE,
              topics.PROFILE_BIAS) + PROFILE_TOPICS
    reader = BagReader(path)
    types = reader.topics()
    data = {'current': None, 'truth_sea': None, 'sea': None, 'att': {}, 'att_truth': {},
            'heave': {}, 'heave_truth': {}, 'heave_delayed': {}, 'heave_adaptive': {}, 'profiles': {t: {} for t in PROFILE_TOPICS},
            'bias': {}, 'bias_truth': {}}
    t_first = None
    for topic, type_name, t_ns, raw in reader.messages([t for t in wanted if t in types]):
        msg = deserialize_message(raw, get_message(type_name))
        # by header stamps, the data's own time: a live recording's log times are receive times
        # on the wall clock, which a replay at 10x (or slower, on a slow machine) compresses
        header = getattr(msg, 'header', None)
        t_msg = stamp_to_ns(header.stamp) if header is not None else t_ns
        if t_first is None:
            t_first = t_msg
        late = (t_msg - t_first) >= skip_s * 1e9
        if topic == topics.TRUTH_CURRENT and data['current'] is None:
            c = read_cloud(msg, required=('z', 'u', 'v'))
            data['current'] = (c['z'].ravel().astype(float), c['u'].ravel().astype(float),
                               c['v'].ravel().astype(float))
        elif topic == topics.TRUTH_SEA_STATE and data['truth_sea'] is None and msg.status:
            data['truth_sea'] = _kv(msg.status[0])
        elif topic == topics.SEA_STATE and msg.status:
            data['sea'] = _kv(msg.status[0])
        elif topic in (topics.ATTITUDE, topics.TRUTH_ATTITUDE) and late:
            o = msg.orientation
            key = 'att' if topic == topics.ATTITUDE else 'att_truth'
            data[key][stamp_to_ns(msg.header.stamp)] = (o.w, o.x, o.y, o.z)
        elif topic == topics.MOTION_DELAYED and late:
            data['heave_delayed'][stamp_to_ns(msg.header.stamp)] = msg.pose.pose.position.z
        elif topic == topics.HEAVE and late:
            data['heave_adaptive'][stamp_to_ns(msg.header.stamp)] = msg.pose.pose.position.z
        elif topic in (topics.MOTION, topics.TRUTH_MOTION) and late:
            key = 'heave' if topic == topics.MOTION else 'heave_truth'
            data[key][stamp_to_ns(msg.header.stamp)] = msg.pose.pose.position.z
        elif topic in (topics.PROFILE_BIAS, topics.TRUTH_BIAS):
            try:
                c = read_cloud(msg, required=('z', 'total_u', 'total_v', 'valid'))
            except ValueError:
                continue
            z = c['z'].ravel()
            uv = np.stack([c['total_u'].ravel(), c['total_v'].ravel()], 1).astype(float)
            uv[c['valid'].ravel() == 0] = np.nan
            key = tuple(np.round(z, 2))
            target = data['bias'] if topic == topics.PROFILE_BIAS else data['bias_truth']
            target.setdefault(key, []).append(uv)
        elif topic in PROFILE_TOPICS:
            try:
                c = read_cloud(msg, required=('z', 'u', 'v', 'valid'))
            except ValueError:
                continue
            z = c['z'].ravel()
            uv = np.stack([c['u'].ravel(), c['v'].ravel()], 1).astype(float)
            uv[c['valid'].ravel() == 0] = np.nan
            data['profiles'][topic][stamp_to_ns(msg.header.stamp)] = (z, uv)
    data['truncated'] = reader.truncated
    return data


def evaluate(path, skip_s=0.0):
    """Scores as a dict (see the module docstring)."""
    import numpy as np

    from ..evaluation import attitude_scores, heave_scores, prediction_scores, profile_scores

    d = collect(path, skip_s)
    out = {'bag': str(path)}
    if d['truth_sea'] is None or d['current'] is None:
        out['error'] = 'the bag has no truth topics (truth/current, truth/sea_state): nothing to score against'
        return out
    ts = {k: float(v) for k, v in d['truth_sea'].items()}
    zc, uc, vc = d['current']
    z0 = -ts.get('platform_depth_m', 0.0)
    up = np.array([ts.get('propulsion_east_mps', 0.0), ts.get('propulsion_north_mps', 0.0)])
    cur0 = np.array([np.interp(z0, zc, uc), np.interp(z0, zc, vc)])

    att, bc = d['profiles'][PROFILE_TOPICS[0]], d['profiles'][PROFILE_TOPICS[1]]
    groups = {}
    for stamp, (z, uv_b) in bc.items():
        if stamp not in att or not np.isfinite(uv_b).any():
            continue
        key = tuple(np.round(z, 2))
        groups.setdefault(key, []).append((att[stamp][1], uv_b))
    heads = []
    for key, pairs in sorted(groups.items(), key=lambda kv: -kv[0][0]):
        z = np.array(key)
        a = np.array([p[0] for p in pairs])
        b = np.array([p[1] for p in pairs])
        both = np.isfinite(a) & np.isfinite(b)
        a, b = np.where(both, a, np.nan), np.where(both, b, np.nan)
        truth = np.stack([np.interp(z, zc, uc), np.interp(z, zc, vc)], 1) - cur0 - up
        n = np.sum(np.isfinite(a[..., 0]), 0)
        se = np.nanstd(a, 0) / np.sqrt(np.maximum(n, 1))[:, None]
        sc = profile_scores(z, np.nanmean(a, 0), np.nanmean(b, 0), truth, se)
        sc['pings'] = len(pairs)
        pred, true_bias = d['bias'].get(key), d['bias_truth'].get(key)
        if pred and true_bias:
            with np.errstate(all='ignore'):
                pm = np.nanmean(np.array(pred), 0)
                tm = np.nanmean(np.array(true_bias), 0)
            sc.update(prediction_scores(pm, tm))
        heads.append(sc)
    out['profiles'] = heads
    if heads:
        w = np.array([h['cells'] for h in heads], float)
        out['rms_bias'] = float(np.sqrt(np.sum(w * np.array([h['rms_bias'] for h in heads]) ** 2) / w.sum()))
        out['rms_residual'] = float(np.sqrt(np.sum(w * np.array([h['rms_residual'] for h in heads]) ** 2) / w.sum()))
        out['ratio'] = out['rms_residual'] / out['rms_bias'] if out['rms_bias'] > 0 else float('nan')
    common = sorted(set(d['att']) & set(d['att_truth']))
    if common:
        out['attitude'] = attitude_scores(np.array([d['att'][k] for k in common]),
                                          np.array([d['att_truth'][k] for k in common]))
    for key in ('heave', 'heave_adaptive'):
        common = sorted(set(d[key]) & set(d['heave_truth']))
        if common:
            out[key] = heave_scores(np.array([d[key][k] for k in common]),
                                    np.array([d['heave_truth'][k] for k in common]))
    if d['heave_delayed'] and len(d['heave_truth']) > 1:
        # the delayed samples' stamps need not be truth stamps: the truth is interpolated
        tt = np.array(sorted(d['heave_truth']))
        zt = np.array([d['heave_truth'][k] for k in tt])
        td = np.array(sorted(k for k in d['heave_delayed'] if tt[0] <= k <= tt[-1]))
        if td.size:
            out['heave_delayed'] = heave_scores(np.array([d['heave_delayed'][k] for k in td]),
                                                np.interp(td.astype(float), tt.astype(float), zt))
    if d['sea']:
        sea = d['sea']
        try:
            hs, tp = float(sea.get('hs_m', 'nan')), float(sea.get('tp_s', 'nan'))
        except ValueError:
            hs = tp = float('nan')
        out['sea_state'] = dict(hs_m=hs, hs_true_m=ts.get('hs_m'), hs_error_percent=100 * (hs / ts['hs_m'] - 1),
                                tp_s=tp, tp_true_s=ts.get('tp_s'), tp_error_s=tp - ts.get('tp_s', float('nan')))
    out['truncated_input'] = bool(d['truncated'])
    return out


def format_summary(r):
    lines = [f"wavebias evaluate: {r['bag']}"]
    if 'error' in r:
        return '\n'.join(lines + ['  ' + r['error']])
    for h in r.get('profiles', []):
        lines.append(f"  head z {h['z'][0]:.1f}..{h['z'][-1]:.1f} m, {h['pings']} pings: mean wave bias "
                     f"{100 * h['rms_bias']:.2f} cm/s (RMS over {h['cells']} cells) -> residual "
                     f"{100 * h['rms_residual']:.2f} cm/s after bias correction "
                     f"({100 * h['ratio']:.0f}% left; noise floor {100 * h.get('rms_standard_error', float('nan')):.2f} cm/s)")
        if 'prediction_error_rms' in h:
            lines.append(f"    predicted bias vs the true sea's bias: {100 * h['prediction_error_rms']:.2f} cm/s RMS error "
                         f"on {100 * h['true_bias_rms']:.2f} cm/s")
    if 'rms_bias' in r:
        lines.append(f"  overall: wave bias {100 * r['rms_bias']:.2f} cm/s, residual {100 * r['rms_residual']:.2f} cm/s, "
                     f"{100 * (1 - r['ratio']):.0f}% of the wave bias removed")
    if 'attitude' in r:
        a = r['attitude']
        lines.append(f"  attitude: roll {a['roll_rms_deg']:.3f} deg, pitch {a['pitch_rms_deg']:.3f} deg, "
                     f"heading {a['heading_rms_deg']:.2f} deg RMS error")
    for key, label in (('heave', 'heave'), ('heave_adaptive', 'heave, adaptive (wavebias/heave)'),
                       ('heave_delayed', 'heave, delayed')):
        if key in r:
            h = r[key]
            lines.append(f"  {label}: {100 * h['heave_rms_m']:.1f} cm RMS error ({h['heave_rms_percent']:.1f}% of "
                         f"{100 * h['heave_std_m']:.0f} cm std)")
    if 'sea_state' in r:
        s = r['sea_state']
        lines.append(f"  sea state: Hs {s['hs_m']:.2f} m (true {s['hs_true_m']:.2f}, {s['hs_error_percent']:+.1f}%), "
                     f"Tp {s['tp_s']:.1f} s (true {s['tp_true_s']:.1f})")
    if r.get('truncated_input'):
        lines.append('  warning: the bag is truncated')
    return '\n'.join(lines)


def run(args):
    import json
    import sys

    from ..ros.bag.bagfile import BagError

    try:
        r = evaluate(args.bag, args.skip)
    except BagError as exc:
        print(f'wavebias evaluate: error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r, indent=1, default=float))
    else:
        print(format_summary(r))
    return 1 if 'error' in r else 0
