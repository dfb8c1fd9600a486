"""Speed of the semi-analytical model and of the analytic bias kernels.

Prints, for each case, the median and best wall time over repeated runs and the ratio
to its target (issue 2): the paper's default case (one wave, 21 cells, 5 beams, 400 time
steps) in under 3 ms -- the authors' Octave model takes about 6 ms for it, a figure quoted
from the issue, not run here; a 3D broadband case (64 components from spread directions,
4 beams, 50 cells, one hour at 2 Hz) in under 5 s. Also the analytic prediction over a
64 x 72 directional spectrum, which the correction node will evaluate on board.

Run: .venv/bin/python bench/model_speed.py
"""
import os
import platform as _platform
import time

import numpy as np

from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.bias_kernels import predict
from wavebias_ros.dispersion import GRAVITY
from wavebias_ros.platform import Platform
from wavebias_ros.semi_analytical_model import simulate
from wavebias_ros.spectra import DirectionalSpectrum, jonswap
from wavebias_ros.wave_kinematics import WaveField


def timeit(fn, repeat, warmup=2):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.min(ts))


def main():
    print(f'# wavebias_ros model speed -- {time.strftime("%Y-%m-%d %H:%M")} on {_platform.node()}, '
          f'{os.cpu_count()} cores, {_platform.processor() or _platform.machine()}, numpy {np.__version__}')
    rows = []

    k = 0.1
    om = np.sqrt(GRAVITY * k)
    f1 = WaveField([0.2], [om], [270.0], [0.0])
    head5 = ADCPHead(5, 25.0, 'down', np.arange(1, 22) * 0.5)
    t400 = np.arange(400) * (2 * np.pi / om) / 400
    plat = Platform(depth=0.0, tilt='hydrostatic')
    med, best = timeit(lambda: simulate(f1, plat, head5, t400), 300)
    rows.append(('paper default: 1 wave, 5 beams x 21 cells, 400 steps', med, best, 3e-3))

    rng = np.random.default_rng(0)
    freq = np.linspace(0.05, 0.4, 64)
    amp = np.sqrt(2 * jonswap(freq, 2.0, 8.0) * (freq[1] - freq[0]))
    f64 = WaveField(amp, 2 * np.pi * freq, rng.normal(300.0, 25.0, 64), rng.uniform(0, 2 * np.pi, 64))
    head4 = ADCPHead(4, 20.0, 'down', np.arange(1, 51) * 1.0)
    t1h = np.arange(7200) * 0.5
    plat4 = Platform(depth=0.0, tilt='hydrostatic', heading=40.0)
    med, best = timeit(lambda: simulate(f64, plat4, head4, t1h), 3, warmup=1)
    rows.append(('3D broadband: 64 components, 4 beams x 50 cells, 1 h at 2 Hz', med, best, 5.0))

    spec = DirectionalSpectrum.from_frequency_spectrum(freq, jonswap(freq, 2.0, 8.0), 300.0, 30.0, 72)
    wf = spec.to_wavefield(rng=1)
    med, best = timeit(lambda: predict(wf, plat4, head4), 10)
    rows.append((f'analytic prediction: {len(wf)} components (64 f x 72 dir), 4 x 50', med, best, None))

    print(f'{"case":66s} {"median":>10s} {"best":>10s} {"target":>8s} {"median/target":>14s}')
    for name, med, best, target in rows:
        tgt = '' if target is None else f'{target:g} s'
        ratio = '' if target is None else f'{med / target:.2f}'
        print(f'{name:66s} {med * 1e3:8.2f}ms {best * 1e3:8.2f}ms {tgt:>8s} {ratio:>14s}')


if __name__ == '__main__':
    main()
