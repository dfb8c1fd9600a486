"""Fleet figures of ``wavebias report OUTDIR`` (no ROS: the fleet tables in, files out).

Reads the tables `wavebias_ros.fleet_summary` wrote into OUTDIR (Parquet, or CSV without
pyarrow) and draws, into the report folder:

* ``fleet_sea_state.png``: Hs and Tp against time, one colour per platform (vehicle); the
  estimates with quality flags hollow;
* ``fleet_bias.png``: the wave bias across the fleet: left, the mean predicted bias of each
  bag and head (RMS over its cells) against the bag's Hs, with the bias in the data
  (attitude-corrected mean minus truth) where the bag has truth; right, the predicted bias
  of each cell against its depth, one line per bag and head;
* ``fleet.html``: both figures embedded, and one table row per bag (status and error,
  time span, pings, Hs, Tp, bias before and after correction).

matplotlib through its object-oriented API and the Agg canvas only, as `report`.
"""
import base64
import datetime
import html
import math
import os

import numpy as np

from . import fleet_summary

FIGURES = ('fleet_sea_state.png', 'fleet_bias.png')
_CYCLE = ('#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b', '#e377c2', '#7f7f7f',
          '#bcbd22', '#17becf')


def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def _num(v):
    return float(v) if v is not None and not (isinstance(v, float) and math.isnan(v)) else np.nan


def _colours(platforms):
    return {p: _CYCLE[i % len(_CYCLE)] for i, p in enumerate(sorted(set(platforms)))}


def _bags(summary):
    """One dict per bag (the first row of each), in table order."""
    out, seen = [], set()
    n = len(summary.get('bag', []))
    for i in range(n):
        b = summary['bag'][i]
        if b in seen:
            continue
        seen.add(b)
        out.append({k: v[i] for k, v in summary.items()})
    return out


def _heads(summary):
    """{(bag, head): {'platform', 'hs_m', 'predicted_bias_rms_mps', 'rms_bias_mps', 'z': [], 'bias': []}}."""
    out = {}
    for i in range(len(summary.get('bag', []))):
        if summary['head'][i] is None:
            continue
        key = (summary['bag'][i], summary['head'][i])
        e = out.setdefault(key, {'platform': summary['platform'][i], 'hs_m': _num(summary['hs_m'][i]),
                                 'predicted': _num(summary['predicted_bias_rms_mps'][i]),
                                 'measured': _num(summary['rms_bias_mps'][i]),
                                 'residual': _num(summary['rms_residual_mps'][i]), 'z': [], 'bias': []})
        e['z'].append(_num(summary['z_m'][i]))
        e['bias'].append(_num(summary['bias_mps'][i]))
    return out


def plot_sea_state(sea, path, dpi=110):
    import matplotlib.dates as mdates
    fig = _figure(10, 6.5)
    ax_h, ax_t = fig.add_subplot(2, 1, 1), None
    ax_t = fig.add_subplot(2, 1, 2, sharex=ax_h)
    plats = [p or '?' for p in sea.get('platform', [])]
    colours = _colours(plats)
    n = len(plats)
    if n == 0:
        ax_h.text(0.5, 0.5, 'no sea-state estimate in the fleet', ha='center', va='center', transform=ax_h.transAxes)
    by = {}
    for i in range(n):
        by.setdefault(plats[i], []).append(i)
    for p, idx in sorted(by.items()):
        idx = sorted(idx, key=lambda i: (sea['stamp_ns'][i] or 0))
        t = [datetime.datetime.fromtimestamp(sea['stamp_ns'][i] / 1e9, datetime.timezone.utc) for i in idx]
        flagged = np.array([bool(sea['flags'][i]) for i in idx])
        for ax, col in ((ax_h, 'hs_m'), (ax_t, 'tp_s')):
            y = np.array([_num(sea[col][i]) for i in idx])
            bags = [sea['bag'][i] for i in idx]
            # one line per bag (no line across the gap between two deployments)
            for b in dict.fromkeys(bags):
                sel = np.array([x == b for x in bags]) & ~flagged
                ax.plot([tt for tt, s in zip(t, sel) if s], y[sel], '-', color=colours[p], lw=1.2, alpha=0.8)
            ax.plot([tt for tt, f in zip(t, flagged) if not f], y[~flagged], 'o', color=colours[p], ms=4,
                    label=p if ax is ax_h else None)
            if flagged.any():
                ax.plot([tt for tt, f in zip(t, flagged) if f], y[flagged], 'o', mfc='none', color=colours[p], ms=4)
    ax_h.set_ylabel('Hs (m)')
    ax_t.set_ylabel('Tp (s)')
    ax_t.set_xlabel('time (UTC)')
    ax_t.xaxis.set_major_formatter(mdates.ConciseDateFormatter(ax_t.xaxis.get_major_locator()))
    for ax in (ax_h, ax_t):
        ax.grid(True, alpha=0.3)
    if n:
        ax_h.legend(title='platform', fontsize=8, loc='best')
    ax_h.set_title('Sea state across the fleet (hollow: estimates with quality flags)', fontsize=10, loc='left')
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return path


def plot_bias(summary, path, dpi=110):
    fig = _figure(11, 5)
    ax_s, ax_z = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    heads = _heads(summary)
    colours = _colours([e['platform'] or '?' for e in heads.values()])
    labelled = set()
    for (bag, head), e in sorted(heads.items()):
        c = colours[e['platform'] or '?']
        lab = (e['platform'] or '?') if (e['platform'] or '?') not in labelled else None
        labelled.add(e['platform'] or '?')
        ax_s.plot([e['hs_m']], [100 * e['predicted']], 'o', color=c, label=lab)
        if np.isfinite(e['measured']):
            ax_s.plot([e['hs_m']], [100 * e['measured']], 's', mfc='none', color=c)
            if np.isfinite(e['residual']):
                ax_s.plot([e['hs_m']], [100 * e['residual']], 'x', color=c)
        z, b = np.array(e['z']), np.array(e['bias'])
        o = np.argsort(z)
        ax_z.plot(100 * b[o], z[o], '-', color=c, lw=1.2, alpha=0.8)
    if not heads:
        for ax in (ax_s, ax_z):
            ax.text(0.5, 0.5, 'no processed profile in the fleet', ha='center', va='center', transform=ax.transAxes)
    ax_s.set_xlabel('Hs of the bag (m)')
    ax_s.set_ylabel('wave bias, RMS over cells (cm/s)')
    ax_s.set_title('o predicted; \u25a1 in the data, x after correction (truth)', fontsize=9, loc='left')
    ax_s.grid(True, alpha=0.3)
    if heads:
        ax_s.legend(title='platform', fontsize=8)
    ax_z.set_xlabel('|mean predicted wave bias| (cm/s)')
    ax_z.set_ylabel('z (m)')
    ax_z.set_title('per cell, one line per bag and head', fontsize=9, loc='left')
    ax_z.grid(True, alpha=0.3)
    fig.suptitle('Wave bias against Hs and depth across the fleet', fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return path


def _cm(v):
    v = _num(v)
    return f'{100 * v:.2f}' if np.isfinite(v) else ''


def _fmt(v, spec):
    v = _num(v)
    return format(v, spec) if np.isfinite(v) else ''


def write_html(summary, figures, path, outdir):
    rows = []
    for b in _bags(summary):
        rows.append([b['bag'], b['platform'] or '', b['status'], b['error'] or '', b['start_utc'] or '',
                     _fmt(b['duration_s'], '.0f'), b['pings'] if b['pings'] is not None else '',
                     _fmt(b['hs_m'], '.2f'), _fmt(b['tp_s'], '.1f'),
                     _cm(b['overall_rms_bias_mps']), _cm(b['overall_rms_residual_mps'])])
    head = ['bag', 'platform', 'status', 'error', 'start (UTC)', 'duration (s)', 'pings', 'Hs (m)', 'Tp (s)',
            'wave bias (cm/s, truth)', 'after correction (cm/s)']
    table = ('<table><tr>' + ''.join(f'<th>{html.escape(h)}</th>' for h in head) + '</tr>'
             + ''.join('<tr' + (' class="bad"' if r[2] != 'ok' else '') + '>'
                       + ''.join(f'<td>{html.escape(str(x))}</td>' for x in r) + '</tr>' for r in rows) + '</table>')
    imgs = []
    for f in figures:
        with open(f, 'rb') as fh:
            data = base64.b64encode(fh.read()).decode()
        imgs.append(f'<figure><img alt="{html.escape(os.path.basename(f))}" src="data:image/png;base64,{data}">'
                    f'</figure>')
    n_bad = sum(1 for r in rows if r[2] != 'ok')
    page = ('<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>wavebias fleet report</title>'
            '<style>body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;'
            'font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px}tr.bad td{background:#fde0dd}'
            'img{max-width:100%}</style></head><body>'
            f'<h1>Fleet report: {html.escape(str(outdir))}</h1>'
            f'<p>{len(rows)} bags, {n_bad} not ok (failed or truncated: see the error column).</p>'
            + table + ''.join(imgs) + '</body></html>')
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(page)
    return path


def make_fleet_report(outdir, report_dir, dpi=110):
    """Figures and fleet.html from OUTDIR's tables into ``report_dir``; returns the paths."""
    import warnings
    os.makedirs(report_dir, exist_ok=True)
    summary = fleet_summary.read_table(outdir, 'summary')
    try:
        sea = fleet_summary.read_table(outdir, 'sea_state')
    except FileNotFoundError:
        sea = {c[0]: [] for c in fleet_summary.SEA_STATE_COLUMNS}
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        figs = [plot_sea_state(sea, os.path.join(report_dir, FIGURES[0]), dpi),
                plot_bias(summary, os.path.join(report_dir, FIGURES[1]), dpi)]
    page = write_html(summary, figs, os.path.join(report_dir, 'fleet.html'), outdir)
    return figs + [page], _bags(summary)
