"""How much of the prediction error comes from the spectrum the correction node is given.

The nominal sea of a case of bench/correction_accuracy.py is laid on the spectrum
estimator's grid (1/240 Hz steps from 0.042 to 0.5 Hz, cos-2s spreading on 36 directions)
and cut where a subsurface platform's heave stops resolving it (Fs(k, z0) below the spectrum
node's noise floor, 0.1). The `bias_correction.BiasPredictor` then predicts each head's bias

* from the measured band alone (band),
* with the f^-5 tail the correction node adds above it (`spectrum_tail`, `spectra.extend_tail`),
* from the whole band (all: the predictor itself, its directional rebuild and the components
  it keeps, `WaveField.strongest`),
* and, for comparison, the kernels on the whole band's rebuilt spectrum less its components
  under 1e-5 of the variance: the cut the predictor made before 2026-12-20,

and each is compared with `bias_kernels.predict` on every component of the same spectrum:
RMS over the cells of |predicted - reference| / RMS |reference|. The sea is the nominal one,
not a measured one: this isolates what the tail model and the predictor cost, apart from the
estimation error of the spectrum (docs/correction.md, "The spectral tail of a subsurface
platform"). Propulsion is left out for the AUV (its encounter mapping is not what is measured
here) and kept for the glider-like vehicle.

Run: .venv/bin/python bench/prediction_spectrum.py
"""
import dataclasses
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from wavebias_ros.bias_correction import BiasPredictor, PlatformState, moments_of, spectrum_from_moments  # noqa: E402
from wavebias_ros.bias_kernels import predict  # noqa: E402
from wavebias_ros.dispersion import wavenumber  # noqa: E402
from wavebias_ros.spectra import DirectionalSpectrum, jonswap  # noqa: E402
from wavebias_ros.wave_kinematics import depth_profiles  # noqa: E402

import correction_accuracy  # noqa: E402
from bench_common import machine_line  # noqa: E402

FREQUENCY = np.arange(10, 121) / 240.0
NOISE_FLOOR = 0.1
CASES = ('float20_up_inertial_drift_hs2.5', 'float20_up_3beam20_inertial_drift_hs2.5',
         'float20_up_5beam25_hydro_drift_hs2', 'float30_down_hydro_drift_hs3', 'glider30_down_hydro_0.3_hs2',
         'auv10_updown_m05_with_1.5_hs1.5', 'surface_down_hydro_drift_hs4_tp14', 'surface_down_hydro_drift_hs2')


def _relative_rms(p, ref):
    return float(np.sqrt(np.mean(np.sum((p - ref) ** 2, 1)) / np.mean(np.sum(ref ** 2, 1))))


def case(name):
    sc, _ = correction_accuracy.MATRIX[name]
    s, f = sc.sea, FREQUENCY
    sea = DirectionalSpectrum.from_frequency_spectrum(f, jonswap(f, s.hs, s.tp), s.direction, s.spread, 36)
    energy = sea.frequency_spectrum()
    moments = moments_of(sea)
    plat = sc.platform
    if not name.startswith('glider'):
        plat = dataclasses.replace(plat, propulsion=0.0, track=None)
    _, fs, _ = depth_profiles(wavenumber(2 * np.pi * f, s.water_depth), np.array(-plat.depth), s.water_depth)
    band = fs >= NOISE_FLOOR
    every = sea.to_wavefield(depth=s.water_depth, rng=0)
    state = PlatformState(depth=plat.depth, tilt=plat.tilt, heading=plat.heading, propulsion=plat.propulsion,
                          water_depth=s.water_depth, vertical_path=plat.vertical_path)
    rows = []
    for head in sc.heads:
        ref = predict(every, plat, head.head, attitude_corrected=True).total[:, :2]
        row = {}
        for mode in ('band', 'tail', 'all'):
            e, a1, b1, a2, b2 = (np.array(x, float) for x in (energy, *moments))
            if mode != 'all':
                for x in (e, a1, b1, a2, b2):
                    x[~band] = np.nan
            bp = BiasPredictor()
            bp.set_spectrum(f, e, a1, b1, a2, b2, tail_to_hz=f[-1] if mode == 'tail' else None)
            row[mode] = _relative_rms(bp.predict(head.head, state).total[:, :2], ref)
        rebuilt = spectrum_from_moments(f, energy, *moments, 36)
        cut = rebuilt.to_wavefield(depth=s.water_depth, rng=0, min_variance=1e-5 * rebuilt.variance_per_cell().sum())
        row['cut'] = _relative_rms(predict(cut, plat, head.head, attitude_corrected=True).total[:, :2], ref)
        rows.append(row)
    return dict(band_hz=float(f[band].max()), m0_kept=float(energy[band].sum() / energy.sum()), heads=rows)


def main():
    print(machine_line('prediction from the nominal spectrum, against the kernels on every component'))
    print('| case | band kept | m0 kept | band only | with the tail | the whole band | the whole band, variance cut |')
    print('|---|---|---|---|---|---|---|')
    for name in CASES:
        r = case(name)
        cols = [' / '.join(f'{100 * h[m]:.1f}%' if m != 'all' else f'{100 * h[m]:.2f}%' for h in r['heads'])
                for m in ('band', 'tail', 'all', 'cut')]
        print(f'| `{name}` | <= {r["band_hz"]:.3f} Hz | {100 * r["m0_kept"]:.0f}% | ' + ' | '.join(cols) + ' |')


if __name__ == '__main__':
    main()
