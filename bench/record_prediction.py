"""What a perfect motion sensor would predict from the same record: (d) split into the
record-and-method share and the sensing share.

The prediction error (d) of bench/correction_accuracy.py is the mean predicted bias minus the
kernels on the true sea (`truth/bias`: every component the simulator drew). The prediction
comes from spectra estimated over 1200-s windows of the platform's motion, and a finite record
of a sea does not hold that sea's spectrum exactly: components closer in frequency than the
inverse of the record beat, and their wave groups raise or lower the record's variance at
each frequency. Any estimator that sees only the record inherits some of that.

`record_prediction` measures it. It takes the platform's true wave displacement and
tilt (`semi_analytical_model.platform_kinematics` on the realised components, no sensor error,
no AHRS), estimates the spectrum from it as the spectrum node does (`wave_spectrum.estimate_spectrum`
with the node's default band, segments, resampling and noise floor; the true platform depth,
water depth, vertical path and through-the-water velocity), every ``update_s`` over the last
``window_s``, hands each spectrum to `bias_correction.BiasPredictor` as the correction node
does (the band [f_min, f_max], NaN where cut, the f^-5 tail up to f_max) with the platform's true
tilt law, and averages the predictions over the scored span, each ping taking the latest spectrum.
Then, with ``tb`` the true bias, ``P`` the node's mean prediction and ``Pr`` this one:

    (d) = P - tb = (Pr - tb)  +  (P - Pr)
                   perfect      sensing (the AHRS motion, sensor noise, the estimated gamma
                   sensor       and propulsion, the node's timing)

The perfect sensor's share holds the record's sampling and the method's own errors (the
spectral tail a subsurface platform's heave cannot resolve, the cos-2s shape, the lag of the
spectrum behind the pings). It is not an independent check of the estimator: the same estimator
runs on the true motion. Whether the method is biased is what the seed study here says: over
many seeds of one sea a biased method keeps the mean of Pr / tb away from 1; an unbiased one
leaves only the scatter, which falls as the record grows (test_bias_correction checks the
premise: on a sea the record holds exactly, the chain gives the kernels' bias to 0.3%).

The study (``main``): the reference case of correction_accuracy.py (surface vehicle, 0.3 m,
hydrostatic tilt, drifting; JONSWAP Hs 2 m, Tp 9 s, spread 30 deg; 4-beam 20 deg head, 50
cells), ``--seeds`` seeds, each scored over records of ``--hours`` hours (1 and 4 by
default; a record of T hours is the T-hour span after correction_accuracy.py's 1505 s of
settling): per record length, the perfect sensor's (d) / true bias (RMS over cells, as the matrix reports it)
and the projection Pr . tb / tb . tb: mean, SD over the seeds, the SE of the mean, the share of
seeds within 3%. Beside it, the bias the same record holds, Rb (`realised_bias`: the
semi-analytical model's noise-free beams over the scored pings, true attitude, no current),
its projection on tb, the correlation of the two projections over the seeds, and Pr - Rb: how
far the prediction is from what the record's profiles carry, which is what the wave-bias
residual (a) of a perfect sensor would be.

Run: .venv/bin/python bench/record_prediction.py [--seeds 12] [--hours 1,4] [--scenario NAME] [--plot PNG]
(~20-40 s per seed-hour on a 2-core AMD EPYC VM.)
"""
import argparse
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import numpy as np  # noqa: E402
from bench_common import machine_line  # noqa: E402

from wavebias_ros.bias_correction import BiasPredictor, PlatformState  # noqa: E402
from wavebias_ros.bias_kernels import predict  # noqa: E402
from wavebias_ros.semi_analytical_model import platform_kinematics, simulate  # noqa: E402
from wavebias_ros.wave_spectrum import attitude_tilt, estimate_spectrum  # noqa: E402

SAMPLE_S = 0.5  # the true motion at 2 Hz: the spectrum node's resampling rate


def _node_defaults():
    from wavebias_ros.ros.nodes.spectrum_processor import SpectrumProcessor
    return {k: p.default for k, p in SpectrumProcessor.PARAMETERS.items()}


def record_prediction(wavefield, scenario, window_s, update_s, first_spectrum_s, score_from_s, duration_s):
    """The mean bias a perfect motion sensor's spectra predict over the scored span (module docstring).

    ``wavefield``: the realised components (`scenarios.ScenarioData.wavefield`); ``scenario``:
    its `Scenario` (platform, sea, heads); spectra every ``update_s`` from ``first_spectrum_s``
    (the end of the first full window of motion), each over the last ``window_s``; the pings
    from ``score_from_s`` to ``duration_s`` take the latest one (one ping a second).
    Returns ``({head key (n_cells, 'up' | 'down'): mean predicted total (n_cells, 2) m/s}, hs)``
    with ``hs`` the spectra's Hs (m) in the scored span.
    """
    plat, sea = scenario.platform, scenario.sea
    if plat.manoeuvring:
        raise ValueError('record_prediction: a manoeuvring platform is not supported')
    p = _node_defaults()
    t = np.arange(0.0, duration_s, SAMPLE_S)
    kin = platform_kinematics(wavefield, plat, t)
    tilt = attitude_tilt(kin.attitude)
    times = np.arange(first_spectrum_s, duration_s + 1e-9, update_s)
    pings = np.arange(score_from_s, duration_s, 1.0)
    latest = np.searchsorted(times, pings, side='right') - 1
    used, counts = np.unique(latest[latest >= 0], return_counts=True)
    state = PlatformState(depth=plat.depth, tilt=plat.tilt, propulsion=plat.propulsion, heading=plat.heading,
                          water_depth=sea.water_depth, vertical_path=plat.vertical_path)
    sums, hs = {}, []
    for i, n in zip(used, counts):
        tk = times[i]
        m = (t > tk - window_s) & (t <= tk)
        est = estimate_spectrum(
            t[m], kin.displacement[m], tilt=tilt[m], window_s=window_s, f_min=p['f_min'], f_max=p['f_max'],
            platform_depth=plat.depth, water_depth=sea.water_depth, segment_s=p['segment_s'] or None,
            sample_rate=p['sample_rate_hz'], noise_floor=p['noise_floor'],
            propulsion=plat.propulsion_vector if plat.propulsion else None, vertical_path=plat.vertical_path)
        band = (est.frequency >= p['f_min']) & (est.frequency <= p['f_max'])
        f = est.frequency[band]

        def cut(x):
            return np.where(est.valid, x, np.nan)[band]
        bp = BiasPredictor()
        bp.set_spectrum(f, cut(est.energy), cut(est.a1), cut(est.b1), cut(est.a2), cut(est.b2),
                        tail_to_hz=float(f.max()))
        hs.extend([est.hs] * int(n))
        for h in scenario.heads:
            prof = bp.predict(h.head, state)
            key = head_key(prof.z)
            sums[key] = sums.get(key, 0.0) + n * prof.total[:, :2]
    total = float(counts.sum())
    return {k: v / total for k, v in sums.items()}, np.array(hs)


def realised_bias(wavefield, scenario, score_from_s, duration_s, chunk=300):
    """The wave bias the record itself holds: per head the mean over the scored pings (one a
    second) of the noise-free beams of the semi-analytical model (`semi_analytical_model.simulate`,
    true attitude: ``frame='earth'``, relative), no current, so that the true relative velocity is
    minus the platform's through-the-water velocity and the mean plus that velocity is the bias.
    {head key: (n_cells, 2) m/s}."""
    plat = scenario.platform
    if plat.manoeuvring:
        raise ValueError('realised_bias: a manoeuvring platform is not supported')
    t = np.arange(score_from_s, duration_s, 1.0)
    out = {}
    for h in scenario.heads:
        acc = 0.0
        for i in range(0, t.size, chunk):
            r = simulate(wavefield, plat, h.head, t[i:i + chunk], frame='earth', reference='relative')
            acc = acc + r.velocity[:, :, :2].sum(0)
        out[head_key(r.z)] = acc / t.size + np.asarray(plat.propulsion_vector, float)[:2]
    return out


def head_key(z):
    """A head as the benchmarks tell heads apart in an output bag: (cells, 'up' | 'down') from
    its cells' heights ``z``."""
    z = np.asarray(z, float).ravel()
    return (int(z.size), 'up' if z.size > 1 and z[-1] > z[0] else 'down')


def rms_over_cells(vec):
    """RMS over the cells (rows with every value finite) of the magnitude of (n_cells, k) vectors;
    NaN when no row is finite."""
    vec = np.asarray(vec, float)
    ok = np.all(np.isfinite(vec), 1)
    return float(np.sqrt(np.mean(np.sum(vec[ok] ** 2, 1)))) if ok.any() else math.nan


def main(argv=None):
    import correction_accuracy as ca
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='surface_down_hydro_drift_hs2')
    ap.add_argument('--seeds', type=int, default=12, help='seeds 1001, 1002, ...')
    ap.add_argument('--hours', default='1,4', help='record lengths scored (h), comma-separated')
    ap.add_argument('--plot', default=None, metavar='PNG',
                    help='draw Pr/tb against Rb/tb per seed and record length into this file')
    args = ap.parse_args(argv)
    if args.scenario not in ca.MATRIX:
        raise SystemExit(f'record_prediction: unknown scenario {args.scenario!r}')
    sc = ca.MATRIX[args.scenario][0]
    window, update = 1200.0, 60.0
    settle = ca.motion_start_s()
    skip = window + settle + ca.SKIP_MARGIN_S
    hours = [float(h) for h in args.hours.split(',')]
    sys.stdout.reconfigure(line_buffering=True)
    print(machine_line('what a perfect motion sensor predicts from the same record (bench/record_prediction.py)'))
    print(f'# {args.scenario}: {ca.describe(sc)}; spectra every {update:g} s over {window:g} s from '
          f'{settle + window:.0f} s, scored from {skip:.0f} s; seeds 1001..{1000 + args.seeds}')
    print('  Pr: the perfect sensor\'s mean prediction; tb: the kernels on the components (truth/bias); Rb: the '
          'bias the record holds (noise-free beams, true attitude); projections X.tb/tb.tb; RMS over cells')
    print(f'  {"hours":>5s} {"seeds":>5s} {"rms(Pr-tb)/rms(tb): mean":>25s} {"max":>6s} {"<= 3%":>6s} '
          f'{"Pr/tb: mean":>12s} {"SD":>6s} {"SE":>6s} {"Rb/tb: mean":>12s} {"SD":>6s} {"corr":>5s} '
          f'{"rms(Pr-Rb)/rms(tb): mean":>25s} {"<= 3%":>6s} {"Hs: mean":>9s} {"SD":>6s} {"wall s":>7s}')
    drawn = []
    for hrs in hours:
        t0 = time.perf_counter()
        rel, proj, rproj, rrel, hss = [], [], [], [], []
        end = skip + 3600.0 * hrs
        for seed in range(1001, 1001 + args.seeds):
            wf = sc.sea.wavefield(np.random.default_rng(seed))  # as simulate_scenario draws it
            pr, hs = record_prediction(wf, sc, window, update, settle + window, skip, end)
            rb = realised_bias(wf, sc, skip, end)
            for h in sc.heads:
                tb = predict(wf, sc.platform, h.head, attitude_corrected=True)
                tbv = tb.total[:, :2]
                key = head_key(tb.z)
                p, r = pr[key], rb[key]
                rel.append(rms_over_cells(p - tbv) / rms_over_cells(tbv))
                rrel.append(rms_over_cells(p - r) / rms_over_cells(tbv))
                proj.append(float(np.sum(p * tbv) / np.sum(tbv * tbv)))
                rproj.append(float(np.sum(r * tbv) / np.sum(tbv * tbv)))
            hss.append(float(np.median(hs)))
        rel, proj, rproj, rrel = (np.array(x) for x in (rel, proj, rproj, rrel))
        corr = float(np.corrcoef(proj, rproj)[0, 1]) if proj.size > 2 else math.nan
        print(f'  {hrs:5g} {args.seeds:5d} {100 * rel.mean():24.1f}% {100 * rel.max():5.1f}% '
              f'{np.mean(rel <= 0.03) * 100:5.0f}% {proj.mean():12.4f} {proj.std(ddof=1):6.4f} '
              f'{proj.std(ddof=1) / math.sqrt(proj.size):6.4f} {rproj.mean():12.4f} {rproj.std(ddof=1):6.4f} '
              f'{corr:5.2f} {100 * rrel.mean():24.1f}% {np.mean(rrel <= 0.03) * 100:5.0f}% '
              f'{np.mean(hss):9.3f} {np.std(hss, ddof=1):6.3f} {time.perf_counter() - t0:7.0f}')
        print('    per seed, Pr/tb: ' + ' '.join(f'{x:.3f}' for x in proj))
        print('    per seed, Rb/tb: ' + ' '.join(f'{x:.3f}' for x in rproj))
        drawn.append((hrs, proj, rproj))
    if args.plot:
        plot(drawn, args.scenario, args.plot)
        print(f'# figure: {args.plot}')


def plot(drawn, scenario, path):
    """Per seed and record length: the perfect sensor's prediction Pr/tb against the record's own
    bias Rb/tb, the line Pr = Rb and the 3% band of the (d) target."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.6, 5.0), dpi=120)
    lo = min(min(p.min(), r.min()) for _, p, r in drawn) - 0.01
    hi = max(max(p.max(), r.max()) for _, p, r in drawn) + 0.01
    ax.axhspan(0.97, 1.03, color='0.92', label='(d) within 3% of the true bias')
    ax.plot([lo, hi], [lo, hi], color='0.4', lw=1, ls='--', label='prediction = the bias the record holds')
    for (hrs, p, r), m in zip(drawn, 'os^Dv'):
        ax.plot(r, p, m, ms=5, alpha=0.8, label=f'{hrs:g} h records ({p.size} seeds)')
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel('bias the record holds / true bias (Rb.tb / tb.tb)')
    ax.set_ylabel("perfect sensor's prediction / true bias (Pr.tb / tb.tb)")
    ax.set_title(f'{scenario}: what one record allows', fontsize=9)
    ax.legend(fontsize=7, loc='lower right')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == '__main__':
    main()
