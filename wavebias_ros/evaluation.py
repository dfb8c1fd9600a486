"""Scores of processed data against the truth (no ROS): profiles, attitude, heave, sea state.

The truth for a relative profile: what an unbiased ADCP would report on average, the
Eulerian current at each cell minus the Eulerian current at the platform's depth minus the
platform's through-the-water velocity (docs/interfaces.md). The mean wave bias of a
profile is its time mean minus that truth.
"""
import numpy as np

from .rotations import rpy_from_matrix, matrix_from_quaternion


def profile_scores(z, mean_attitude_corrected, mean_bias_corrected, truth_relative, standard_error=None):
    """Per-cell wave bias before and residual after bias correction, and RMS over cells.

    All arrays (n_cells, 2) (u, v) except z (n_cells,). RMS over cells of the vector
    magnitude; ``ratio`` is residual / bias (the fraction of the wave bias left).
    """
    bias = np.asarray(mean_attitude_corrected) - truth_relative
    resid = np.asarray(mean_bias_corrected) - truth_relative
    ok = np.all(np.isfinite(bias), 1) & np.all(np.isfinite(resid), 1)
    rms_b = float(np.sqrt(np.mean(np.sum(bias[ok] ** 2, 1)))) if ok.any() else float('nan')
    rms_r = float(np.sqrt(np.mean(np.sum(resid[ok] ** 2, 1)))) if ok.any() else float('nan')
    out = dict(z=np.asarray(z).tolist(), bias=bias.tolist(), residual=resid.tolist(),
               rms_bias=rms_b, rms_residual=rms_r,
               ratio=rms_r / rms_b if rms_b > 0 else float('nan'), cells=int(ok.sum()))
    if standard_error is not None:
        se = np.asarray(standard_error)
        ok_se = np.all(np.isfinite(se), 1)
        out['rms_standard_error'] = (float(np.sqrt(np.mean(np.sum(se[ok_se] ** 2, 1)))) if ok_se.any()
                                     else float('nan'))
    return out


def prediction_scores(predicted, true_bias):
    """RMS over cells of the true wave bias and of the error of its prediction (m/s), both
    (n_cells, 2) (u, v) means; {} when no cell has both."""
    predicted, true_bias = np.asarray(predicted, float), np.asarray(true_bias, float)
    ok = np.all(np.isfinite(predicted), 1) & np.all(np.isfinite(true_bias), 1)
    if not ok.any():
        return {}
    return dict(true_bias_rms=float(np.sqrt(np.mean(np.sum(true_bias[ok] ** 2, 1)))),
                prediction_error_rms=float(np.sqrt(np.mean(np.sum((predicted[ok] - true_bias[ok]) ** 2, 1)))))


def attitude_scores(q_estimate, q_truth):
    """RMS errors (deg) of roll, pitch and heading between two quaternion series (n, 4) (w, x, y, z)."""
    Re, Rt = matrix_from_quaternion(q_estimate), matrix_from_quaternion(q_truth)
    re, pe, ye = rpy_from_matrix(Re)
    rt, pt, yt = rpy_from_matrix(Rt)
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    d = np.rad2deg(np.stack([wrap(re - rt), wrap(pe - pt), wrap(ye - yt)], 1))
    rms = np.sqrt(np.nanmean(d ** 2, 0))
    return dict(roll_rms_deg=float(rms[0]), pitch_rms_deg=float(rms[1]), heading_rms_deg=float(rms[2]),
                samples=int(len(d)))


def heave_scores(z_estimate, z_truth):
    """RMS heave error (m) and as % of the true heave standard deviation."""
    e = np.asarray(z_estimate) - np.asarray(z_truth)
    rms = float(np.sqrt(np.nanmean(e ** 2)))
    sd = float(np.nanstd(z_truth))
    return dict(heave_rms_m=rms, heave_std_m=sd, heave_rms_percent=100 * rms / sd if sd > 0 else float('nan'),
                samples=int(len(e)))


def platform_current(current, truth_sea):
    """The mean Eulerian current (east, north; m/s) that the platform itself takes.

    ``current`` (z, u, v) is the ``truth/current`` profile, ``truth_sea`` the
    ``truth/sea_state`` values (floats). A heaving platform takes the current at its
    instantaneous height: the simulator writes the time mean it sampled as
    ``platform_current_east_mps`` / ``platform_current_north_mps`` (docs/correction.md, "The
    truth of a heaving platform"); a bag without them falls back to the profile at the mean
    depth, current(z0).
    """
    if 'platform_current_east_mps' in truth_sea and 'platform_current_north_mps' in truth_sea:
        return np.array([float(truth_sea['platform_current_east_mps']),
                         float(truth_sea['platform_current_north_mps'])])
    zc, uc, vc = current
    z0 = -float(truth_sea.get('platform_depth_m', 0.0))
    return np.array([np.interp(z0, zc, uc), np.interp(z0, zc, vc)])


def relative_truth(z, current, truth_sea):
    """The true relative profile (n_cells, 2) at cell heights ``z``: current(z) minus the mean
    current the platform takes (`platform_current`) minus its through-the-water velocity
    (``propulsion_east_mps``, ``propulsion_north_mps``)."""
    zc, uc, vc = current
    z = np.asarray(z, float)
    up = np.array([float(truth_sea.get('propulsion_east_mps', 0.0)),
                   float(truth_sea.get('propulsion_north_mps', 0.0))])
    return np.stack([np.interp(z, zc, uc), np.interp(z, zc, vc)], 1) - platform_current(current, truth_sea) - up


def platform_velocity_at(t, velocity, at):
    """(n, 2) a manoeuvring platform's through-the-water velocity (east, north) at the times
    ``at``, linearly between its samples (``t`` (m,), ``velocity`` (m, 2), the same clock).

    Its mean over the pings is the propulsion of the relative truth of those pings
    (`relative_truth`): a platform whose speed and heading change has, over the pings of a
    head, another mean than over the whole run.

    Examples
    --------
    >>> platform_velocity_at([0.0, 10.0], [[0.0, 1.0], [1.0, 1.0]], [5.0])
    array([[0.5, 1. ]])
    """
    t, v = np.asarray(t, float), np.asarray(velocity, float).reshape(-1, 2)
    at = np.asarray(at, float)
    order = np.argsort(t, kind='stable')
    t, v = t[order], v[order]
    return np.column_stack([np.interp(at, t, v[:, 0]), np.interp(at, t, v[:, 1])])


def with_platform_velocity(truth_sea, velocity):
    """``truth_sea`` with a manoeuvring platform's propulsion (``propulsion_east_mps``,
    ``propulsion_north_mps``) replaced by the mean of ``velocity`` (n, 2), its through-the-water
    velocity at the pings (`platform_velocity_at`): the propulsion of their relative truth
    (`relative_truth`), which `wavebias evaluate` and `wavebias report` subtract.

    >>> with_platform_velocity({'hs_m': 2.0}, [[0.0, 1.0], [1.0, 1.0]])
    {'hs_m': 2.0, 'propulsion_east_mps': 0.5, 'propulsion_north_mps': 1.0}
    """
    up = np.asarray(velocity, float).reshape(-1, 2).mean(0)
    return dict(truth_sea, propulsion_east_mps=float(up[0]), propulsion_north_mps=float(up[1]))


def batch_block_s(span_s):
    """The batch-means block (s) for a record of ``span_s``: 120 s (long against the wave
    groups of any sea here) when at least 10 such blocks fit, else 60 s (a short record; its
    standard error is then itself uncertain by ~1/sqrt(2 (B - 1)))."""
    return 120.0 if span_s >= 1200.0 else 60.0


def batch_means_se(t, x, block_s, min_blocks=4):
    """Standard error of the time mean of a correlated series by batch means.

    ``t`` (n,) s, ``x`` (n, ...) with NaN for missing samples. The record is cut into blocks of
    ``block_s`` (the last, incomplete one is dropped when shorter than half a block); with B
    block means m_b, ``SE = std(m_b, ddof=1) / sqrt(B)``, per element of x. The blocks must be
    long against the correlation time of x (for an AR(1) series of coefficient phi sampled at
    dt, against dt / (1 - phi)); then the block means are independent and this is unbiased
    for the mean over the whole record, where the independent-sample formula std / sqrt(n)
    is short by sqrt((1 + phi) / (1 - phi)). For a purely oscillatory part (wave orbital
    velocities, whose record mean falls like 1/T) it is conservative. Returns
    ``(se, n_blocks)``; se is NaN when fewer than ``min_blocks`` blocks fit.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(1)
    >>> x = rng.normal(size=40000)
    >>> se, nb = batch_means_se(np.arange(x.size, dtype=float), x, 400.0)
    >>> nb, bool(abs(se * np.sqrt(x.size) - 1) < 0.2)
    (100, True)
    """
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    if t.size == 0:
        return np.full(x.shape[1:], np.nan), 0
    k = np.floor((t - t[0]) / float(block_s)).astype(int)
    span = t[-1] - t[0]
    nb = int(k.max()) + 1
    if nb > 1 and span - (nb - 1) * block_s < 0.5 * block_s:
        keep = k < nb - 1
        k, x, nb = k[keep], x[keep], nb - 1
    means = []
    for b in range(nb):
        sel = k == b
        if sel.any():
            with np.errstate(all='ignore'):
                means.append(np.nanmean(x[sel], axis=0))
    means = np.array(means)
    if len(means) < min_blocks:
        return np.full(x.shape[1:], np.nan), len(means)
    with np.errstate(all='ignore'):
        n_ok = np.sum(np.isfinite(means), axis=0)
        se = np.nanstd(means, axis=0, ddof=1) / np.sqrt(np.maximum(n_ok, 1))
    return np.where(n_ok >= min_blocks, se, np.nan), len(means)


def systematic_rms(rms, se):
    """The RMS over cells with the sampling scatter taken out, sqrt(max(rms^2 - se^2, 0)):
    E[rms^2] = (systematic part)^2 + (RMS of the per-cell SE)^2 when the cells' sampling errors
    are unbiased, so this estimates what a longer record would converge to (0 when the
    part is within its sampling error)."""
    if not (np.isfinite(rms) and np.isfinite(se)):
        return float(rms)
    return float(np.sqrt(max(rms * rms - se * se, 0.0)))


def _rms_cells(vec):
    vec = np.asarray(vec, float)
    ok = np.all(np.isfinite(vec), 1)
    return float(np.sqrt(np.mean(np.sum(vec[ok] ** 2, 1)))) if ok.any() else float('nan')


BUDGET_PARTS = ('total', 'wave_residual', 'attitude', 'prediction', 'realised_minus_theory')


def error_budget(t, attitude_corrected, bias_corrected, attitude_corrected_true, predicted,
                 truth_relative, true_bias=None, block_s=120.0, prediction_block_s=None):
    """The error of the mean bias-corrected profile, split into its parts (one head).

    Per ping (n pings, n_cells, 2 (u, v)), the same pings and cells: the node's
    attitude-corrected profile A (AHRS attitude), its bias-corrected profile C = A - P, the
    same pings rotated with the true attitude A* (the true-attitude twin), the predicted bias
    P; ``truth_relative`` (n_cells, 2) the true relative current, ``true_bias`` (n_cells, 2)
    the bias the kernels give with the true sea, platform and tilt law (``truth/bias``).
    Means over the pings (overbar), per cell, as vectors:

    * total error  E = mean(C) - truth                     what the user gets
    * (b) attitude  B = mean(A) - mean(A*)                  the AHRS attitude error
    * (a) wave-bias residual  W = mean(A* - P) - truth      so that E = W + B exactly
    * (d) prediction error  D = mean(P) - true_bias
    * realised minus theory  S = mean(A*) - truth - true_bias   so that W = S - D exactly:
      the sampling error of the record, the ADCP noise, and any error of the theory or the truth
    * (c) sampling: the batch-means standard error (`batch_means_se`, ``block_s`` blocks) of
      the mean of the per-ping wave residual A* - P - truth: the uncertainty of W (and of E).

    The prediction P is not a per-ping series: each ping takes the bias of the latest spectrum,
    estimated over the motion of the last ``window_s`` (the spectrum node's window; 1200 s by
    default), so P is correlated over that window, ten times the 120 s blocks. Batch means of
    P over blocks shorter than its window underestimate the uncertainty of D by about
    sqrt(window / block) (3x for 1200 s against 120 s). With ``prediction_block_s`` (the
    window), D's uncertainty uses blocks of that length (at least ``block_s``) and needs only
    3 of them; fewer fit (a record shorter than three windows): NaN, no figure rather than a
    figure too small. The other parts keep ``block_s``.

    Each part gets its RMS over the cells of the vector magnitude (cm/s scale is the caller's),
    its per-cell vector, and, as its uncertainty, the RMS over cells of the batch-means SE of
    its own per-ping series, and ``systematic`` = `systematic_rms` (the RMS with that scatter
    taken out). The RMS values do not add; the vectors do. ``raw_wave_bias`` is
    mean(A*) - truth (the wave bias with the attitude error taken out), ``raw_bias`` mean(A) -
    truth (what the user would get uncorrected); ``wave_ratio`` = rms(W) / rms(raw_wave_bias).

    Returns a dict of floats (m/s) and lists.
    """
    t = np.asarray(t, float)
    A, C, As, P = (np.asarray(a, float) for a in (attitude_corrected, bias_corrected,
                                                    attitude_corrected_true, predicted))
    ok = np.isfinite(A) & np.isfinite(C) & np.isfinite(As) & np.isfinite(P)
    A, C, As, P = (np.where(ok, a, np.nan) for a in (A, C, As, P))
    truth = np.asarray(truth_relative, float)
    series = {'total': C - truth, 'attitude': A - As, 'wave_residual': As - P - truth,
              'raw_bias': A - truth, 'raw_wave_bias': As - truth}
    if true_bias is not None:
        tb = np.asarray(true_bias, float)
        series['prediction'] = P - tb
        series['realised_minus_theory'] = As - truth - tb
    out = {'pings': int(len(t)), 'block_s': float(block_s)}
    for name, x in series.items():
        with np.errstate(all='ignore'):
            m = np.nanmean(x, axis=0)
        if name == 'prediction' and prediction_block_s:
            se, _ = batch_means_se(t, x, max(block_s, float(prediction_block_s)), min_blocks=3)
        else:
            se, nb = batch_means_se(t, x, block_s)
            out['blocks'] = nb
        rms, se_rms = _rms_cells(m), _rms_cells(se)
        out[name] = dict(rms=rms, se=se_rms, systematic=systematic_rms(rms, se_rms), mean=m.tolist(),
                         mean_over_cells=np.nanmean(m, axis=0).tolist())
    if 'prediction' in out:
        out['prediction']['block_s'] = max(block_s, float(prediction_block_s or 0.0))
    w = out['wave_residual']
    # (c): the sampling error of the record: the SE of the mean wave residual; its own
    # relative uncertainty is ~ 1 / sqrt(2 (B - 1)) (a chi distribution with B - 1 dof)
    out['sampling'] = dict(rms=w['se'], se=w['se'] / np.sqrt(2.0 * max(out['blocks'] - 1, 1)))
    iid_n = np.sum(np.isfinite(series['wave_residual'][..., 0]), 0)
    with np.errstate(all='ignore'):
        iid = np.nanstd(series['wave_residual'], 0) / np.sqrt(np.maximum(iid_n, 1))[:, None]
    out['sampling']['iid'] = _rms_cells(iid)
    rw = out['raw_wave_bias']['rms']
    out['wave_ratio'] = w['rms'] / rw if rw > 0 else float('nan')
    rb = out['raw_bias']['rms']
    out['total_ratio'] = out['total']['rms'] / rb if rb > 0 else float('nan')
    if 'prediction' in out:
        tbr = _rms_cells(tb)
        out['true_bias_rms'] = tbr
        out['prediction_ratio'] = out['prediction']['rms'] / tbr if tbr > 0 else float('nan')
    return out
