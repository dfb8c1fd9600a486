"""The figures and the HTML page of ``wavebias report`` (no ROS: numpy arrays in, files out).

`make_report(data, outdir)` writes six PNG figures, ``report.html`` (one self-contained
page: the figures embedded as base64 data URIs, inline CSS, no external resources) and
``report.json`` (the summary numbers). ``data`` is the dict that
`wavebias_ros.ros.bag.processed.collect` reads from a processed bag:

* ``bag``, ``start_ns``, ``end_ns``, ``truncated``, ``counts`` ({topic: messages});
* ``heads``: one dict per ADCP head: ``name``, ``orientation`` ('up' / 'down'),
  ``stamp_ns`` (n,), ``z`` (n, nc) m, ``z0`` (n,) the head's own z, ``attitude_corrected``,
  ``bias_corrected``, ``raw`` (n, nc, 2) u, v m/s (``raw`` may be None), ``att_valid``,
  ``corr_valid``, ``bias_valid`` (n, nc) bool, ``reference`` (n,) 0 relative / 1 absolute,
  ``raw_reference``, ``bias`` {motion, sweep, rotation, total: (n, nc, 2)}, ``truth_bias``
  ({component: (m, nc, 2)} or None) and ``truth_bias_z`` (nc,);
* ``spectra``: list of {``stamp_ns``, ``fields``: {name: (nf,)}}; ``truth_spectrum`` (one
  such dict or None). Fields are used by name: ``frequency`` and ``energy`` are needed;
  ``direction`` and ``spread`` are computed from ``a1``, ``b1`` when missing; ``check``,
  ``a2``, ``b2``, ``energy_std`` are optional; any other field is listed and otherwise ignored;
* ``sea_state``: list of (stamp_ns, {key: str}); ``truth_sea_state`` {key: str} or None;
* ``truth_current``: (z, u, v) or None;
* ``attitude``, ``truth_attitude``: {``stamp_ns``, ``q`` (n, 4) w, x, y, z} or None;
  ``motion``, ``motion_delayed``, ``heave`` (wavebias/heave), ``truth_motion``: {``stamp_ns``, ``position`` (n, 3),
  ``velocity`` (n, 3)} or None; ``truth_platform_velocity`` (truth/platform_velocity, a
  manoeuvring platform's): {``stamp_ns``, ``velocity`` (n, 2)} or None;
* ``diagnostics``: {status name: {``stamp_ns``, ``level``, ``message``, ``values`` (list
  of {key: str})}}.

The scores are those of ``wavebias evaluate`` (`wavebias_ros.evaluation`): profiles averaged
over the pings whose bias correction is valid, cells where both profiles are valid; the
truth of a relative profile is the current minus the current at the platform's depth minus
its propulsion velocity, of an absolute (GPS-referenced) one the current itself (evaluate
uses the relative truth for both). Attitude and heave are scored after the AHRS's reported
convergence time unless ``skip_s`` is given.

The directional distribution D(f, theta) is rebuilt from a1, b1, a2, b2 by the core's
`wave_spectrum.directional_distribution` (default ``'mem'``, Shannon's maximum entropy as
the spectrum node uses it; ``'mem_lk'`` is Lygre & Krogstad 1986, which splits a single
peak in two); the figure compares the methods at the peak frequency. Directions follow
the NDBC convention of docs/interfaces.md: where the waves come FROM, clockwise from North.

matplotlib is used through its object-oriented API with the Agg canvas only (never
pyplot), so the calling process's backend is not touched.
"""
import base64
import datetime
import html
import json
import math
import os

import numpy as np

from .evaluation import (batch_block_s, batch_means_se, platform_velocity_at, relative_truth,
                         with_platform_velocity)
from .plotting import COLOURS, LABELS

__all__ = ['summarize', 'make_report', 'FIGURES', 'DIRECTIONAL_LABELS']

# figure file -> title, in the order of the page (captions: CAPTIONS)
FIGURES = {
    'bias_profiles.png': 'Wave-induced bias components against depth',
    'mean_profiles.png': 'Mean current profiles',
    'spectrum.png': 'Wave spectrum',
    'directional.png': 'Directional distribution',
    'motion.png': 'Attitude and heave',
    'diagnostics.png': 'Diagnostics over time',
}
PROFILE_COLOURS = {'raw': '0.55', 'attitude_corrected': '#e6550d', 'bias_corrected': '#3182bd',
                   'truth': 'black'}
SERIES_COLOURS = {'estimate': '#3182bd', 'delayed': '#e6550d', 'adaptive': '#31a354', 'truth': 'black'}
LEVEL_COLOURS = {0: '#4daf4a', 1: '#ff9f1c', 2: '#e41a1c', 3: '0.6'}
LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
DEG = '\N{DEGREE SIGN}'
DIRECTIONAL_LABELS = {
    'mem': 'maximum entropy, Shannon (Kobune & Hashimoto 1986)',
    'mem_lk': 'maximum entropy, Burg (Lygre & Krogstad 1986)',
    'dfm': 'weighted direct Fourier method (Longuet-Higgins et al. 1963)',
    'cos2s': 'cos-2s fitted to a1, b1',
}


# ============================================================================ helpers

def _f(value, default=float('nan')):
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def _ok(x):
    return x is not None and np.isfinite(x)


def _fmt(x, spec='.2f', unit=''):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return '–'
    return f'{x:{spec}}{unit}'


def _new_figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path, dpi):
    fig.savefig(path, dpi=dpi, format='png')
    return path


def _placeholder(path, title, text, dpi):
    fig = _new_figure(8, 3)
    fig.text(0.5, 0.62, title, ha='center', va='center', fontsize=13, weight='bold')
    fig.text(0.5, 0.4, text, ha='center', va='center', fontsize=10, color='0.3', wrap=True)
    return _save(fig, path, dpi)


def _minutes(stamps, start_ns):
    return (np.asarray(stamps, np.int64) - int(start_ns)) / 60e9


def _sea_values(data):
    """(estimated sea state of the last estimate, truth) as dicts of floats."""
    est = {k: _f(v) for k, v in data['sea_state'][-1][1].items()} if data.get('sea_state') else {}
    tru = {k: _f(v) for k, v in (data.get('truth_sea_state') or {}).items()}
    return est, tru


def _wavenumber_peak(tp):
    if not _ok(tp) or tp <= 0:
        return None
    from .dispersion import wavenumber
    return float(wavenumber(2.0 * np.pi / tp, None))


def _spectrum_fields(spec):
    """frequency, energy, direction, spread, check (None where missing), a1..b2 (None where
    missing) and the names of the other fields, from a spectrum dict."""
    from .wave_spectrum import fourier_direction
    f = {k: np.asarray(v, float).ravel() for k, v in spec['fields'].items()}
    if 'frequency' not in f:
        return None
    n = f['frequency'].size
    f = {k: v for k, v in f.items() if v.size == n}
    out = {'frequency': f['frequency'], 'energy': f.get('energy')}
    for k in ('a1', 'b1', 'a2', 'b2', 'check', 'energy_std'):
        out[k] = f.get(k)
    d, s = f.get('direction'), f.get('spread')
    if (d is None or s is None) and out['a1'] is not None and out['b1'] is not None:
        d2, s2 = fourier_direction(out['a1'], out['b1'])
        d = d2 if d is None else d
        s = s2 if s is None else s
    out['direction'], out['spread'] = d, s
    known = {'frequency', 'energy', 'a1', 'b1', 'a2', 'b2', 'direction', 'spread', 'check', 'energy_std'}
    out['other'] = sorted(k for k in f if k not in known)
    return out


def _truth_profile(head, data, z, stamps=None):
    """(n_cells, 2) truth for the head's mean profile, or None: relative or absolute by the
    reference the head's profiles carry (most of them). A manoeuvring platform's propulsion
    (truth/platform_velocity) is its mean over the head's averaged pings ``stamps``, as
    `wavebias evaluate` takes it, not the run's mean."""
    cur = data.get('truth_current')
    if cur is None:
        return None
    zc, uc, vc = (np.asarray(x, float) for x in cur)
    o = np.argsort(zc)
    zc, uc, vc = zc[o], uc[o], vc[o]
    truth = np.stack([np.interp(z, zc, uc), np.interp(z, zc, vc)], 1)
    if _absolute(head):
        return truth
    ts = {k: _f(v, 0.0) for k, v in (data.get('truth_sea_state') or {}).items()}
    if 'platform_depth_m' not in ts and np.isfinite(head['z0']).any():
        ts['platform_depth_m'] = -float(np.nanmean(head['z0']))
    pv = data.get('truth_platform_velocity')
    if pv is not None and stamps is not None and len(stamps):
        ts = with_platform_velocity(ts, platform_velocity_at(pv['stamp_ns'], pv['velocity'], stamps))
    return relative_truth(z, (zc, uc, vc), ts)


def _absolute(head):
    ref = np.asarray(head['reference'])
    return bool(ref.size and np.mean(ref == 1) > 0.5)


def _head_means(head, data):
    """Time means of one head's profiles over the pings whose bias correction is valid
    (those with a valid attitude-corrected cell when none is)."""
    n, nc = head['z'].shape
    corr = np.asarray(head['corr_valid']) & np.all(np.isfinite(head['bias_corrected']), 2)
    att_ok = np.asarray(head['att_valid']) & np.all(np.isfinite(head['attitude_corrected']), 2)
    sel = corr.any(1)
    corrected = bool(sel.any())
    if not corrected:
        sel = att_ok.any(1)
    out = {'pings': int(n), 'averaged': int(sel.sum()), 'corrected': corrected, 'cells': nc}
    with np.errstate(all='ignore'):
        z = np.nanmean(head['z'][sel], 0) if sel.any() else np.nanmean(head['z'], 0)
        a = np.where(att_ok[sel][..., None], head['attitude_corrected'][sel], np.nan)
        b = np.where(corr[sel][..., None], head['bias_corrected'][sel], np.nan)
        if corrected:
            both = np.isfinite(a) & np.isfinite(b)
            a, b = np.where(both, a, np.nan), np.where(both, b, np.nan)
        out['z'] = z
        out['attitude_corrected'] = np.nanmean(a, 0)
        out['bias_corrected'] = np.nanmean(b, 0)
        # the sampling error of the mean: batch means (as wavebias evaluate), not the pings taken
        # as independent, which the wave orbital velocities are not
        st = (np.asarray(head['stamp_ns'])[sel] - (head['stamp_ns'][sel][0] if sel.any() else 0)) * 1e-9
        out['standard_error'] = batch_means_se(st, b if corrected else a,
                                               batch_block_s(st[-1] if st.size else 0.0))[0]
        out['raw'] = np.nanmean(head['raw'][sel], 0) if head.get('raw') is not None else None
        bv = np.asarray(head['bias_valid'])[sel]
        out['bias'] = {c: np.nanmean(np.where(bv[..., None], v[sel], np.nan), 0)
                       for c, v in head['bias'].items()}
        out['bias_pings'] = int(bv.any(1).sum())
        tb = head.get('truth_bias')
        out['truth_bias'] = {c: np.nanmean(v, 0) for c, v in tb.items()} if tb else None
        out['z0'] = float(np.nanmean(head['z0'])) if np.isfinite(head['z0']).any() else float('nan')
    out['truth'] = _truth_profile(head, data, z, np.asarray(head['stamp_ns'])[sel])
    out['absolute'] = _absolute(head)
    return out


# ============================================================================ summary

def _auto_skip(data):
    """(seconds, why): the AHRS's convergence time from wavebias/diagnostics, else 0."""
    for name, d in (data.get('diagnostics') or {}).items():
        if name.endswith('ahrs_node'):
            v = np.array([_f(x.get('convergence_time_s')) for x in d['values']])
            if np.isfinite(v).any():
                return float(np.nanmax(v)), 'AHRS convergence time (wavebias/diagnostics)'
    return 0.0, 'no AHRS convergence time in the bag'


def summarize(data, skip_s=None, means=None):
    """The report's numbers (as `wavebias evaluate` computes them, plus the sea state, the
    bag's contents and the nodes' final counts), JSON-ready. Attitude and heave are scored
    after ``skip_s`` seconds (None: after the AHRS's own convergence time, `_auto_skip`)."""
    from .evaluation import attitude_scores, heave_scores, prediction_scores, profile_scores

    start, end = data.get('start_ns'), data.get('end_ns')
    out = {'bag': data.get('bag'), 'truncated': bool(data.get('truncated')),
           'duration_s': (end - start) / 1e9 if start is not None and end is not None else None,
           'start_utc': (datetime.datetime.fromtimestamp(start / 1e9, datetime.timezone.utc)
                         .strftime('%Y-%m-%d %H:%M:%S UTC') if start is not None else None),
           'counts': dict(data.get('counts') or {})}
    est, tru = _sea_values(data)
    sea = {'estimates': len(data.get('spectra') or []),
           'hs_m': est.get('hs_m'), 'tp_s': est.get('tp_s'), 'peak_direction_deg': est.get('peak_direction_deg'),
           'mean_direction_deg': est.get('mean_direction_deg'), 'spread_deg': est.get('spread_deg'),
           'quality': est.get('quality'), 'check_factor': est.get('check_factor'),
           'gamma': data['sea_state'][-1][1].get('gamma') if data.get('sea_state') else None,
           'gamma_source': data['sea_state'][-1][1].get('gamma_source') if data.get('sea_state') else None,
           'flags': data['sea_state'][-1][1].get('flags') if data.get('sea_state') else None,
           'stokes_surface_mps': (float(np.hypot(est['stokes_surface_east_mps'], est['stokes_surface_north_mps']))
                                  if 'stokes_surface_east_mps' in est else None)}
    if tru:
        sea.update(hs_true_m=tru.get('hs_m'), tp_true_s=tru.get('tp_s'),
                   mean_direction_true_deg=tru.get('mean_direction_deg'), spread_true_deg=tru.get('spread_deg'),
                   stokes_surface_true_mps=(float(np.hypot(tru['stokes_surface_east_mps'],
                                                           tru['stokes_surface_north_mps']))
                                            if 'stokes_surface_east_mps' in tru else None))
        if _ok(sea['hs_m']) and _ok(tru.get('hs_m')) and tru['hs_m'] > 0:
            sea['hs_error_percent'] = 100.0 * (sea['hs_m'] / tru['hs_m'] - 1.0)
        if _ok(sea['tp_s']) and _ok(tru.get('tp_s')):
            sea['tp_error_s'] = sea['tp_s'] - tru['tp_s']
    out['sea_state'] = sea

    if means is None:
        means = [_head_means(h, data) for h in data.get('heads', [])]
    heads = []
    for h, m in zip(data.get('heads', []), means):
        s = {'name': h['name'], 'orientation': h['orientation'], 'cells': m['cells'], 'pings': m['pings'],
             'pings_averaged': m['averaged'], 'bias_corrected': m['corrected'],
             'reference': 'absolute' if m['absolute'] else 'relative',
             'z_top': float(np.nanmax(m['z'])) if np.isfinite(m['z']).any() else None,
             'z_bottom': float(np.nanmin(m['z'])) if np.isfinite(m['z']).any() else None,
             'z_head': m['z0'] if math.isfinite(m['z0']) else None}
        tot = m['bias'].get('total')
        if tot is not None and np.isfinite(tot).any():
            ok = np.all(np.isfinite(tot), 1)
            s['predicted_bias_rms'] = float(np.sqrt(np.mean(np.sum(tot[ok] ** 2, 1))))
        if m['truth'] is not None and m['corrected']:
            sc = profile_scores(m['z'], m['attitude_corrected'], m['bias_corrected'], m['truth'],
                                m['standard_error'])
            s.update(rms_bias=sc['rms_bias'], rms_residual=sc['rms_residual'], ratio=sc['ratio'],
                     scored_cells=sc['cells'], rms_standard_error=sc.get('rms_standard_error'))
        if m['truth_bias'] is not None and tot is not None:
            s.update(prediction_scores(tot, m['truth_bias'].get('total')))
        heads.append(s)
    out['heads'] = heads
    scored = [h for h in heads if _ok(h.get('rms_bias')) and h.get('scored_cells')]
    if scored:
        w = np.array([h['scored_cells'] for h in scored], float)
        rb = float(np.sqrt(np.sum(w * np.array([h['rms_bias'] for h in scored]) ** 2) / w.sum()))
        rr = float(np.sqrt(np.sum(w * np.array([h['rms_residual'] for h in scored]) ** 2) / w.sum()))
        out['overall'] = {'rms_bias': rb, 'rms_residual': rr, 'ratio': rr / rb if rb > 0 else float('nan')}

    if skip_s is None:
        skip_s, out['score_skip_source'] = _auto_skip(data)
    else:
        out['score_skip_source'] = '--skip'
    out['score_skip_s'] = float(skip_s)
    skip_ns = int(skip_s * 1e9) + (start or 0)
    att, att_t = data.get('attitude'), data.get('truth_attitude')
    if att is not None and att_t is not None:
        common, ia, it = np.intersect1d(att['stamp_ns'], att_t['stamp_ns'], return_indices=True)
        keep = common >= skip_ns
        if keep.any():
            out['attitude'] = attitude_scores(att['q'][ia[keep]], att_t['q'][it[keep]])
    mt = data.get('truth_motion')
    for key, name in (('motion', 'heave'), ('heave', 'heave_adaptive')):
        est = data.get(key)
        if est is not None and mt is not None:
            common, ia, it = np.intersect1d(est['stamp_ns'], mt['stamp_ns'], return_indices=True)
            keep = common >= skip_ns
            if keep.any():
                out[name] = heave_scores(est['position'][ia[keep], 2], mt['position'][it[keep], 2])
    md = data.get('motion_delayed')
    if md is not None and mt is not None and mt['stamp_ns'].size > 1:
        tt = mt['stamp_ns']
        keep = (md['stamp_ns'] >= max(tt[0], skip_ns)) & (md['stamp_ns'] <= tt[-1])
        if keep.any():
            zt = np.interp(md['stamp_ns'][keep].astype(float), tt.astype(float), mt['position'][:, 2])
            out['heave_delayed'] = heave_scores(md['position'][keep, 2], zt)

    nodes = {}
    for name, d in (data.get('diagnostics') or {}).items():
        last = d['values'][-1] if d['values'] else {}
        nodes[name] = {'level': LEVEL_NAMES.get(d['level'][-1], str(d['level'][-1])) if d['level'] else None,
                       'worst_level': LEVEL_NAMES.get(max(d['level']), '?') if d['level'] else None,
                       'message': d['message'][-1] if d['message'] else '',
                       **{k: last[k] for k in ('received', 'published', 'flagged', 'dropped') if k in last},
                       'warnings': [v for k, v in sorted(last.items()) if k.startswith('warning_')]}
    out['nodes'] = nodes
    return out


# ============================================================================ figures

def _projection(data):
    """(unit vectors (2, 2) rows along / across, axis labels, short names) for the bias panels:
    along the mean wave propagation and 90 deg to its left when a mean direction is known,
    else east / north."""
    from .directions import propagation_vector
    est, tru = _sea_values(data)
    d = est.get('mean_direction_deg')
    src = 'estimated'
    if not _ok(d):
        d, src = tru.get('mean_direction_deg'), 'true'
    if not _ok(d):
        return np.eye(2), ['u (east)', 'v (north)'], None
    k = propagation_vector(d)
    left = np.array([-k[1], k[0]])
    towards = float(np.mod(d + 180.0, 360.0))
    left_b = float(np.mod(np.rad2deg(np.arctan2(left[0], left[1])), 360.0))
    labels = [f'along the waves (towards {towards:.0f}{DEG})', f'across the waves (towards {left_b:.0f}{DEG})']
    note = f'waves from {d:.0f}{DEG} ({src} mean direction, NDBC)'
    return np.stack([k, left]), labels, note


def _norm_axes(ax, us0, kp, top=True, right=True):
    """Secondary axes in the paper's normalisation: velocity / U_S0 (top), k_p z (right)."""
    if top and _ok(us0) and us0 > 0:
        s = 100.0 * us0
        sec = ax.secondary_xaxis('top', functions=(lambda x: x / s, lambda x: x * s))
        sec.set_xlabel('bias / $U_{S0}$', fontsize=8.5)
        sec.tick_params(labelsize=8)
    if right and _ok(kp) and kp > 0:
        sec = ax.secondary_yaxis('right', functions=(lambda z: kp * z, lambda kz: kz / kp))
        sec.set_ylabel('$k_p z$', fontsize=8.5)
        sec.tick_params(labelsize=8)


def _z_limits(means, extra=()):
    zs = [np.asarray(m['z'], float) for m in means] + [np.atleast_1d(np.asarray(e, float)) for e in extra]
    zs = np.concatenate([z[np.isfinite(z)] for z in zs] + [np.zeros(1)])
    lo, hi = float(zs.min()), float(max(zs.max(), 0.0))
    pad = 0.05 * max(hi - lo, 1.0)
    return lo - pad, hi + pad


def plot_bias_profiles(data, means, path, dpi=110):
    """Predicted bias components per cell against depth, time-averaged (the paper's Figs. 6
    and 11): motion, sweeping, frame rotation (left after attitude correction), total; the
    measured bias (attitude-corrected mean minus the truth) as dots, with 2 standard errors;
    the true sea's bias (truth/bias) dashed."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    if not means or not any(m['bias_pings'] for m in means):
        return _placeholder(path, FIGURES['bias_profiles.png'],
                            'no valid wavebias/profile/bias in the bag (no spectrum estimate yet?)', dpi)
    P, labels, note = _projection(data)
    est, tru = _sea_values(data)
    us0 = (float(np.hypot(est['stokes_surface_east_mps'], est['stokes_surface_north_mps']))
           if 'stokes_surface_east_mps' in est else None)
    kp = _wavenumber_peak(est.get('tp_s'))
    fig = _new_figure(11.0, 7.2)
    axes = fig.subplots(1, 2, sharey=True)
    ylim = _z_limits(means, [m['z0'] for m in means if math.isfinite(m['z0'])])
    has_meas = has_truth = False
    for j, ax in enumerate(axes):
        xs = [np.zeros(1)]
        ax.axvline(0.0, color='0.7', lw=0.8, zorder=0)
        for m in means:
            z = np.asarray(m['z'])
            o = np.argsort(z)
            for name in ('motion', 'sweep', 'rotation', 'total'):
                v = m['bias'].get(name)
                if v is None:
                    continue
                x = 100.0 * (v @ P[j])
                xs.append(x[np.isfinite(x)])
                if name == 'total':
                    ax.plot(x[o], z[o], color=COLOURS[name], lw=2.2, marker='.', ms=5, zorder=4)
                else:
                    ax.plot(x[o], z[o], color=COLOURS[name], lw=1.5, zorder=3)
            if m['truth_bias'] is not None and 'total' in m['truth_bias']:
                x = 100.0 * (m['truth_bias']['total'] @ P[j])
                ax.plot(x[o], z[o], color='0.35', lw=1.4, ls='--', zorder=3)
                xs.append(x[np.isfinite(x)])
                has_truth = True
            if m['truth'] is not None and m['corrected']:
                meas = 100.0 * ((m['attitude_corrected'] - m['truth']) @ P[j])
                se = 100.0 * np.sqrt((m['standard_error'] ** 2) @ (P[j] ** 2))
                ok = np.isfinite(meas) & np.isfinite(se)
                ax.fill_betweenx(z[o], (meas - 2 * se)[o], (meas + 2 * se)[o], color=COLOURS['model'],
                                 alpha=0.12, lw=0, zorder=1)
                ax.plot(meas[ok], z[ok], ls='none', marker='o', ms=5.5, mfc=COLOURS['model'], mec='white',
                        mew=0.6, zorder=5)
                xs.append(meas[ok])
                has_meas = True
            if math.isfinite(m['z0']):
                ax.plot([0.0], [m['z0']], ls='none', marker='s', ms=11, mfc=COLOURS['platform'],
                        mec='0.2', zorder=6, clip_on=False)
        allx = np.concatenate(xs)
        lo, hi = float(allx.min()), float(allx.max())
        span = max(hi - lo, 0.2)
        ax.set_xlim(lo - 0.1 * span, hi + 0.1 * span)
        ax.axhline(0.0, color=COLOURS['surface'], lw=1.3, zorder=0)
        ax.text(0.02, 0.0, 'sea surface', transform=ax.get_yaxis_transform(), color=COLOURS['surface'],
                fontsize=8, va='bottom')
        ax.set_ylim(*ylim)
        ax.set_xlabel(f'{labels[j]}, cm/s')
        ax.grid(True, color='0.92', lw=0.6)
        ax.set_axisbelow(True)
        _norm_axes(ax, us0, kp, top=True, right=(j == 1))
    axes[0].set_ylabel('z (m, positive up)')
    handles = [Line2D([], [], color=COLOURS[n], lw=2.2 if n == 'total' else 1.5,
                      marker='.' if n == 'total' else None,
                      label={'rotation': 'frame rotation (left after attitude correction)',
                             'total': 'total (predicted)'}.get(n, LABELS[n]))
               for n in ('motion', 'sweep', 'rotation', 'total')]
    if has_truth:
        handles.append(Line2D([], [], color='0.35', lw=1.4, ls='--', label="total, true sea's spectrum (truth/bias)"))
    if has_meas:
        handles.append(Line2D([], [], ls='none', marker='o', ms=5.5, mfc=COLOURS['model'], mec='white',
                              label='measured: attitude-corrected mean − truth'))
        handles.append(Patch(color=COLOURS['model'], alpha=0.12, label='measured ± 2 standard errors'))
    handles.append(Line2D([], [], ls='none', marker='s', ms=9, mfc=COLOURS['platform'], mec='0.2',
                          label='ADCP head'))
    fig.legend(handles=handles, loc='lower center', ncol=3, fontsize=8.5, frameon=False)
    heads = ', '.join(f"{m_h['name']} ({m_h['orientation']}-looking, {m['bias_pings']} pings)"
                      for m_h, m in zip(data['heads'], means))
    sub = []
    if _ok(est.get('hs_m')):
        sub.append(f"Hs {est['hs_m']:.2f} m, Tp {est.get('tp_s', float('nan')):.1f} s")
    if note:
        sub.append(note)
    if _ok(us0):
        u_true = (float(np.hypot(tru['stokes_surface_east_mps'], tru['stokes_surface_north_mps']))
                  if 'stokes_surface_east_mps' in tru else None)
        sub.append(f'$U_{{S0}}$ = {100 * us0:.2f} cm/s' + (f' (truth {100 * u_true:.2f})' if _ok(u_true) else ''))
    if kp:
        sub.append(f'$k_p$ = {kp:.4f} rad/m (deep water)')
    fig.suptitle('Wave-induced bias components, time mean (wavebias/profile/bias)\n'
                 + heads + '\n' + '; '.join(sub), fontsize=9.5)
    fig.subplots_adjust(left=0.08, right=0.93, top=0.80, bottom=0.2, wspace=0.08)
    return _save(fig, path, dpi)


def plot_mean_profiles(data, means, path, dpi=110):
    """Raw, attitude-corrected and bias-corrected mean profiles (east, north) with the truth;
    below, their departures from the truth (the wave bias before and after correction)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    if not means:
        return _placeholder(path, FIGURES['mean_profiles.png'], 'no wavebias/profile/* messages in the bag', dpi)
    has_truth = any(m['truth'] is not None for m in means)
    nrow = 2 if has_truth else 1
    fig = _new_figure(11.0, 6.4 if nrow == 1 else 11.0)
    axes = fig.subplots(nrow, 2, sharey=True, squeeze=False)
    ylim = _z_limits(means, [m['z0'] for m in means if math.isfinite(m['z0'])])
    comp = ['east', 'north']
    for j in range(2):
        ax = axes[0, j]
        for m in means:
            z = np.asarray(m['z'])
            o = np.argsort(z)
            if m['raw'] is not None:
                ax.plot(100 * m['raw'][o, j], z[o], color=PROFILE_COLOURS['raw'], lw=1.4, ls=':', marker='.', ms=3)
            ax.plot(100 * m['attitude_corrected'][o, j], z[o], color=PROFILE_COLOURS['attitude_corrected'], lw=1.6)
            if m['corrected']:
                ax.plot(100 * m['bias_corrected'][o, j], z[o], color=PROFILE_COLOURS['bias_corrected'], lw=1.8)
            if m['truth'] is not None:
                ax.plot(100 * m['truth'][o, j], z[o], color='black', lw=1.3, ls='--')
            if math.isfinite(m['z0']):
                ax.axhline(m['z0'], color=COLOURS['platform'], lw=0.8, ls='-.')
        ax.set_xlabel(f'{"u" if j == 0 else "v"} ({comp[j]}), cm/s')
        if has_truth:
            axes[1, j].set_xlabel(f'{"u" if j == 0 else "v"} ({comp[j]}) − truth, cm/s')
        if nrow == 2:
            ax2 = axes[1, j]
            ax2.axvline(0.0, color='black', lw=1.0, ls='--')
            for m in means:
                if m['truth'] is None:
                    continue
                z = np.asarray(m['z'])
                o = np.argsort(z)
                se = 100 * m['standard_error'][o, j]
                ax2.fill_betweenx(z[o], -2 * se, 2 * se, color='0.85', lw=0, zorder=0)
                if m['raw'] is not None:
                    ax2.plot(100 * (m['raw'] - m['truth'])[o, j], z[o], color=PROFILE_COLOURS['raw'], lw=1.4,
                             ls=':', marker='.', ms=3)
                ax2.plot(100 * (m['attitude_corrected'] - m['truth'])[o, j], z[o],
                         color=PROFILE_COLOURS['attitude_corrected'], lw=1.6, marker='.', ms=4)
                if m['corrected']:
                    ax2.plot(100 * (m['bias_corrected'] - m['truth'])[o, j], z[o],
                             color=PROFILE_COLOURS['bias_corrected'], lw=1.8, marker='.', ms=4)
                if math.isfinite(m['z0']):
                    ax2.axhline(m['z0'], color=COLOURS['platform'], lw=0.8, ls='-.')
        for a in axes[:, j]:
            a.axhline(0.0, color=COLOURS['surface'], lw=1.2, zorder=0)
            a.grid(True, color='0.92', lw=0.6)
            a.set_axisbelow(True)
            a.set_ylim(*ylim)
    for a in axes[:, 0]:
        a.set_ylabel('z (m, positive up)')
    ref = 'absolute (GPS-referenced)' if any(m['absolute'] for m in means) else 'relative to the platform'
    raw_note = ('raw: beam velocities -> head frame, rotated to ENU by the heading only (no tilt correction, '
                'mounting assumed identity)')
    handles = [Line2D([], [], color=PROFILE_COLOURS['raw'], lw=1.4, ls=':', marker='.', ms=3, label='raw'),
               Line2D([], [], color=PROFILE_COLOURS['attitude_corrected'], lw=1.6, label='attitude-corrected'),
               Line2D([], [], color=PROFILE_COLOURS['bias_corrected'], lw=1.8, label='bias-corrected')]
    if has_truth:
        handles.append(Line2D([], [], color='black', lw=1.3, ls='--', label='truth (truth/current, ' +
                              ('absolute)' if ref.startswith('abs') else 'relative)')))
        handles.append(Patch(color='0.85', label='±2 standard errors of the mean (wave noise)'))
    handles.append(Line2D([], [], color=COLOURS['platform'], lw=0.8, ls='-.', label='ADCP head depth'))
    fig.legend(handles=handles, loc='lower center', ncol=3, fontsize=8.5, frameon=False)
    n = ', '.join(f"{h['name']}: {m['averaged']} of {m['pings']} pings"
                  + ('' if m['corrected'] else ' (no valid bias correction)') for h, m in zip(data['heads'], means))
    fig.suptitle(f'Mean profiles, {ref}\n{n}\n{raw_note}', fontsize=9.5)
    fig.subplots_adjust(left=0.08, right=0.97, top=0.88 if nrow == 2 else 0.82,
                        bottom=0.1 if nrow == 2 else 0.2, wspace=0.08, hspace=0.22)
    return _save(fig, path, dpi)


def plot_spectrum(data, path, dpi=110):
    """Frequency spectrum (every estimate, the last one, the truth), mean direction with
    its spread, spread and check factor per frequency."""
    from matplotlib import cm
    from matplotlib.colors import Normalize
    specs = [s for s in (_spectrum_fields(x) for x in data.get('spectra') or []) if s is not None]
    truth = _spectrum_fields(data['truth_spectrum']) if data.get('truth_spectrum') else None
    if not specs or specs[-1]['energy'] is None:
        return _placeholder(path, FIGURES['spectrum.png'], 'no wavebias/spectrum with an energy field in the bag', dpi)
    last = specs[-1]
    est, tru = _sea_values(data)
    fig = _new_figure(11.0, 8.0)
    axes = fig.subplots(2, 2, sharex=True)
    f = last['frequency']
    E = last['energy']
    peak = np.nanmax(E) if np.isfinite(E).any() else 1.0
    strong = np.isfinite(E) & (E >= 0.02 * peak)
    fmax = float(np.nanmax(f[np.isfinite(E)])) if np.isfinite(E).any() else float(np.nanmax(f))
    if truth is not None:
        fmax = max(fmax, float(np.nanmax(truth['frequency'])))
    fmax = min(fmax, 0.6)

    ax = axes[0, 0]
    times = _minutes([s['stamp_ns'] for s in data['spectra']], data['start_ns'])
    norm = Normalize(times.min(), max(times.max(), times.min() + 1e-6))
    for s, t in zip(specs[:-1], times[:-1]):
        if s['energy'] is not None:
            ax.semilogy(s['frequency'], s['energy'], color=cm.viridis(norm(t)), lw=0.7, alpha=0.45)
    if last['energy_std'] is not None and np.isfinite(last['energy_std']).any():
        lo = np.maximum(E - last['energy_std'], E * 1e-3)
        ax.fill_between(f, lo, E + last['energy_std'], color=SERIES_COLOURS['estimate'], alpha=0.2, lw=0,
                        label='± 1 standard error (jackknife)')
    ax.semilogy(f, E, color=SERIES_COLOURS['estimate'], lw=2.0, label=f'last estimate ({times[-1]:.0f} min)')
    if truth is not None and truth['energy'] is not None:
        ax.semilogy(truth['frequency'], truth['energy'], color='black', ls='--', lw=1.4, label='truth')
    if len(specs) > 1:
        ax.plot([], [], color=cm.viridis(0.5), lw=0.8, label=f'earlier estimates ({len(specs) - 1}, by time)')
    ax.set_ylim(max(peak * 1e-4, 1e-6), peak * 3)
    ax.set_ylabel('S(f), m²/Hz')
    if _ok(est.get('tp_s')):
        ax.axvline(1.0 / est['tp_s'], color=SERIES_COLOURS['estimate'], lw=0.8, ls=':')
    t = f"estimate: Hs {_fmt(est.get('hs_m'), '.2f', ' m')}, Tp {_fmt(est.get('tp_s'), '.1f', ' s')}"
    if tru:
        t += f"\ntruth: Hs {_fmt(tru.get('hs_m'), '.2f', ' m')}, Tp {_fmt(tru.get('tp_s'), '.1f', ' s')}"
    leg = ax.legend(fontsize=8, loc='upper right', frameon=True, framealpha=0.9, title=t, title_fontsize=8)
    leg.get_title().set_multialignment('left')
    ax.set_title('(a) energy (sea surface)', fontsize=9.5, loc='left')

    ax = axes[0, 1]
    centre = est.get('mean_direction_deg')
    if not _ok(centre):
        centre = float(np.nanmedian(last['direction'])) if last['direction'] is not None else 0.0

    def wrap(d):
        return centre + np.mod(np.asarray(d, float) - centre + 180.0, 360.0) - 180.0
    if last['direction'] is not None:
        d = wrap(last['direction'])
        if last['spread'] is not None:
            sp = np.where(strong, last['spread'], np.nan)
            ax.fill_between(f, np.where(strong, d - sp, np.nan), np.where(strong, d + sp, np.nan),
                            color=SERIES_COLOURS['estimate'], alpha=0.15, lw=0, label='± spread')
        ax.plot(f, np.where(strong, d, np.nan), color=SERIES_COLOURS['estimate'], lw=1.8, marker='.', ms=4,
                label='mean direction, last estimate')
        ax.plot(f, np.where(strong, np.nan, d), color=SERIES_COLOURS['estimate'], lw=0, marker='.', ms=3, alpha=0.3)
    if truth is not None and truth['direction'] is not None:
        ax.plot(truth['frequency'], wrap(truth['direction']), color='black', ls='--', lw=1.3, label='truth')
    ax.set_ylim(centre - 120.0, centre + 120.0)
    ax.set_ylabel(f'direction waves come from, {DEG} (clockwise from N)')
    ax.legend(fontsize=8, loc='best', frameon=False)
    ax.set_title('(b) mean direction per frequency (NDBC)', fontsize=9.5, loc='left')

    ax = axes[1, 0]
    if last['spread'] is not None:
        ax.plot(f, np.where(strong, last['spread'], np.nan), color=SERIES_COLOURS['estimate'], lw=1.8,
                marker='.', ms=4, label='last estimate')
        ax.plot(f, np.where(strong, np.nan, last['spread']), color=SERIES_COLOURS['estimate'], lw=0,
                marker='.', ms=3, alpha=0.3)
    if truth is not None and truth['spread'] is not None:
        ax.plot(truth['frequency'], truth['spread'], color='black', ls='--', lw=1.3, label='truth')
    ax.set_ylabel(f'directional spread, {DEG}')
    ax.set_xlabel('frequency, Hz')
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc='best', frameon=False)
    ax.set_title('(c) spread (Kuik et al. 1988)', fontsize=9.5, loc='left')

    ax = axes[1, 1]
    if last['check'] is not None:
        ax.axhline(1.0, color='black', lw=1.0, ls='--', label='1 (linear waves, Lagrangian platform)')
        ax.plot(f, np.where(strong, last['check'], np.nan), color=SERIES_COLOURS['estimate'], lw=1.8,
                marker='.', ms=4, label='last estimate')
        ax.plot(f, np.where(strong, np.nan, last['check']), color=SERIES_COLOURS['estimate'], lw=0,
                marker='.', ms=3, alpha=0.3)
        c = last['check'][strong]
        c = c[np.isfinite(c)]
        if c.size:
            ax.set_ylim(max(0.0, min(0.8, float(c.min()) - 0.1)), max(1.25, float(c.max()) + 0.1))
        ax.legend(fontsize=8, loc='best', frameon=False)
    else:
        ax.text(0.5, 0.5, "no 'check' field in wavebias/spectrum", transform=ax.transAxes, ha='center',
                color='0.4')
    ax.set_ylabel('check factor')
    ax.set_xlabel('frequency, Hz')
    ax.set_title('(d) check factor', fontsize=9.5, loc='left')
    for a in axes.ravel():
        a.grid(True, color='0.92', lw=0.6)
        a.set_xlim(0.0, fmax)
    for a in axes[0]:
        sec = a.secondary_xaxis('top', functions=(lambda x: 1.0 / np.maximum(x, 1e-6),
                                                  lambda p: 1.0 / np.maximum(p, 1e-6)))
        sec.set_xticks([20, 10, 7, 5, 4, 3, 2.5, 2])
        sec.xaxis.set_major_formatter('{x:g}')
        sec.set_xlabel('period, s', fontsize=8.5)
        sec.tick_params(labelsize=8)
    other = f" (other fields, not shown: {', '.join(last['other'])})" if last['other'] else ''
    fig.suptitle(f'Wave spectrum (wavebias/spectrum: {len(specs)} estimates; faint points: below 2% of the peak)'
                 + other, fontsize=9.5)
    fig.subplots_adjust(left=0.08, right=0.97, top=0.87, bottom=0.08, wspace=0.22, hspace=0.2)
    return _save(fig, path, dpi)


def _directional_spectrum(spec, directions, method):
    """S(f, theta) = S(f) D(f, theta) (m^2/Hz/deg) with D from a1 .. b2 by the core's
    `wave_spectrum.directional_distribution`, or None without them."""
    from .wave_spectrum import directional_distribution
    if spec is None or any(spec[k] is None for k in ('energy', 'a1', 'b1', 'a2', 'b2')):
        return None
    D = directional_distribution(spec['a1'], spec['b1'], spec['a2'], spec['b2'], directions, method=method)
    return np.where(np.isfinite(spec['energy'])[:, None], spec['energy'][:, None] * D, np.nan)


def plot_directional(data, path, dpi=110, method='mem'):
    """Polar plots of S(f, theta) rebuilt from the moments of the last estimate and of the
    truth (``method`` of `wave_spectrum.directional_distribution`), and D(theta) at the
    peak frequency by every method."""
    from matplotlib.colors import LogNorm

    from .wave_spectrum import DIRECTIONAL_METHODS, directional_distribution
    specs = [s for s in (_spectrum_fields(x) for x in data.get('spectra') or []) if s is not None]
    truth = _spectrum_fields(data['truth_spectrum']) if data.get('truth_spectrum') else None
    dirs = np.arange(0.0, 360.0, 2.0)
    est = _directional_spectrum(specs[-1], dirs, method) if specs else None
    tru = _directional_spectrum(truth, dirs, method)
    if est is None or not np.isfinite(est).any():
        return _placeholder(path, FIGURES['directional.png'],
                            'no wavebias/spectrum with energy, a1, b1, a2, b2 in the bag', dpi)
    panels = [('(a) estimate, last', specs[-1], est)]
    if tru is not None and np.isfinite(tru).any():
        panels.append(('(b) truth, from its moments', truth, tru))
    vmax = max(float(np.nanmax(p[2])) for p in panels)
    norm = LogNorm(vmin=vmax * 1e-3, vmax=vmax)
    f_all = specs[-1]['frequency']
    E = specs[-1]['energy']
    fmax = 0.35
    above = f_all[np.isfinite(E) & (E > 1e-3 * np.nanmax(E))]
    if above.size:
        fmax = float(min(max(above.max() * 1.05, 0.15), 0.6))
    fig = _new_figure(15.0, 5.9)
    gs = fig.add_gridspec(1, 3, width_ratios=[1, 1, 1.05], wspace=0.35)
    mesh = None
    edges = np.deg2rad(np.r_[dirs - 1.0, dirs[-1] + 1.0])
    for i, (title, spec, S) in enumerate(panels):
        ax = fig.add_subplot(gs[0, i], projection='polar')
        ax.set_theta_zero_location('N')
        ax.set_theta_direction(-1)
        f = spec['frequency']
        ok = np.isfinite(f) & (f <= fmax * 1.001)
        fe = f[ok]
        if fe.size < 2:
            continue
        df = np.diff(fe)
        redges = np.r_[max(fe[0] - df[0] / 2, 0.0), fe[:-1] + df / 2, fe[-1] + df[-1] / 2]
        Z = np.ma.masked_invalid(np.where(S[ok] > norm.vmin, S[ok], np.nan))
        mesh = ax.pcolormesh(edges, redges, Z, norm=norm, cmap='magma_r', shading='flat')
        ax.set_ylim(0, fmax)
        ax.set_rlabel_position(112.5)
        ax.tick_params(axis='y', labelsize=7.5, colors='0.3')
        ax.set_xticks(np.deg2rad(np.arange(0, 360, 45)))
        ax.set_xticklabels(['N', '45', 'E', '135', 'S', '225', 'W', '315'], fontsize=8.5)
        ax.grid(True, color='0.6', lw=0.5, alpha=0.6)
        ax.set_title(title + '\nradius: frequency, Hz', fontsize=9.5, pad=16)
    if len(panels) == 1:
        ax = fig.add_subplot(gs[0, 1])
        ax.axis('off')
        ax.text(0.5, 0.5, 'no truth/spectrum in the bag', ha='center', va='center', color='0.4')
    if mesh is not None:
        cax = fig.add_axes([0.05, 0.13, 0.012, 0.62])
        cb = fig.colorbar(mesh, cax=cax)
        cb.set_label(f'S(f, θ), m²/Hz/{DEG}', fontsize=8.5)
        cax.yaxis.set_label_position('left')
        cax.yaxis.set_ticks_position('left')
        cb.ax.tick_params(labelsize=7.5)

    # D(theta) at the peak frequency of the estimate, every method
    ax = fig.add_subplot(gs[0, 2])
    s = specs[-1]
    ip = int(np.nanargmax(np.where(np.isfinite(s['energy']), s['energy'], -np.inf)))
    fp = float(s['frequency'][ip])
    centre = float(s['direction'][ip]) if s['direction'] is not None and np.isfinite(s['direction'][ip]) else 180.0
    x = centre + np.mod(dirs - centre + 180.0, 360.0) - 180.0
    order = np.argsort(x)
    styles = {'mem': ('-', 2.0), 'mem_lk': ('--', 1.3), 'dfm': ('-.', 1.1), 'cos2s': (':', 1.5)}
    for m in sorted(DIRECTIONAL_METHODS, key=lambda m: (m != method, m)):
        d = directional_distribution(s['a1'][ip], s['b1'][ip], s['a2'][ip], s['b2'][ip], dirs, method=m)[0]
        ls, lw = styles.get(m, ('-', 1.0))
        ax.plot(x[order], d[order], color=SERIES_COLOURS['estimate'], ls=ls, lw=lw if m != method else 2.2,
                label=f"estimate, {m}" + (' (shown left)' if m == method else ''))
    if truth is not None and tru is not None and truth['a2'] is not None:
        it = int(np.nanargmin(np.abs(truth['frequency'] - fp)))
        d = directional_distribution(truth['a1'][it], truth['b1'][it], truth['a2'][it], truth['b2'][it],
                                     dirs, method=method)[0]
        ax.plot(x[order], d[order], color='black', lw=1.3, ls='--', label=f'truth, {method}')
    ax.set_xlim(centre - 180, centre + 180)
    ax.set_xticks(np.arange(np.ceil((centre - 180) / 45) * 45, centre + 181, 45))
    ax.set_xticklabels([f'{np.mod(t, 360):.0f}' for t in ax.get_xticks()])
    ax.set_xlabel(f'direction waves come from, {DEG} clockwise from N')
    ax.set_ylabel(f'D(θ), 1/{DEG}')
    ax.set_ylim(bottom=0)
    ax.grid(True, color='0.92', lw=0.6)
    ax.legend(fontsize=7.5, loc='upper left', frameon=False)
    ax.set_title(f'(c) D(θ) at the peak, f = {fp:.3f} Hz ({1 / fp:.1f} s)', fontsize=9.5, loc='left')
    fig.suptitle(f'Directional distribution from a1, b1, a2, b2: {DIRECTIONAL_LABELS.get(method, method)}\n'
                 'angle: the direction the waves come FROM, clockwise from North (NDBC)', fontsize=10)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.8, bottom=0.12)
    return _save(fig, path, dpi)


def _attitude_deg(series):
    from .directions import yaw_to_heading
    from .rotations import matrix_from_quaternion, rpy_from_matrix
    R = matrix_from_quaternion(series['q'])
    r, p, y = rpy_from_matrix(R)
    return np.rad2deg(r), np.rad2deg(p), yaw_to_heading(y)


def _wrap_deg(v, centre):
    return centre + np.mod(np.asarray(v, float) - centre + 180.0, 360.0) - 180.0


def _error_series(t_est, v_est, t_true, v_true, angle=False):
    """Estimate minus truth at the estimate's times (truth interpolated), or None."""
    if t_true is None or len(t_true) < 2 or not len(t_est):
        return None
    keep = (t_est >= t_true[0]) & (t_est <= t_true[-1])
    if not keep.any():
        return None
    if angle:
        ref = np.rad2deg(np.unwrap(np.deg2rad(v_true)))
        e = v_est[keep] - np.interp(t_est[keep], t_true, ref)
        e = np.mod(e + 180.0, 360.0) - 180.0
    else:
        e = v_est[keep] - np.interp(t_est[keep], t_true, v_true)
    return t_est[keep], e


def plot_motion(data, summary, path, dpi=110):
    """Roll, pitch, heading and heave against time: estimate and truth over the whole
    record, the estimate's error (estimate minus truth) and a zoom on the last two minutes."""
    att, att_t = data.get('attitude'), data.get('truth_attitude')
    mo, md, mt = data.get('motion'), data.get('motion_delayed'), data.get('truth_motion')
    if att is None and mo is None:
        return _placeholder(path, FIGURES['motion.png'], 'no wavebias/attitude or wavebias/motion in the bag', dpi)
    start = data['start_ns']
    skip_min = (summary.get('score_skip_s') or 0.0) / 60.0
    a_sc = summary.get('attitude') or {}
    e_att = _attitude_deg(att) if att is not None else None
    t_att = _attitude_deg(att_t) if att_t is not None else None
    rows = []   # (label, unit, [(t min, values, name, colour, rms or None)], truth (t, v) or None, angle)
    for k, (name, key) in enumerate((('roll', 'roll_rms_deg'), ('pitch', 'pitch_rms_deg'),
                                     ('heading', 'heading_rms_deg'))):
        series, truth = [], None
        if t_att is not None:
            truth = (_minutes(att_t['stamp_ns'], start), t_att[k])
        if e_att is not None:
            series.append((_minutes(att['stamp_ns'], start), e_att[k], 'estimate', SERIES_COLOURS['estimate'],
                           a_sc.get(key)))
        rows.append((name, DEG, series, truth, name == 'heading'))
    series, truth = [], None
    if mt is not None:
        truth = (_minutes(mt['stamp_ns'], start), mt['position'][:, 2])
    if mo is not None:
        series.append((_minutes(mo['stamp_ns'], start), mo['position'][:, 2], 'real time',
                       SERIES_COLOURS['estimate'], (summary.get('heave') or {}).get('heave_rms_m')))
    mh = data.get('heave')
    if mh is not None:
        series.append((_minutes(mh['stamp_ns'], start), mh['position'][:, 2], 'real time, adaptive',
                       SERIES_COLOURS['adaptive'], (summary.get('heave_adaptive') or {}).get('heave_rms_m')))
    if md is not None:
        series.append((_minutes(md['stamp_ns'], start), md['position'][:, 2], 'delayed (zero phase)',
                       SERIES_COLOURS['delayed'], (summary.get('heave_delayed') or {}).get('heave_rms_m')))
    rows.append(('heave', 'm', series, truth, False))

    # zoom: the last 2 minutes where every series is present
    spans = [(s[0][0], s[0][-1]) for r in rows for s in r[2] if len(s[0])]
    spans += [(r[3][0][0], r[3][0][-1]) for r in rows if r[3] is not None and len(r[3][0])]
    z1 = min(e for _, e in spans) if spans else 1.0
    z0 = max(max(b for b, _ in spans) if spans else 0.0, z1 - 2.0)
    t_end = max(e for _, e in spans) if spans else 1.0

    fig = _new_figure(15.0, 10.5)
    gs = fig.add_gridspec(4, 3, width_ratios=[2.4, 1.7, 1.0], wspace=0.22, hspace=0.3)
    for i, (name, unit, series, truth, is_angle) in enumerate(rows):
        ax = fig.add_subplot(gs[i, 0])
        ae = fig.add_subplot(gs[i, 1], sharex=ax)
        az = fig.add_subplot(gs[i, 2], sharey=ax)
        centre = None
        if is_angle:
            ref = truth[1] if truth is not None else (series[0][1] if series else np.zeros(1))
            centre = float(np.rad2deg(np.angle(np.nanmean(np.exp(1j * np.deg2rad(ref))))))
        if truth is not None:
            tv = _wrap_deg(truth[1], centre) if is_angle else truth[1]
            ax.plot(truth[0], tv, color='black', lw=0.5, alpha=0.8, label='truth', zorder=3)
            w = (truth[0] >= z0) & (truth[0] <= z1)
            az.plot(truth[0][w] * 60.0, tv[w], color='black', lw=1.1, ls='--', zorder=3)
        ae.axhline(0.0, color='black', lw=0.8)
        for t, v, sname, colour, rms in series:
            vv = _wrap_deg(v, centre) if is_angle else v
            ax.plot(t, vv, color=colour, lw=0.8, alpha=0.9, label=sname, zorder=2)
            w = (t >= z0) & (t <= z1)
            az.plot(t[w] * 60.0, vv[w], color=colour, lw=1.3, zorder=2)
            if truth is not None:
                err = _error_series(t, v, truth[0], truth[1], angle=is_angle)
                if err is not None:
                    scale = 100.0 if unit == 'm' else 1.0
                    label = sname
                    if rms is not None and _ok(rms):
                        label += (f', RMS {rms:.3f}{DEG}' if unit == DEG else f', RMS {100 * rms:.1f} cm')
                    ae.plot(err[0], scale * err[1], color=colour, lw=0.7, label=label)
        if skip_min > 0:
            ae.axvspan(0, skip_min, color='0.9', zorder=0, lw=0)
        ax.set_ylabel(f'{name}, {unit}')
        ae.set_ylabel(f'error, {"cm" if unit == "m" else unit}')
        for a in (ax, ae, az):
            a.grid(True, color='0.92', lw=0.6)
        az.tick_params(labelleft=False)
        ax.set_xlim(0, t_end)
        if ax.lines:
            ax.legend(fontsize=7.5, loc='upper right', ncol=3, frameon=True, framealpha=0.85)
        if ae.lines[1:]:
            ae.legend(fontsize=7.5, loc='upper right', frameon=True, framealpha=0.85)
            # focus the error axis on the converged part
            vals = np.concatenate([l.get_ydata()[np.asarray(l.get_xdata()) >= skip_min] for l in ae.lines[1:]])
            vals = vals[np.isfinite(vals)]
            if vals.size:
                lo, hi = np.percentile(vals, [0.5, 99.5])
                pad = 0.25 * max(hi - lo, 1e-6)
                ae.set_ylim(min(lo - pad, -pad), max(hi + pad, pad))
        if i == 0:
            ax.set_title('estimate and truth, full record', fontsize=9.5, loc='left')
            ae.set_title('estimate − truth' + (f' (grey: before the {60 * skip_min:.0f} s left out of the scores)'
                                              if skip_min > 0 else ''), fontsize=9.5, loc='left')
            az.set_title(f'zoom: last {z1 - z0:.0f} min with every series', fontsize=9.5, loc='left')
        if i == len(rows) - 1:
            ax.set_xlabel('time since the start of the bag, min')
            ae.set_xlabel('time since the start of the bag, min')
            az.set_xlabel('time since the start of the bag, s')
    fig.suptitle('Attitude (wavebias/attitude: roll and pitch REP-103, heading clockwise from North) and heave of '
                 'the ADCP head (wavebias/motion, wavebias/heave, wavebias/motion_delayed: z, positive up)',
                 fontsize=10)
    fig.subplots_adjust(left=0.06, right=0.985, top=0.93, bottom=0.06)
    return _save(fig, path, dpi)


def _runs(t, level):
    """Runs of equal level: list of (start, width, level)."""
    out = []
    if not len(t):
        return out
    t = np.asarray(t, float)
    dt = np.median(np.diff(t)) if t.size > 1 else 1.0 / 60
    i0 = 0
    for i in range(1, len(t) + 1):
        if i == len(t) or level[i] != level[i0]:
            end = t[i] if i < len(t) else t[-1] + dt
            out.append((t[i0], end - t[i0], level[i0]))
            i0 = i
    return out


def _values(d, key):
    return np.array([_f(v.get(key)) for v in d['values']])


def plot_diagnostics(data, means, path, dpi=110):
    """Node status levels, counters, sea state, bias prediction and AHRS uncertainty over time."""
    from matplotlib.patches import Patch
    diag = data.get('diagnostics') or {}
    sea = data.get('sea_state') or []
    if not diag and not sea:
        return _placeholder(path, FIGURES['diagnostics.png'], 'no wavebias/diagnostics or wavebias/sea_state', dpi)
    start = data['start_ns']
    fig = _new_figure(12.0, 15.5)
    axes = fig.subplots(7, 1, sharex=True, gridspec_kw={'height_ratios': [0.8, 1.3, 1.3, 1.2, 1.0, 1.2, 1.1]})
    names = sorted(diag)
    short = {n: n.split('/')[-1] for n in names}
    # (a) levels
    ax = axes[0]
    ax.grid(False)
    for i, n in enumerate(names):
        d = diag[n]
        t = _minutes(d['stamp_ns'], start)
        for s, w, lv in _runs(t, d['level']):
            ax.broken_barh([(s, w)], (i - 0.38, 0.76), color=LEVEL_COLOURS.get(lv, '0.3'), lw=0)
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels([short[n] for n in names], fontsize=8.5)
    ax.set_ylim(-0.6, len(names) - 0.4)
    ax.invert_yaxis()
    ax.legend(handles=[Patch(color=LEVEL_COLOURS[k], label=LEVEL_NAMES[k]) for k in (0, 1, 2, 3)],
              fontsize=7.5, ncol=4, loc='upper right', bbox_to_anchor=(1.0, 1.45), frameon=False)
    ax.set_title('(a) node status level (wavebias/diagnostics)', fontsize=9.5, loc='left')
    # (b) counters
    ax = axes[1]
    colours = ['#1b9e77', '#d95f02', '#7570b3', '#e7298a']
    for i, n in enumerate(names):
        d = diag[n]
        t = _minutes(d['stamp_ns'], start)
        for key, ls in (('flagged', '-'), ('dropped', '--')):
            v = _values(d, key)
            if np.isfinite(v).any():
                ax.plot(t, v, color=colours[i % 4], ls=ls, lw=1.4, label=f'{short[n]} {key}')
    ax.set_ylabel('messages (cumulative)')
    ax.legend(fontsize=7.5, ncol=3, loc='upper left', frameon=False)
    ax.set_title('(b) flagged and dropped outputs', fontsize=9.5, loc='left')
    # (c) ping outcomes of the correction node
    ax = axes[2]
    corr = next((diag[n] for n in names if n.endswith('correction_node')), None)
    drew = False
    if corr is not None:
        t = _minutes(corr['stamp_ns'], start)
        keys = sorted({k for v in corr['values'] for k in v if k.startswith('pings')})
        for i, key in enumerate(keys):
            v = _values(corr, key)
            if np.isfinite(v).any() and (key == 'pings' or np.nanmax(v) > 0):
                ax.plot(t, v, lw=1.6 if key == 'pings' else 1.2, color='black' if key == 'pings' else None,
                        label=key.replace('pings_', 'pings: ').replace('_', ' '))
                drew = True
        v = _values(corr, 'bias_predictions')
        if np.isfinite(v).any() and np.nanmax(v) > 0:
            ax.plot(t, v, lw=1.2, ls=':', color='0.3', label='bias predictions')
            drew = True
    if drew:
        ax.legend(fontsize=7.5, ncol=3, loc='upper left', frameon=False)
    ax.set_ylabel('pings (cumulative)')
    ax.set_title('(c) ping outcomes (correction node)', fontsize=9.5, loc='left')
    # (d) sea state
    ax = axes[3]
    est, tru = _sea_values(data)
    if sea:
        t = _minutes([s[0] for s in sea], start)
        hs = np.array([_f(s[1].get('hs_m')) for s in sea])
        tp = np.array([_f(s[1].get('tp_s')) for s in sea])
        ax.plot(t, hs, color=SERIES_COLOURS['estimate'], marker='o', ms=4, lw=1.4, label='Hs')
        if _ok(tru.get('hs_m')):
            ax.axhline(tru['hs_m'], color=SERIES_COLOURS['estimate'], ls='--', lw=1.0, label='Hs, truth')
        ax.set_ylabel('Hs, m', color=SERIES_COLOURS['estimate'])
        top = np.nanmax(np.r_[hs, tru.get('hs_m', np.nan), 0.1])
        ax.set_ylim(0, 1.25 * top)
        ax2 = ax.twinx()
        ax2.plot(t, tp, color=SERIES_COLOURS['delayed'], marker='s', ms=4, lw=1.4, label='Tp')
        if _ok(tru.get('tp_s')):
            ax2.axhline(tru['tp_s'], color=SERIES_COLOURS['delayed'], ls='--', lw=1.0, label='Tp, truth')
        ax2.set_ylabel('Tp, s', color=SERIES_COLOURS['delayed'])
        top = np.nanmax(np.r_[tp, tru.get('tp_s', np.nan), 1.0])
        ax2.set_ylim(0, 1.25 * top)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=7.5, ncol=4, loc='lower right', frameon=False)
    ax.set_title('(d) sea state (wavebias/sea_state)', fontsize=9.5, loc='left')
    # (e) spectrum quality and check factor
    ax = axes[4]
    if sea:
        ts = _minutes([x[0] for x in sea], start)
        for key, colour, label in (('quality', '0.3', 'quality (0..1)'),
                                   ('check_factor', '#7570b3', 'check factor (1 for linear waves)')):
            v = np.array([_f(x[1].get(key)) for x in sea])
            if np.isfinite(v).any():
                ax.plot(ts, v, color=colour, marker='o', ms=3.5, lw=1.2, label=label)
        ax.axhline(1.0, color='0.6', lw=0.8, ls='--')
        if ax.lines:
            ax.legend(fontsize=7.5, ncol=2, loc='lower right', frameon=False)
    top = max([np.nanmax(ln.get_ydata()) for ln in ax.lines if np.isfinite(ln.get_ydata()).any()] + [1.0])
    ax.set_ylim(0, max(1.25, 1.1 * top))
    ax.set_title('(e) spectrum estimate quality', fontsize=9.5, loc='left')
    # (f) predicted bias over time
    ax = axes[5]
    for h, m in zip(data.get('heads', []), means):
        tot = h['bias'].get('total')
        if tot is None:
            continue
        with np.errstate(all='ignore'):
            v = np.where(h['bias_valid'][..., None], tot, np.nan)
            rms = np.sqrt(np.nanmean(np.sum(v ** 2, 2), 1))
        ax.plot(_minutes(h['stamp_ns'], start), 100 * rms, lw=1.2, label=f"{h['name']} ({h['orientation']})")
    ax.set_ylabel('cm/s')
    top = max([np.nanmax(ln.get_ydata()) for ln in ax.lines if np.isfinite(ln.get_ydata()).any()] + [0.1])
    ax.set_ylim(0, 1.15 * top)
    if ax.lines:
        ax.legend(fontsize=7.5, loc='lower right', frameon=False)
    ax.set_title('(f) predicted total bias, RMS over the cells of each ping', fontsize=9.5, loc='left')
    # (g) AHRS
    ax = axes[6]
    ahrs = next((diag[n] for n in names if n.endswith('ahrs_node')), None)
    if ahrs is not None:
        t = _minutes(ahrs['stamp_ns'], start)
        for key, colour in (('tilt_sigma_deg', '#1b9e77'), ('heading_sigma_deg', '#7570b3')):
            v = _values(ahrs, key)
            if np.isfinite(v).any():
                ax.plot(t, v, color=colour, lw=1.4, label=key.replace('_deg', '').replace('_', ' ') + ' (1σ)')
        cv = _values(ahrs, 'convergence_time_s')
        if np.isfinite(cv).any():
            ax.axvline(np.nanmax(cv) / 60.0, color='0.3', ls='--', lw=1.0, label='converged')
        if ax.lines:
            ax.legend(fontsize=7.5, loc='upper right', frameon=False)
    ax.set_ylabel(f'1σ, {DEG}')
    solid = [ln.get_ydata() for ln in ax.lines if ln.get_linestyle() == '-']
    if solid and all(np.nanmin(y) > 0 for y in solid):
        ax.set_yscale('log')
    ax.set_title('(g) AHRS attitude uncertainty (its own covariance)', fontsize=9.5, loc='left')
    ax.set_xlabel('time since the start of the bag, min')
    dur = (data['end_ns'] - start) / 60e9 if data.get('end_ns') else None
    for a in axes[1:]:
        a.grid(True, color='0.92', lw=0.6)
    for a in axes:
        if dur:
            a.set_xlim(0, dur)
    fig.suptitle('Diagnostics over time', fontsize=11)
    fig.subplots_adjust(left=0.09, right=0.92, top=0.955, bottom=0.045, hspace=0.45)
    return _save(fig, path, dpi)


# ============================================================================ HTML

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0 auto;max-width:1200px;
padding:1.2em 2em;color:#222;line-height:1.4}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.5em 0;font-size:.92em}
td,th{border:1px solid #ddd;padding:.25em .6em;text-align:right}th{background:#f4f4f4}
td:first-child,th:first-child{text-align:left}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.9em;color:#444;margin-top:.3em}.muted{color:#777}.warn{color:#b35900}
"""


def _table(headers, rows):
    h = ''.join(f'<th>{html.escape(str(x))}</th>' for x in headers)
    body = ''.join('<tr>' + ''.join(f'<td>{html.escape(str(x))}</td>' for x in r) + '</tr>' for r in rows)
    return f'<table><tr>{h}</tr>{body}</table>'


def _cm(x, spec='.2f'):
    return _fmt(100 * x if _ok(x) else None, spec)


CAPTIONS = {
    'bias_profiles.png': 'Predicted wave-induced bias per cell, averaged over the pings with a bias prediction, '
                         'in the style of the paper\'s Figs. 6 and 11: motion, sweeping (tilt), frame rotation '
                         '(what per-ping attitude correction leaves of it) and total, projected along and across '
                         'the mean wave propagation. Green dots: the bias actually in the data (attitude-corrected '
                         'mean minus the true current, the analogue of the paper\'s semi-analytical model dots), '
                         'with ±2 standard errors (shaded); dashed: the bias the true spectrum predicts (truth/bias). '
                         'Top axis: bias / U<sub>S0</sub> (surface Stokes drift), right axis: k<sub>p</sub> z.',
    'mean_profiles.png': 'Time-mean current profiles: raw (beam velocities in the head frame rotated to ENU by '
                         'the heading only), attitude-corrected and bias-corrected, with the truth; below, their '
                         'departure from the truth, i.e. the wave bias before and after the correction, against '
                         'the sampling error of the average (batch means; grey band).',
    'spectrum.png': 'Frequency spectrum of every estimate and the last one against the truth; mean direction '
                    '(coming from, clockwise from North) with its spread; spread; check factor.',
    'directional.png': 'S(f, θ) rebuilt from a1, b1, a2, b2 per frequency (wave_spectrum.directional_distribution; '
                       'by default the Shannon maximum entropy method, as the spectrum node publishes it), estimate '
                       'and truth; NDBC convention: the direction the waves come FROM, clockwise from North, '
                       'radius = frequency. Right: D(θ) at the peak frequency by every method (mem_lk, the '
                       'Lygre &amp; Krogstad 1986 maximum entropy method, splits a single peak in two).',
    'motion.png': 'Roll, pitch, heading and heave of the AHRS (real time, and the delayed zero-phase heave) '
                  'and the truth over the record; middle: estimate minus truth (RMS after the AHRS '
                  'convergence, grey before it); right: the last two minutes.',
    'diagnostics.png': 'Node status levels, flagged and dropped outputs, the correction node\'s ping outcomes, '
                       'sea state, predicted bias and AHRS uncertainty over time.',
}


BUDGET_ROWS = (('total', 'total error of the bias-corrected mean (what the user gets)'),
               ('wave_residual', '(a) wave-bias residual (true-attitude twin of the same pings)'),
               ('attitude', '(b) attitude-induced (AHRS minus true attitude, same pings)'),
               ('sampling', '(c) sampling: batch-means SE of the mean'),
               ('prediction', '(d) prediction error (predicted minus the true sea\'s bias)'),
               ('realised_minus_theory', 'realised minus theory (true attitude)'))


def _budget_html(budget):
    """The error budget (`evaluation.error_budget`, from `wavebias evaluate`) as an HTML table:
    one column per head and overall."""
    cols = [('overall', budget.get('overall') or {})] + [(n, b) for n, b in (budget.get('heads') or [])]
    if all('error' in b or not b for _, b in cols):
        why = next((b['error'] for _, b in cols if b.get('error')), 'not computed')
        return f'<p>Error budget: n/a ({html.escape(str(why))}).</p>'
    rows = []
    for key, label in BUDGET_ROWS:
        row = [label]
        for _, b in cols:
            p = b.get(key) if 'error' not in b else None
            row.append(f"{_cm(p['rms'])} ± {_cm(p['se'])}" if p else 'n/a')
        rows.append(row)
    row = ['(a) / wave bias, (d) / true bias']
    for _, b in cols:
        row.append(f"{_fmt(100 * b['wave_ratio'], '.1f', '%')}, {_fmt(100 * b.get('prediction_ratio', float('nan')), '.1f', '%')}"
                   if 'error' not in b and 'wave_ratio' in b else 'n/a')
    rows.append(row)
    return ('<p>Error budget (cm/s, RMS over cells ± its batch-means SE; per cell the parts add as vectors: '
            'total = (a) + (b), (a) = realised − theory − (d); docs/correction.md, "The error budget"):</p>'
            + _table([''] + [n for n, _ in cols], rows))


def write_html(data, summary, figures, path):
    """The self-contained page: summary tables and every figure as a base64 data URI."""
    s = summary
    parts = [f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
             f'<title>wavebias report: {html.escape(os.path.basename(str(s["bag"])))}</title>'
             f'<style>{_CSS}</style></head><body>',
             f'<h1>wavebias report</h1><p class="muted">{html.escape(str(s["bag"]))} &middot; '
             f'start {html.escape(str(s.get("start_utc")))} &middot; '
             f'{_fmt(s["duration_s"] / 60 if s.get("duration_s") else None, ".1f")} min &middot; '
             f'{sum(s["counts"].values())} messages on {len(s["counts"])} topics</p>']
    if s.get('truncated'):
        parts.append('<p class="warn">The bag is truncated: everything readable was used.</p>')
    parts.append('<h2>Summary</h2>')
    # profiles
    rows = []
    for h in s['heads']:
        rows.append([h['name'], h['orientation'], h['cells'],
                     f"{_fmt(h.get('z_top'), '.1f')} .. {_fmt(h.get('z_bottom'), '.1f')}",
                     f"{h['pings_averaged']} / {h['pings']}", h['reference'],
                     _cm(h.get('predicted_bias_rms')), _cm(h.get('rms_bias')), _cm(h.get('rms_residual')),
                     _fmt(100 * (1 - h['ratio']) if _ok(h.get('ratio')) else None, '.0f', '%'),
                     _cm(h.get('rms_standard_error')), _cm(h.get('prediction_error_rms')),
                     _cm(h.get('true_bias_rms'))])
    parts.append('<p>Profiles (RMS over cells of the vector magnitude, cm/s; the wave bias is the attitude-'
                 'corrected mean minus the truth, the residual the bias-corrected mean minus the truth):</p>')
    parts.append(_table(['head', 'looking', 'cells', 'z, m', 'pings averaged', 'reference',
                         'predicted bias', 'wave bias', 'residual', 'removed', 'sampling SE',
                         'prediction error', "true sea's bias"], rows))
    if 'overall' in s:
        o = s['overall']
        parts.append(f'<p><b>Overall:</b> wave bias {_cm(o["rms_bias"])} cm/s, residual '
                     f'{_cm(o["rms_residual"])} cm/s after bias correction, '
                     f'{_fmt(100 * (1 - o["ratio"]) if _ok(o["ratio"]) else None, ".0f")}% of the wave bias '
                     'removed.</p>')
    if s.get('budget'):
        parts.append(_budget_html(s['budget']))
    # sea state
    sea = s['sea_state']
    rows = [['Hs, m', _fmt(sea.get('hs_m'), '.2f'), _fmt(sea.get('hs_true_m'), '.2f'),
             _fmt(sea.get('hs_error_percent'), '+.1f', '%')],
            ['Tp, s', _fmt(sea.get('tp_s'), '.1f'), _fmt(sea.get('tp_true_s'), '.1f'),
             _fmt(sea.get('tp_error_s'), '+.1f', ' s')],
            [f'mean direction, {DEG} (from)', _fmt(sea.get('mean_direction_deg'), '.0f'),
             _fmt(sea.get('mean_direction_true_deg'), '.0f'), ''],
            [f'peak direction, {DEG} (from)', _fmt(sea.get('peak_direction_deg'), '.0f'), '', ''],
            [f'spread, {DEG}', _fmt(sea.get('spread_deg'), '.1f'), _fmt(sea.get('spread_true_deg'), '.1f'), ''],
            ['surface Stokes drift, cm/s', _cm(sea.get('stokes_surface_mps')),
             _cm(sea.get('stokes_surface_true_mps')), ''],
            ['quality / check factor', f"{_fmt(sea.get('quality'), '.2f')} / {_fmt(sea.get('check_factor'), '.2f')}",
             '', '']]
    if sea.get('gamma') is not None:
        rows.append(['tilt response γ used', f"{sea['gamma']}" + (f" ({sea['gamma_source']})"
                                                                   if sea.get('gamma_source') else ''), '', ''])
    if sea.get('flags'):
        rows.append(['flags', sea['flags'], '', ''])
    parts.append(f'<p>Sea state (last of {sea["estimates"]} spectrum estimates):</p>')
    parts.append(_table(['', 'estimate', 'truth', 'error'], rows))
    # motion
    rows = []
    if 'attitude' in s:
        a = s['attitude']
        rows += [[f'roll, {DEG}', _fmt(a['roll_rms_deg'], '.3f')], [f'pitch, {DEG}', _fmt(a['pitch_rms_deg'], '.3f')],
                 [f'heading, {DEG}', _fmt(a['heading_rms_deg'], '.2f')]]
    for key, label in (('heave', 'heave, cm'), ('heave_adaptive', 'heave (adaptive), cm'),
                       ('heave_delayed', 'heave (delayed), cm')):
        if key in s:
            h = s[key]
            rows.append([label, f"{_cm(h['heave_rms_m'], '.1f')} ({_fmt(h['heave_rms_percent'], '.1f')}% of "
                                f"{_cm(h['heave_std_m'], '.0f')} cm std)"])
    if rows:
        parts.append(f'<p>Attitude and heave against the truth (RMS error after the first '
                     f'{_fmt(s.get("score_skip_s"), ".0f")} s: {html.escape(str(s.get("score_skip_source")))}):</p>'
                     + _table(['', 'RMS error'], rows))
    # nodes
    rows = [[n, v.get('level'), v.get('worst_level'), v.get('received', ''), v.get('published', ''),
             v.get('flagged', ''), v.get('dropped', ''), '; '.join(v.get('warnings') or []) or v.get('message', '')]
            for n, v in s['nodes'].items()]
    if rows:
        parts.append('<p>Nodes at the end of the bag (wavebias/diagnostics):</p>' +
                     _table(['status', 'level', 'worst', 'received', 'published', 'flagged', 'dropped',
                             'last warnings'], rows))
    # figures
    parts.append('<h2>Figures</h2>')
    for fpath in figures:
        name = os.path.basename(fpath)
        with open(fpath, 'rb') as fh:
            b64 = base64.b64encode(fh.read()).decode('ascii')
        title = FIGURES.get(name, name)
        parts.append(f'<figure id="{html.escape(name)}"><h3>{html.escape(title)}</h3>'
                     f'<img alt="{html.escape(title)}" src="data:image/png;base64,{b64}">'
                     f'<figcaption>{CAPTIONS.get(name, "")} <span class="muted">({html.escape(name)})</span>'
                     f'</figcaption></figure>')
    parts.append('<h2>Topics</h2>' + _table(['topic', 'messages'], sorted(s['counts'].items())))
    parts.append('<p class="muted">generated by <code>wavebias report</code></p></body></html>')
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write('\n'.join(parts))
    return path


def _json_safe(x):
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    return x


def make_report(data, outdir, skip_s=None, dpi=110, progress=None, directional_method='mem', budget=None):
    """Write the figures, ``report.html`` and ``report.json`` into ``outdir`` (created);
    returns the paths written (figures first, in page order). ``skip_s``: see `summarize`.
    ``budget``: the error budget, ``{'overall': ..., 'heads': [(name, ...), ...]}`` of
    `evaluation.error_budget` dicts (``wavebias report`` computes it with `wavebias evaluate`)."""
    import warnings
    os.makedirs(outdir, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)     # nan-means of empty cells
        return _make_report(data, outdir, skip_s, dpi, progress, directional_method, budget)


def _make_report(data, outdir, skip_s, dpi, progress, directional_method, budget=None):
    means = [_head_means(h, data) for h in data.get('heads', [])]
    summary = summarize(data, skip_s, means)
    if budget:
        summary['budget'] = budget
    steps = [
        ('bias_profiles.png', lambda p: plot_bias_profiles(data, means, p, dpi)),
        ('mean_profiles.png', lambda p: plot_mean_profiles(data, means, p, dpi)),
        ('spectrum.png', lambda p: plot_spectrum(data, p, dpi)),
        ('directional.png', lambda p: plot_directional(data, p, dpi, directional_method)),
        ('motion.png', lambda p: plot_motion(data, summary, p, dpi)),
        ('diagnostics.png', lambda p: plot_diagnostics(data, means, p, dpi)),
    ]
    figures = []
    for i, (name, draw) in enumerate(steps):
        if progress is not None:
            progress(i / (len(steps) + 1), name)
        figures.append(draw(os.path.join(outdir, name)))
    page = write_html(data, summary, figures, os.path.join(outdir, 'report.html'))
    js = os.path.join(outdir, 'report.json')
    with open(js, 'w', encoding='utf-8') as fh:
        json.dump(_json_safe(summary), fh, indent=1)
    if progress is not None:
        progress(1.0, 'done')
    return figures + [page, js]
