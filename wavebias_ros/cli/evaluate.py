"""``wavebias evaluate``: score a processed bag against its truth topics.

Per head (profiles grouped by their cell heights) and overall: the mean wave bias of the
attitude-corrected profile, the residual after bias correction (both against the true
relative current, `evaluation.relative_truth`), attitude and heave errors of the AHRS, Hs and
Tp errors of the spectrum. Profiles are averaged over the pings whose bias correction was
valid, the same pings for both.

The error budget (`evaluation.error_budget`, docs/correction.md "The error budget"): the
total error of the mean bias-corrected profile split into (a) the wave-bias residual, (b)
the attitude-induced error, (c) the sampling error (batch means) and (d) the prediction
error against the true sea, each with its uncertainty. (a) and (b) come from the
true-attitude twin of the same pings: each ping's attitude-corrected profile v (u, v, w)
turned with the true attitude instead of the AHRS's, ``v* = R_true R_ahrs^T v`` (the
mounting cancels; the beam -> head solution does not depend on the attitude, so this is the
ping processed with the true attitude, exactly, when ``bin_mapping`` is 'none'), R_ahrs the
``wavebias/attitude`` samples slerped at the ping as the node does, R_true the
``truth/attitude`` ones.
"""

import math

from ..ros.wire import topics

HELP = 'score a processed bag (wavebias process / replay --record) against its truth topics'

PROFILE_TOPICS = (topics.PROFILE_ATTITUDE_CORRECTED, topics.PROFILE_BIAS_CORRECTED)


def _attitude_lookups(d):
    """Two functions stamp_ns -> (3, 3) ENU <- body or None: the AHRS's attitude as the
    correction node interpolates it (its default gap and extrapolation limits), the truth's."""
    from ..adcp_processing import COVERED, AttitudeBuffer
    from ..ros.nodes.correction_processor import CorrectionProcessor

    par = CorrectionProcessor.PARAMETERS
    out = []
    for samples, gap, extra in ((d['q_all'], par['attitude_max_gap_s'].default,
                                 par['attitude_extrapolation_s'].default),
                                (d['q_truth_all'], 1.0, 0.0)):
        buf = AttitudeBuffer(keep_s=1e9, max_gap_s=gap, max_extrapolation_s=extra)
        for t, q in sorted(samples):
            try:
                buf.add(t, q)
            except ValueError:
                pass

        def look(stamp, buf=buf):
            s = buf.lookup(stamp)
            return s.rotation if s.status == COVERED else None
        out.append(look if len(buf) else None)
    return out


def true_attitude_twin(d, stamps, a, R_ahrs, R_true):
    """(n, n_cells, 2): the attitude-corrected (u, v) of the pings at ``stamps`` (``a``, with
    their w from ``d``) turned from the AHRS attitude to the true one, v* = R_true R_ahrs^T v;
    NaN where either attitude does not cover the ping."""
    import numpy as np
    a_true = np.full_like(a, np.nan)
    for i, st in enumerate(stamps):
        w = d['w'].get(st)
        Ra, Rt = R_ahrs(st), R_true(st)
        if w is None or Ra is None or Rt is None or w.size != a.shape[1]:
            continue
        v = np.column_stack([a[i], w])
        a_true[i] = (v @ (Rt @ Ra.T).T)[:, :2]
    return a_true


def _propulsion_of(d, stamps, truth_sea):
    """``truth_sea`` with the platform's through-the-water velocity of these pings: a
    manoeuvring platform's (truth/platform_velocity) averaged over the ping stamps -- its run
    mean would be another mean than the pings' --, else unchanged (a constant one)."""
    from ..evaluation import with_platform_velocity
    v = _platform_velocity_at(d, stamps)
    return truth_sea if v is None else with_platform_velocity(truth_sea, v)


def _platform_velocity_at(d, stamps):
    """(n, 2) a manoeuvring platform's through-the-water velocity at the ping stamps, or None."""
    from ..evaluation import platform_velocity_at
    pv = d.get('platform_velocity')
    if not pv:
        return None
    t, ve, vn = zip(*pv)
    return platform_velocity_at(t, list(zip(ve, vn)), stamps)


def _velocity_deviation(d, stamps):
    """(n, 1, 2) a manoeuvring platform's velocity at each ping minus its mean over the pings
    (None for a constant one). Added to the relative profiles it takes out the legs' +-u_p from
    the batch means (their means, and so every score, are unchanged), so that the standard
    errors measure the sampling of the current and the waves, not the track."""
    v = _platform_velocity_at(d, stamps)
    return None if v is None else (v - v.mean(0))[:, None, :]


def _budget(d, stamps, a, b, true_bias, truth, R_ahrs, R_true, block_s, deviation=None):
    """`evaluation.error_budget` of one head, or {'error': why not}; ``deviation``
    (`_velocity_deviation`) is added to the profiles after the true-attitude twin is made."""
    import numpy as np

    from ..evaluation import error_budget
    if R_ahrs is None or R_true is None:
        return {'error': 'no wavebias/attitude or truth/attitude in the bag: no true-attitude twin'}
    if d['referenced']:
        return {'error': 'GPS-referenced profiles: the true-attitude twin needs relative ones'}
    a_true = true_attitude_twin(d, stamps, a, R_ahrs, R_true)
    pred = np.full_like(a, np.nan)
    for i, st in enumerate(stamps):
        p = d['bias_at'].get(st)
        if p is not None and p.shape == a[i].shape:
            pred[i] = p
    if not np.isfinite(a_true).any():
        return {'error': 'no ping covered by both attitudes'}
    if deviation is not None:
        a, b, a_true = a + deviation, b + deviation, a_true + deviation
    try:   # the spectrum's window: the correlation time of the prediction (`error_budget`)
        window_s = float((d.get('sea') or {}).get('window_s', 'nan'))
    except ValueError:
        window_s = float('nan')
    return error_budget((stamps - stamps[0]) * 1e-9, a, b, a_true, pred, truth, true_bias, block_s,
                        prediction_block_s=window_s if window_s > 0 else None)


def combine_budgets(budgets):
    """The heads' budgets pooled: every RMS over the cells of all heads (cell-weighted)."""
    import numpy as np

    from ..evaluation import systematic_rms
    good = [b for b in budgets if 'error' not in b]
    if not good:
        return {'error': budgets[0].get('error', 'no budget') if budgets else 'no heads'}
    w = np.array([len(b['total']['mean']) for b in good], float)
    out = {'pings': int(sum(b['pings'] for b in good)), 'heads': len(good), 'block_s': good[0]['block_s']}

    def pool(vals):
        vals = np.array(vals, float)
        ok = np.isfinite(vals)
        return float(np.sqrt(np.sum(w[ok] * vals[ok] ** 2) / w[ok].sum())) if ok.any() else float('nan')
    for part in ('total', 'attitude', 'wave_residual', 'raw_bias', 'raw_wave_bias', 'prediction',
                 'realised_minus_theory', 'sampling'):
        if all(part in b for b in good):
            out[part] = dict(rms=pool([b[part]['rms'] for b in good]), se=pool([b[part]['se'] for b in good]))
            out[part]['systematic'] = systematic_rms(out[part]['rms'], out[part]['se'])
    if 'prediction' in out:
        out['prediction']['block_s'] = max(b['prediction'].get('block_s', 0.0) for b in good)
    rw, rb = out['raw_wave_bias']['rms'], out['raw_bias']['rms']
    out['wave_ratio'] = out['wave_residual']['rms'] / rw if rw > 0 else float('nan')
    out['total_ratio'] = out['total']['rms'] / rb if rb > 0 else float('nan')
    if 'prediction' in out:
        tb = pool([b['true_bias_rms'] for b in good])
        out['true_bias_rms'] = tb
        out['prediction_ratio'] = out['prediction']['rms'] / tb if tb > 0 else float('nan')
    return out


def budget_lines(bud, indent='    '):
    """The error budget as text lines (cm/s)."""
    if 'error' in bud:
        return [f"{indent}error budget: n/a ({bud['error']})"]

    def f(part):
        p = bud.get(part)
        if p is None:
            return 'n/a'
        se = f"{100 * p['se']:.2f}" if math.isfinite(p['se']) else 'n/a'
        return f"{100 * p['rms']:.2f} +- {se}"
    lines = [f"{indent}error budget (cm/s RMS over cells +- its batch-means SE; parts add per cell as vectors: "
             f"total = (a) + (b), (a) = realised - theory - (d)):",
             f"{indent}  total error of the bias-corrected mean {f('total')} "
             f"({100 * bud['total_ratio']:.0f}% of the {100 * bud['raw_bias']['rms']:.2f} uncorrected)",
             f"{indent}  (a) wave-bias residual (true-attitude twin, same pings) {f('wave_residual')} = "
             f"{100 * bud['wave_ratio']:.1f}% of the wave bias {100 * bud['raw_wave_bias']['rms']:.2f} "
             f"(beyond the sampling scatter: {100 * bud['wave_residual'].get('systematic', float('nan')):.2f})",
             f"{indent}  (b) attitude-induced (AHRS - true attitude, same pings) {f('attitude')}",
             f"{indent}  (c) sampling: SE of the mean, batch means of {bud.get('block_s', float('nan')):g} s "
             f"{100 * bud['sampling']['rms']:.2f} +- {100 * bud['sampling']['se']:.2f}"
             + (f" (pings taken as independent: {100 * bud['sampling']['iid']:.2f})" if 'iid' in bud['sampling'] else '')]
    if 'prediction' in bud:
        lines.append(f"{indent}  (d) prediction error (predicted - truth/bias) {f('prediction')} = "
                     f"{100 * bud['prediction_ratio']:.1f}% of the true bias {100 * bud['true_bias_rms']:.2f}; "
                     f"realised - theory (true attitude) {f('realised_minus_theory')}")
        pb = bud['prediction'].get('block_s')
        if pb:
            lines.append(f"{indent}      (d)'s SE from batch means of {pb:g} s, the spectrum's window over which the "
                         f"prediction is correlated" + (
                             ": a lower bound (waves that beat more slowly than the record offset every window "
                             "alike; docs/correction.md, 'What one record allows')"
                             if math.isfinite(bud['prediction']['se'])
                             else ': n/a, the record is shorter than three windows'))
    return lines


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
              topics.TRUTH_PLATFORM_VELOCITY,
              topics.ATTITUDE, topics.MOTION, topics.MOTION_DELAYED, topics.HEAVE, topics.SEA_STATE,
              topics.PROFILE_BIAS) + PROFILE_TOPICS
    reader = BagReader(path)
    types = reader.topics()
    data = {'current': None, 'truth_sea': None, 'sea': None, 'att': {}, 'att_truth': {},
            'heave': {}, 'heave_truth': {}, 'heave_delayed': {}, 'heave_adaptive': {}, 'profiles': {t: {} for t in PROFILE_TOPICS},
            'bias': {}, 'bias_truth': {}, 'bias_at': {}, 'q_all': [], 'q_truth_all': [], 'w': {},
            'referenced': 0, 'platform_velocity': []}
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
        elif topic == topics.TRUTH_PLATFORM_VELOCITY:
            data['platform_velocity'].append((t_msg, msg.twist.linear.x, msg.twist.linear.y))
        elif topic == topics.SEA_STATE and msg.status:
            data['sea'] = _kv(msg.status[0])
        elif topic in (topics.ATTITUDE, topics.TRUTH_ATTITUDE):
            o = msg.orientation
            if topic == topics.ATTITUDE and msg.orientation_covariance[0] == -1.0:
                continue  # the correction node ignores these too
            (data['q_all'] if topic == topics.ATTITUDE else data['q_truth_all']).append(
                (stamp_to_ns(msg.header.stamp), (o.x, o.y, o.z, o.w)))
            if late:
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
            if topic == topics.PROFILE_BIAS:
                data['bias_at'][stamp_to_ns(msg.header.stamp)] = uv
        elif topic in PROFILE_TOPICS:
            try:
                c = read_cloud(msg, required=('z', 'u', 'v', 'valid'))
            except ValueError:
                continue
            z = c['z'].ravel()
            uv = np.stack([c['u'].ravel(), c['v'].ravel()], 1).astype(float)
            uv[c['valid'].ravel() == 0] = np.nan
            stamp = stamp_to_ns(msg.header.stamp)
            data['profiles'][topic][stamp] = (z, uv)
            if topic == topics.PROFILE_ATTITUDE_CORRECTED and 'w' in c:
                data['w'][stamp] = c['w'].ravel().astype(float)
                if 'reference' in c and np.any(c['reference'].ravel() != 0):
                    data['referenced'] += 1
    data['truncated'] = reader.truncated
    data['t_first'] = t_first
    return data


def evaluate(path, skip_s=0.0, profiles_from_s=0.0):
    """Scores as a dict (see the module docstring). ``profiles_from_s``: score only the pings
    from that many seconds after the first message (by header stamps; the benchmark's scored
    span); by default every ping with a valid bias correction, as before."""
    import numpy as np

    from ..evaluation import (attitude_scores, batch_means_se, heave_scores, prediction_scores, profile_scores,
                              relative_truth, batch_block_s)

    d = collect(path, skip_s)
    out = {'bag': str(path)}
    if d['truth_sea'] is None or d['current'] is None:
        out['error'] = 'the bag has no truth topics (truth/current, truth/sea_state): nothing to score against'
        return out
    ts = {k: float(v) for k, v in d['truth_sea'].items()}
    R_ahrs, R_true = _attitude_lookups(d)

    att, bc = d['profiles'][PROFILE_TOPICS[0]], d['profiles'][PROFILE_TOPICS[1]]
    groups = {}
    t_from = d['t_first'] + int(profiles_from_s * 1e9) if d['t_first'] is not None else 0
    for stamp, (z, uv_b) in sorted(bc.items()):
        if stamp < t_from or stamp not in att or not np.isfinite(uv_b).any():
            continue
        key = tuple(np.round(z, 2))
        groups.setdefault(key, []).append((stamp, att[stamp][1], uv_b))
    heads = []
    for key, rows in sorted(groups.items(), key=lambda kv: -kv[0][0]):
        z = np.array(key)
        stamps = np.array([r[0] for r in rows])
        a = np.array([r[1] for r in rows])
        b = np.array([r[2] for r in rows])
        both = np.isfinite(a) & np.isfinite(b)
        a, b = np.where(both, a, np.nan), np.where(both, b, np.nan)
        truth = relative_truth(z, d['current'], _propulsion_of(d, stamps, ts))
        dev = _velocity_deviation(d, stamps)
        with np.errstate(all='ignore'):
            t_s = (stamps - stamps[0]) * 1e-9
            block = batch_block_s(t_s[-1])
            se, _ = batch_means_se(t_s, b if dev is None else b + dev, block)
        sc = profile_scores(z, np.nanmean(a, 0), np.nanmean(b, 0), truth, se)
        sc['pings'] = len(rows)
        pred, true_bias = d['bias'].get(key), d['bias_truth'].get(key)
        tm = None
        if pred and true_bias:
            with np.errstate(all='ignore'):
                pm = np.nanmean(np.array(pred), 0)
                tm = np.nanmean(np.array(true_bias), 0)
            sc.update(prediction_scores(pm, tm))
        sc['budget'] = _budget(d, stamps, a, b, tm, truth, R_ahrs, R_true, block, dev)
        heads.append(sc)
    out['profiles'] = heads
    if heads:
        w = np.array([h['cells'] for h in heads], float)
        out['rms_bias'] = float(np.sqrt(np.sum(w * np.array([h['rms_bias'] for h in heads]) ** 2) / w.sum()))
        out['rms_residual'] = float(np.sqrt(np.sum(w * np.array([h['rms_residual'] for h in heads]) ** 2) / w.sum()))
        out['ratio'] = out['rms_residual'] / out['rms_bias'] if out['rms_bias'] > 0 else float('nan')
    if heads:
        out['budget'] = combine_budgets([h['budget'] for h in heads])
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
            hs_std = float(sea.get('hs_std_m', 'nan'))
        except ValueError:
            hs = tp = hs_std = float('nan')
        out['sea_state'] = dict(hs_m=hs, hs_std_m=hs_std, hs_true_m=ts.get('hs_m'),
                                hs_error_percent=100 * (hs / ts['hs_m'] - 1),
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
                     f"({100 * h['ratio']:.0f}% left; sampling SE {100 * h.get('rms_standard_error', float('nan')):.2f} "
                     "cm/s, batch means)")
        if 'prediction_error_rms' in h:
            lines.append(f"    predicted bias vs the true sea's bias: {100 * h['prediction_error_rms']:.2f} cm/s RMS error "
                         f"on {100 * h['true_bias_rms']:.2f} cm/s")
        if 'budget' in h and len(r.get('profiles', [])) > 1:
            lines.extend(budget_lines(h['budget'], '    '))
    if 'rms_bias' in r:
        lines.append(f"  overall: wave bias {100 * r['rms_bias']:.2f} cm/s, residual {100 * r['rms_residual']:.2f} cm/s, "
                     f"{100 * (1 - r['ratio']):.0f}% of the wave bias removed")
    if 'budget' in r:
        lines.extend(budget_lines(r['budget'], '  '))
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
        # the last estimate, with the spectrum node's jackknife SE of its window (hs_std_m)
        sd = s.get('hs_std_m', float('nan'))
        pm = f" +- {sd:.2f}" if math.isfinite(sd) and sd > 0 else ''
        off = (f", {abs(s['hs_m'] - s['hs_true_m']) / sd:.1f} SE" if pm and math.isfinite(s['hs_m']) else '')
        lines.append(f"  sea state (last estimate): Hs {s['hs_m']:.2f}{pm} m (true {s['hs_true_m']:.2f}, "
                     f"{s['hs_error_percent']:+.1f}%{off}), Tp {s['tp_s']:.1f} s (true {s['tp_true_s']:.1f})")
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
