"""GPS-velocity and pressure aiding of the wave motion (issue 4): what each aid buys.

Data: the cases of `bench/ahrs_accuracy.py` (same seas, platforms, MEMS errors, 100 Hz IMU,
seed = case number), simulated by the semi-analytical model, plus:

* GPS velocity (surface cases): the scenario's GPS, the platform's true velocity (mean drift
  and waves) at 2 Hz with 0.05 m/s white noise per axis, the antenna at the IMU.
  Compared: the horizontal wave velocity of `wave_ahrs.run_batch` (the ahrs_node parameters of
  config/asv_down.yaml, whose own `gps_aiding` and velocity corner are overridden here) with
  the velocity high-pass corner at 35 s (the corner of the displacement, the earlier
  default), at 70 s (the node's default) and GPS-aided
  (``gps_aiding``, 5 s / 40 s time constants, corner 150 s), against the truth's wave
  velocity (``truth['wave_velocity']``: the platform's velocity minus its propulsion and
  Stokes drift). Printed: the RMS error of east and north together, in cm/s and in % of the
  true horizontal wave velocity's RMS.
* Pressure (subsurface cases): a glider-like depth profile is superimposed on the platform:
  dives of 20 m at 0.15 m/s with smooth turns (`dive_profile`), added to the specific force
  as ``R^T (0, 0, Z'')`` with the true attitude R; the pressure sensor (1 Hz, 10 Pa) reads the
  mean depth plus the dive and, on its isobar in deep water, no wave pressure. Compared: the
  heave error against the true wave heave unaided and pressure-aided (15 s crossover), with
  and without the dives; the heave of ``wavebias/motion`` (the fixed filter's displacement,
  ``adaptive_heave`` off, so that the aid is seen alone).

Statistics from ``--skip`` (300 s) on. Run: .venv/bin/python bench/motion_aiding.py
[--duration 1800] [--skip 300] (about 5 minutes on 2 cores).
"""
import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import ahrs_accuracy as A  # noqa: E402  (the cases and our parameters)
from bench_common import machine_line  # noqa: E402
from wavebias_ros import wave_ahrs  # noqa: E402
from wavebias_ros.motion_aiding import ATMOSPHERIC_PA, WATER_DENSITY  # noqa: E402
from wavebias_ros.scenarios import simulate_scenario  # noqa: E402

GPS_RATE, GPS_SIGMA = 2.0, 0.05
PRESSURE_RATE, PRESSURE_NOISE_PA = 1.0, 10.0


def dive_profile(t, depth=20.0, speed=0.15, turn_s=40.0, start=200.0):
    """Vertical position Z(t) (m, up) of a sawtooth of dives ``depth`` deep at ``speed``, its
    turns smoothed over ``turn_s`` (a moving average of the sawtooth's velocity); and Z''."""
    leg = depth / speed
    dt = float(t[1] - t[0])
    phase = np.floor(np.maximum(t - start, 0.0) / leg)
    w = np.where(t < start, 0.0, np.where(phase % 2 == 0, -speed, speed))
    n = max(1, int(round(turn_s / dt)))
    kernel = np.ones(n) / n
    w = np.convolve(w, kernel, mode='same')
    w = np.convolve(w, kernel, mode='same')  # twice: a continuous acceleration
    Z = np.cumsum(w) * dt
    return Z, np.gradient(w, t)


def simulate(case, duration, seed, gps=False):
    sc = A.scenario_of(case, duration)
    if gps:
        import dataclasses
        sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, gps_rate=GPS_RATE, gps_noise=GPS_SIGMA))
    return simulate_scenario(sc, duration=duration, seed=seed)


def run(d, accel=None, **kw):
    params = dict(A.our_params())
    params.update(kw.pop('params', {}))
    imu, mag = d.imu, d.mag
    return wave_ahrs.run_batch(imu['time'], imu['angular_velocity'],
                               imu['linear_acceleration'] if accel is None else accel,
                               mag['time'], mag['field'], **kw, **params)


def at_truth(res, tr, skip):
    ok = tr['time'] >= skip
    i = np.searchsorted(res.time, tr['time'][ok] - 1e-9)
    return i, ok


def gps_table(cases, duration, skip):
    print('\n## GPS-velocity aiding: horizontal wave velocity RMS error, cm/s (% of the true RMS)')
    print('| case | corner 35 s | corner 70 s (default) | GPS-aided, corner 150 s |')
    print('|---|---|---|---|')
    for num, case in cases:
        d = simulate(case, duration, num, gps=True)
        tr = d.truth
        fixes = (d.gps['time'], d.gps['velocity'], d.gps['sigma'] ** 2)
        cells = []
        for kw in (dict(params=dict(velocity_highpass_period_s=35.0, gps_aiding=False)),
                   dict(params=dict(velocity_highpass_period_s=70.0, gps_aiding=False)),
                   dict(gps=fixes, params=dict(gps_aiding=True, velocity_highpass_period_s=150.0))):
            r = run(d, **kw)
            i, ok = at_truth(r, tr, skip)
            true = tr['wave_velocity'][ok, :2]
            e = r.velocity[i, :2] - true
            rms = math.sqrt(float(np.mean(np.sum(e ** 2, axis=1))))
            ref = math.sqrt(float(np.mean(np.sum(true ** 2, axis=1))))
            cells.append(f'{100 * rms:.2f} ({100 * rms / ref:.1f}%)')
        print(f'| {case.name} | ' + ' | '.join(cells) + ' |', flush=True)


def pressure_table(cases, duration, skip):
    print('\n## Pressure aiding: heave RMS error, cm, with and without glider dives (20 m at 0.15 m/s)')
    print('| case | no dives, unaided | no dives, aided | dives, unaided | dives, aided |')
    print('|---|---|---|---|---|')
    for num, case in cases:
        d = simulate(case, duration, num)
        tr = d.truth
        t = d.imu['time']
        if tr['time'].size != t.size:
            raise SystemExit('motion_aiding: expected the truth at every IMU sample')
        z0 = case.platform.z0
        Z, Zdd = dive_profile(t)
        accel_dive = d.imu['linear_acceleration'] + np.einsum('tji,tj->ti', tr['attitude'],
                                                               np.stack([0 * Zdd, 0 * Zdd, Zdd], axis=1))
        step = int(round(1.0 / (PRESSURE_RATE * float(t[1] - t[0]))))
        pt = t[::step]
        rng = np.random.default_rng(100 + num)
        g = 9.81

        def pressure(with_dive):
            depth = -z0 - (Z[::step] if with_dive else 0.0)
            return pt, ATMOSPHERIC_PA + WATER_DENSITY * g * depth + rng.normal(0, PRESSURE_NOISE_PA, pt.size)
        cells = []
        for with_dive in (False, True):
            acc = accel_dive if with_dive else None
            for aided in (False, True):
                kw = dict(params=dict(adaptive_heave=False))
                if aided:
                    kw = dict(pressure=pressure(with_dive), params=dict(pressure_aiding=True, adaptive_heave=False))
                r = run(d, accel=acc, **kw)
                i, ok = at_truth(r, tr, skip)
                e = r.displacement[i, 2] - tr['displacement'][ok, 2]
                cells.append(f'{100 * math.sqrt(float(np.mean(e ** 2))):.2f}')
        print(f'| {case.name} | ' + ' | '.join(cells) + ' |', flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=1800.0)
    ap.add_argument('--skip', type=float, default=300.0)
    args = ap.parse_args(argv)
    print(machine_line('bench/motion_aiding.py'))
    print(f'# {args.duration:g} s per case, statistics from {args.skip:g} s; GPS {GPS_RATE:g} Hz, '
          f'{GPS_SIGMA:g} m/s; pressure {PRESSURE_RATE:g} Hz, {PRESSURE_NOISE_PA:g} Pa')
    surface = [(i + 1, c) for i, c in enumerate(A.CASES) if c.platform.depth < 1]
    sub = [(i + 1, c) for i, c in enumerate(A.CASES) if c.platform.depth >= 1]
    gps_table(surface, args.duration, args.skip)
    pressure_table(sub, args.duration, args.skip)


if __name__ == '__main__':
    main()
