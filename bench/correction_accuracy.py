"""Accuracy of the wave-bias correction, the whole chain as the nodes run it, on a scenario matrix.

Data: `wavebias_ros.scenarios.simulate_scenario` (the semi-analytical model sampled along every
tilted beam, MEMS IMU, magnetometer, GPS or pressure, ADCP noise) on a matrix of 21 scenarios
(`MATRIX`) built with dataclasses.replace from `scenarios.SCENARIOS`: directional JONSWAP seas
(cos-2s spreading) with Hs 1-4 m and Tp 6-14 s, one monochromatic wave, a bimodal sea (swell
plus wind sea); surface (0.3-1 m) and subsurface (10-30 m) platforms: drifting and propelled
surface vehicles, floats, a glider-like vehicle (0.3 m/s at 30 m, level), propelled AUVs with
one and two heads; down-, up- and up-and-downward heads with 3, 4 and 5 beams at 20 and 25 deg;
hydrostatic, inertial and intermediate (gamma = -0.5) tilt; deep water and finite depth (20 and
30 m). Seeds: the index in the matrix + 1, and more for the reference case (`EXTRA_SEEDS`).
Each scenario has its own node parameters (`params_for`: platform depth, propulsion,
configured gamma -- the fallback of the estimated one --, water depth, spectrum window),
written into a temporary parameters YAML.

The full run scores 3600 s per run (>= 1 h; 5105 s simulated) in the order of `PRIORITY` (one
of every kind first), the wavy runs before their calm twins; with ``--results DIR`` every run
is written there the moment it is done (``<name>@<seed>[_calm].pkl``, and its error budget as
``.json``) and a rerun skips what is there, so a run cut short counts: ``--table DIR`` prints
the tables of whatever finished. ``--quick`` is the smoke test (4 scenarios, 1200 s scored).

The error budget (first table): `wavebias evaluate`'s (`evaluation.error_budget`, over the
scored span): the total error of the mean bias-corrected profile; (a) the wave-bias residual,
from the true-attitude twin of the same pings; (b) the attitude part; (c) the batch-means
sampling error; (d) the prediction error against truth/bias; each +- its batch-means SE.
Targets (issue 16): (a) <= 10% of the wave bias in every scenario (aim 5%) and < 0.2 cm/s
where the wave bias is under 2 cm/s; (d) <= 3% of the true bias. The truth is the true
relative current with the mean current the platform actually samples
(`evaluation.relative_truth`).

Chain: the bag goes through `suite.process_bag` -- the AHRS, spectrum and correction
processors as `wavebias process` runs them, deterministic: estimated attitude, estimated
spectrum, estimated gamma (`use_estimated_gamma: true`), pressure depth where there is a
pressure sensor.

Scoring (this script reads the output bag itself; the logic is `wavebias evaluate`'s): pings
from ``skip`` s on (the AHRS node's first motion output -- levelling plus the motion filters'
settling, 185 s -- plus the spectrum's first window plus 120 s) whose bias prediction is valid;
per head (heads told apart by their number of cells and direction) and cell, the time mean of
the attitude-corrected profile (`wavebias/profile/attitude_corrected`) minus the true relative
current (the Eulerian current at the cell minus that at the platform minus the through-the-water
velocity) is the *uncorrected wave bias*, the mean of `wavebias/profile/bias_corrected` minus the
same truth the *residual*; each is reduced to the RMS over the cells of all heads of the vector
(u, v) magnitude (cm/s).

Also, per scenario:

* the section-8 estimator (the paper's "Prospects for mitigation": the frame-rotation bias
  measured as the difference of the profiles with and without attitude correction, the other
  biases inferred through Table 1) from the correction node's `wavebias/profile/averaged`
  (fields read by name: u_corrected2, v_corrected2, ...; weighted by n over the averaging
  windows inside the scored span); 'n/a' when the node has no such output;
* the calm twin: the same scenario, sensors and seed with Hs = 0.01 m (the random draws are
  the same: same phases, same sensor biases and noise); its attitude-corrected mean minus the
  truth is the chain's non-wave error (heading error times the through-the-water velocity,
  the AHRS tilt error, ADCP noise...), a floor the residual cannot go below;
* the prediction error: the mean predicted bias (`wavebias/profile/bias`) against the mean of
  `truth/bias` (the same kernels with the true sea, platform, gamma and depth), RMS over cells;
* (d) split: a perfect motion sensor's prediction from the same record (bench/record_prediction.py:
  the true motion through the spectrum node's estimator and the correction node's predictor)
  minus `truth/bias` -- the record's sampling and the method's own error --, and the node's
  prediction minus that one -- the sensing's share (columns "d perf" and "d sens");
  ``--add-record DIR`` computes it for runs written before it existed (the realised sea drawn
  again and checked against their truth/bias);
* the oracle residual: the uncorrected bias minus `truth/bias` -- what the residual would be
  with a perfect spectrum, gamma and platform state (the model/theory error plus the sampling
  error plus the non-wave error);
* the wave-only figures: the calm twin's per-cell error vector subtracted from both the
  uncorrected bias and the residual (their non-wave errors are the same: same attitude
  errors to 0.01 deg, same ADCP noise draws), i.e. how much of the *wave* bias is removed;
* the sampling error of the means: batch means over 120 s blocks of the per-ping residual
  (std of the block means / sqrt(blocks)). `wavebias evaluate`'s "noise floor" treats the
  pings as independent (std / sqrt(N)), which the wave orbital velocities are not: their
  time mean falls like 1/T, not 1/sqrt(T), so that figure (also printed) overstates it.

Targets (the issue): the residual is at most 10% of the uncorrected wave bias in every
scenario (aim for 5%), and under 1 cm/s wherever the uncorrected bias is under 10 cm/s.
Per-ping processing under 1 ms for 4 beams x 50 cells (median): `CorrectionProcessor.handle`
of each ping timed in this process (alone, after the parallel runs) on a 50-cell scenario's
messages, every ping delivered after the attitude sample that covers it (so that its own
handle call processes it, as live; rclpy-deserialized messages, as a node gets them), after
the spectrum has arrived and 30 pings more; wall-clock median, p90, p99, max, and the calling
thread's CPU time (immune to other processes on a shared machine); live (asynchronous: true,
the bias prediction of each new spectrum in the worker thread, let finish before the next ping
as it does in real time, where it takes ~0.1 s and pings come 0.5-1 s apart) and inline
(asynchronous: false, as `wavebias process`: that prediction inside one ping's call, i.e.
every 60th ping). The live latency targets are bench/live_latency.py's (not run here).

Not a test: nothing fails on a missed target.

Run: .venv/bin/python bench/correction_accuracy.py [--quick] [--scenarios a,b] [--duration S]
     [--window S] [--jobs N] [--no-calm] [--no-seeds] [--no-timing | --timing-only] [--keep DIR]
     [--results DIR] [--table DIR] [--list]
(full: 21 scenarios + 2 seeds + calm twins = 46 runs x 5105 s, about 2.5 CPU-minutes a run and
 10-70 s more per wavy run for the perfect sensor's prediction;
 --quick: 4 scenarios + twins x 2105 s with a 600 s spectrum window, 1200 s scored.
 In the background: nice -n 10 ... --jobs 1 --results DIR, then --table DIR.)
"""
import argparse
import dataclasses
import logging
import math
import multiprocessing
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import numpy as np  # noqa: E402
import yaml  # noqa: E402
from bench_common import machine_line, pct, steal_seconds  # noqa: E402
from record_prediction import head_key as _head_key, record_prediction, rms_over_cells as _rms  # noqa: E402

from wavebias_ros.beam_geometry import ADCPHead  # noqa: E402
from wavebias_ros.bias_kernels import predict  # noqa: E402
from wavebias_ros.evaluation import platform_current  # noqa: E402
from wavebias_ros.platform import Platform  # noqa: E402
from wavebias_ros.scenarios import SCENARIOS, Head, Sea, Sensors, simulate_scenario  # noqa: E402

TARGET_RATIO = 0.10
AIM_RATIO = 0.05
TARGET_SMALL_BIAS = 0.10     # m/s: below this uncorrected bias ...
TARGET_SMALL_RESIDUAL = 0.01  # ... the residual must be under 1 cm/s
TARGET_PING_MS = 1.0
TIMING_AFTER_S = 900.0
CALM_HS = 0.01
BLOCK_S = 120.0
SKIP_MARGIN_S = 120.0
AVERAGED = 'wavebias/profile/averaged'
PROFILE_ATT = 'wavebias/profile/attitude_corrected'
PROFILE_BC = 'wavebias/profile/bias_corrected'
PROFILE_BIAS = 'wavebias/profile/bias'


# ------------------------------------------------------------------ the matrix

def _cells(first, n, step=1.0):
    return first + step * np.arange(n)


def _head(n_beams, angle, orientation, first, n, frame='adcp_link', step=1.0):
    return Head(frame, ADCPHead(n_beams, angle, orientation, _cells(first, n, step)))


def _with(direction):
    """Heading (deg) of a platform moving with waves coming from ``direction``."""
    return (direction + 180.0) % 360.0


ASV, FLOAT, AUV = SCENARIOS['asv_down'], SCENARIOS['float_up'], SCENARIOS['auv_propelled']
SURFACE_SENSORS = Sensors(gps_rate=2.0)                      # asv_down's
SUB_SENSORS = Sensors(pressure_rate=1.0)                     # float_up's
AUV_SENSORS = Sensors(pressure_rate=1.0, adcp_rate=2.0)      # auv_propelled's: two heads take turns
R = dataclasses.replace


def _sc(base, name, desc, sea, platform, heads, sensors, current=None, spectrum=None):
    sc = R(base, name=name, description=desc, sea=sea, platform=platform, heads=heads, sensors=sensors,
           current=current or base.current)
    return sc, dict(spectrum or {})


SEA2 = Sea(hs=2.0, tp=9.0, direction=250.0, spread=30.0)
SEA3 = Sea(hs=3.0, tp=11.0, direction=300.0, spread=25.0)
SEA15 = Sea(hs=1.5, tp=8.0, direction=200.0, spread=30.0)

MATRIX = dict((sc.name, (sc, extra)) for sc, extra in [
    _sc(ASV, 'surface_down_hydro_drift_hs2',
        'drifting surface buoy (0.3 m), down 4-beam 20 deg, 50 cells of 1 m, hydrostatic, GPS',
        SEA2, Platform(0.3, 'hydrostatic', heading=60.0), [_head(4, 20.0, 'down', 2.0, 50)], SURFACE_SENSORS),
    _sc(ASV, 'surface_down_hydro_drift_hs2_configured_0.8',
        'drifting surface vehicle processed with config/asv_down.yaml\'s propulsion_mps 0.8 (wrong: it drifts), '
        'down 4-beam 20 deg, 30 cells, hydrostatic, GPS',
        SEA2, Platform(0.3, 'hydrostatic', heading=60.0), [_head(4, 20.0, 'down', 2.0, 30)], SURFACE_SENSORS,
        spectrum={'configured': {'propulsion_mps': 0.8}}),
    _sc(ASV, 'surface_down_hydro_with_1.5_hs2',
        'surface vehicle at 1.5 m/s with the waves, down 4-beam 20 deg, hydrostatic, GPS',
        SEA2, Platform(0.3, 'hydrostatic', propulsion=1.5, heading=_with(250.0)),
        [_head(4, 20.0, 'down', 2.0, 30)], SURFACE_SENSORS),
    _sc(ASV, 'surface_down_hydro_against_1.5_hs2',
        'surface vehicle at 1.5 m/s against the waves, down 4-beam 20 deg, hydrostatic, GPS',
        SEA2, Platform(0.3, 'hydrostatic', propulsion=1.5, heading=250.0),
        [_head(4, 20.0, 'down', 2.0, 30)], SURFACE_SENSORS),
    _sc(ASV, 'surface_down25_hydro_against_2.0_hs3',
        'surface vehicle at 2 m/s against the waves, down 4-beam 25 deg, hydrostatic, Hs 3 m Tp 11 s, GPS',
        SEA3, Platform(0.3, 'hydrostatic', propulsion=2.0, heading=300.0),
        [_head(4, 25.0, 'down', 2.0, 30)], SURFACE_SENSORS),
    _sc(ASV, 'surface_down_5beam25_hydro_drift_hs1',
        'drifting surface buoy, down 5-beam 25 deg, hydrostatic, Hs 1 m Tp 6 s broad (spread 40 deg), GPS',
        Sea(hs=1.0, tp=6.0, direction=160.0, spread=40.0, f_max=0.5), Platform(0.3, 'hydrostatic', heading=300.0),
        [_head(5, 25.0, 'down', 2.0, 25)], SURFACE_SENSORS),
    _sc(ASV, 'spar1_down_inertial_drift_hs1.5',
        'drifting spar (head at 1 m), inertial tilt, down 4-beam 20 deg, GPS',
        SEA15, Platform(1.0, 'inertial', heading=100.0), [_head(4, 20.0, 'down', 2.0, 30)], SURFACE_SENSORS),
    _sc(FLOAT, 'float20_up_inertial_drift_hs2.5',
        'Lagrangian float at 20 m, up 4-beam 25 deg, inertial tilt, pressure (float_up)',
        Sea(hs=2.5, tp=10.0, direction=300.0, spread=25.0), Platform(20.0, 'inertial', heading=135.0),
        [_head(4, 25.0, 'up', 1.5, 16)], SUB_SENSORS),
    _sc(FLOAT, 'float20_up_5beam25_hydro_drift_hs2',
        'isobaric float at 20 m, up 5-beam 25 deg, hydrostatic tilt, pressure',
        SEA2, Platform(20.0, 'hydrostatic', heading=10.0), [_head(5, 25.0, 'up', 1.5, 16)], SUB_SENSORS),
    _sc(FLOAT, 'float30_down_hydro_drift_hs3',
        'isobaric float at 30 m, down 4-beam 20 deg, hydrostatic tilt, Hs 3 m Tp 11 s, pressure',
        SEA3, Platform(30.0, 'hydrostatic', heading=200.0), [_head(4, 20.0, 'down', 2.0, 30)], SUB_SENSORS),
    _sc(AUV, 'auv10_updown_m05_with_1.5_hs1.5',
        'AUV at 10 m, 1.5 m/s with the waves, up and down 4-beam 20 deg, gamma -0.5 (auv_propelled)',
        SEA15, Platform(10.0, -0.5, propulsion=1.5, heading=_with(200.0)),
        [_head(4, 20.0, 'up', 1.5, 7, 'adcp_up_link'), _head(4, 20.0, 'down', 1.5, 24, 'adcp_down_link')],
        AUV_SENSORS),
    _sc(AUV, 'auv10_updown_m05_against_1.5_hs1.5',
        'AUV at 10 m, 1.5 m/s against the waves, up and down 4-beam 20 deg, gamma -0.5',
        SEA15, Platform(10.0, -0.5, propulsion=1.5, heading=200.0),
        [_head(4, 20.0, 'up', 1.5, 7, 'adcp_up_link'), _head(4, 20.0, 'down', 1.5, 24, 'adcp_down_link')],
        AUV_SENSORS),
    _sc(AUV, 'auv20_up_5beam20_m05_against_2.0_hs2',
        'AUV at 20 m, 2 m/s against the waves, up 5-beam 20 deg, gamma -0.5',
        SEA2, Platform(20.0, -0.5, propulsion=2.0, heading=250.0), [_head(5, 20.0, 'up', 1.5, 16)],
        SUB_SENSORS),
    _sc(ASV, 'shallow20_surface_down_hydro_drift_hs1.5',
        'drifting surface buoy in 20 m of water, down 4-beam 20 deg (cells to 16 m), hydrostatic, GPS',
        R(SEA15, tp=9.0, water_depth=20.0), Platform(0.3, 'hydrostatic', heading=30.0),
        [_head(4, 20.0, 'down', 2.0, 15)], SURFACE_SENSORS),
    _sc(AUV, 'shallow30_auv10_updown_m05_against_1.0_hs1.5',
        'AUV at 10 m in 30 m of water, 1 m/s against the waves, up and down 4-beam 20 deg, gamma -0.5',
        R(SEA15, tp=9.0, water_depth=30.0), Platform(10.0, -0.5, propulsion=1.0, heading=200.0),
        [_head(4, 20.0, 'up', 1.5, 7, 'adcp_up_link'), _head(4, 20.0, 'down', 1.5, 16, 'adcp_down_link')],
        AUV_SENSORS),
    # issue 16's matrix: the seas and platforms the first 14 do not cover
    _sc(ASV, 'mono_surface_down_hydro_drift_hs1_tp8',
        'drifting surface buoy, down 4-beam 20 deg, hydrostatic, one monochromatic wave (Hs 1 m, 8 s), GPS',
        Sea(hs=1.0, tp=8.0, direction=230.0, kind='monochromatic'), Platform(0.3, 'hydrostatic', heading=80.0),
        [_head(4, 20.0, 'down', 2.0, 30)], SURFACE_SENSORS),
    _sc(ASV, 'bimodal_surface_down_hydro_drift',
        'drifting surface buoy, down 4-beam 20 deg, hydrostatic; wind sea Hs 1.5 m Tp 6 s from 250 + swell '
        'Hs 1.5 m Tp 14 s from 310 (spread 15 deg), GPS',
        Sea(hs=1.5, tp=6.0, direction=250.0, spread=30.0, swell=Sea(hs=1.5, tp=14.0, direction=310.0, spread=15.0)),
        Platform(0.3, 'hydrostatic', heading=20.0), [_head(4, 20.0, 'down', 2.0, 30)], SURFACE_SENSORS),
    _sc(ASV, 'surface_down_hydro_drift_hs4_tp14',
        'drifting surface buoy, down 4-beam 20 deg, hydrostatic, Hs 4 m Tp 14 s (spread 20 deg), GPS',
        Sea(hs=4.0, tp=14.0, direction=280.0, spread=20.0), Platform(0.3, 'hydrostatic', heading=150.0),
        [_head(4, 20.0, 'down', 2.0, 40)], SURFACE_SENSORS),
    _sc(ASV, 'surface_down_3beam20_hydro_drift_hs2',
        'drifting surface buoy, down 3-beam 20 deg, hydrostatic, GPS',
        SEA2, Platform(0.3, 'hydrostatic', heading=200.0), [_head(3, 20.0, 'down', 2.0, 30)], SURFACE_SENSORS),
    _sc(FLOAT, 'glider30_down_hydro_0.3_hs2',
        'glider-like vehicle at 30 m, 0.3 m/s through the water across the waves (constant depth and level '
        'flight: the model has no saw-tooth and no dive pitch), down 4-beam 25 deg, hydrostatic, pressure',
        SEA2, Platform(30.0, 'hydrostatic', propulsion=0.3, heading=340.0), [_head(4, 25.0, 'down', 2.0, 30)],
        SUB_SENSORS),
    _sc(FLOAT, 'float20_up_3beam20_inertial_drift_hs2.5',
        'Lagrangian float at 20 m, up 3-beam 20 deg, inertial tilt, pressure',
        Sea(hs=2.5, tp=10.0, direction=300.0, spread=25.0), Platform(20.0, 'inertial', heading=45.0),
        [_head(3, 20.0, 'up', 1.5, 16)], SUB_SENSORS),
])
# several seeds of the reference case (the seed of a run: its index in MATRIX + 1, or as given)
EXTRA_SEEDS = {'surface_down_hydro_drift_hs2': (101, 102)}
# the full run's order: one of every kind first, so that a run cut short has covered the matrix
PRIORITY = ('surface_down_hydro_drift_hs2', 'surface_down_hydro_against_1.5_hs2', 'float20_up_inertial_drift_hs2.5',
            'auv10_updown_m05_with_1.5_hs1.5', 'mono_surface_down_hydro_drift_hs1_tp8',
            'bimodal_surface_down_hydro_drift', 'glider30_down_hydro_0.3_hs2', 'surface_down_3beam20_hydro_drift_hs2',
            'surface_down_hydro_drift_hs4_tp14', 'shallow20_surface_down_hydro_drift_hs1.5',
            'auv20_up_5beam20_m05_against_2.0_hs2', 'surface_down_5beam25_hydro_drift_hs1')
QUICK = ('surface_down_hydro_drift_hs2', 'surface_down_hydro_against_1.5_hs2',
         'float20_up_inertial_drift_hs2.5', 'auv10_updown_m05_with_1.5_hs1.5')
TIMING_SCENARIO = 'surface_down_hydro_drift_hs2'  # 4 beams x 50 cells


def _gamma_param(tilt):
    if isinstance(tilt, str):
        return tilt
    g = complex(tilt)
    return f'{g.real:g}' if g.imag == 0 else f'{g.real:g}{g.imag:+g}j'


def params_for(sc, window_s):
    """Node parameters (per node) matching scenario ``sc``: what its operator would configure."""
    p = sc.platform
    wd = float(sc.sea.water_depth or 0.0)
    gamma = _gamma_param(p.tilt)
    return {
        'ahrs_node': {'publish_decimation': 5, 'tilt_time_constant_s': 100.0, 'heading_time_constant_s': 200.0},
        'spectrum_node': {'window_s': float(window_s), 'update_s': 60.0, 'platform_depth_m': float(p.depth),
                          'gamma': gamma, 'propulsion_mps': float(p.propulsion), 'water_depth_m': wd},
        'correction_node': {'platform_depth_m': float(p.depth), 'propulsion_mps': float(p.propulsion),
                            'gamma': gamma, 'water_depth_m': wd, 'reference': 'relative'},
    }


def calm_twin(sc):
    sea = R(sc.sea, hs=CALM_HS)
    if getattr(sea, 'swell', None) is not None:       # a bimodal sea: its swell calmed too
        sea = R(sea, swell=R(sea.swell, hs=CALM_HS))
    return R(sc, name=sc.name + '_calm', sea=sea)


def describe(sc):
    s, p = sc.sea, sc.platform
    heads = ', '.join(f'{h.head.n_beams}b{h.head.beam_angle:g} {h.head.orientation} {h.head.ranges.size} cells'
                      for h in sc.heads)
    tilt = p.tilt if isinstance(p.tilt, str) else f'gamma {_gamma_param(p.tilt)}'
    move = (f'{p.propulsion:g} m/s heading {p.heading:g}' if p.propulsion else f'drifting, heading {p.heading:g}')
    depth = f'H {s.water_depth:g} m' if s.water_depth else 'deep'
    return (f'depth {p.depth:g} m, {tilt}, {move}; Hs {s.hs:g} m Tp {s.tp:g} s from {s.direction:g} '
            f'spread {s.spread:g}, {depth}; {heads}')


# ------------------------------------------------------------------ one run

def _fields(msg, names):
    from wavebias_ros.ros.wire.pointcloud import read_cloud
    c = read_cloud(msg, required=('z',))
    return {k: np.asarray(c[k], float).ravel() for k in names if k in c}


def read_outputs(path):
    """One pass over an output bag: per-ping profiles and predictions, truth, sea state, attitude."""
    from rclpy.serialization import deserialize_message

    from wavebias_ros.ros.bag.bagfile import BagReader
    from wavebias_ros.ros.wire.messages import get_message, stamp_to_ns
    from wavebias_ros.ros.wire.pointcloud import read_cloud

    wanted = ('truth/current', 'truth/sea_state', 'truth/bias', 'truth/attitude', 'wavebias/attitude',
              'wavebias/sea_state', PROFILE_ATT, PROFILE_BC, PROFILE_BIAS, AVERAGED)
    reader = BagReader(path)
    types = reader.topics()
    d = dict(current=None, truth_sea=None, truth_bias={}, att={}, att_truth={}, sea=[], pings={},
             averaged=[], t0=None, has_averaged=AVERAGED in types)
    classes = {}
    for topic, type_name, t_ns, raw in reader.messages([t for t in wanted if t in types]):
        cls = classes.get(type_name) or classes.setdefault(type_name, get_message(type_name))
        msg = deserialize_message(raw, cls)
        if d['t0'] is None:
            d['t0'] = t_ns
        if topic == 'truth/current' and d['current'] is None:
            c = read_cloud(msg, required=('z', 'u', 'v'))
            d['current'] = tuple(np.asarray(c[k], float).ravel() for k in ('z', 'u', 'v'))
        elif topic == 'truth/sea_state' and d['truth_sea'] is None and msg.status:
            d['truth_sea'] = {kv.key: float(kv.value) for kv in msg.status[0].values}
        elif topic == 'truth/bias':
            c = _fields(msg, ('z', 'total_u', 'total_v', 'rotation_u', 'rotation_v'))
            d['truth_bias'].setdefault(_head_key(c['z']), []).append(c)
        elif topic in ('wavebias/attitude', 'truth/attitude'):
            o = msg.orientation
            d['att' if topic == 'wavebias/attitude' else 'att_truth'][stamp_to_ns(msg.header.stamp)] = \
                (o.w, o.x, o.y, o.z)
        elif topic == 'wavebias/sea_state':
            for st in msg.status:
                if st.name == 'wavebias: sea state':
                    d['sea'].append((t_ns, {kv.key: kv.value for kv in st.values}))
        elif topic in (PROFILE_ATT, PROFILE_BC, PROFILE_BIAS):
            stamp = stamp_to_ns(msg.header.stamp)
            if topic == PROFILE_BIAS:
                c = _fields(msg, ('z', 'total_u', 'total_v', 'valid'))
                uv = np.stack([c['total_u'], c['total_v']], 1)
            else:
                c = _fields(msg, ('z', 'u', 'v', 'valid'))
                uv = np.stack([c['u'], c['v']], 1)
            if c['z'].size == 0:
                continue
            uv[c['valid'] == 0] = np.nan
            d['pings'].setdefault(stamp, {})[topic] = (c['z'], uv)
        elif topic == AVERAGED:
            c = read_cloud(msg, required=('z',))
            d['averaged'].append((stamp_to_ns(msg.header.stamp),
                                  {k: np.asarray(v, float).ravel() for k, v in c.items()}))
    return d


def _wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


def score(d, skip_s, average_s, extra_truth, need_bias=True):
    """Per-head vectors (n_cells, 2) and diagnostics from `read_outputs`; times relative to the first message.

    ``need_bias``: score only the pings with a valid bias correction (the attitude-corrected and
    the bias-corrected means over the same pings and cells); False (calm twins, whose tiny sea
    may have no usable spectrum): every ping, the attitude-corrected profile on its own.
    """
    from wavebias_ros.rotations import matrix_from_quaternion, rpy_from_matrix
    out = {'heads': {}}
    ts = d['truth_sea']
    zc, uc, vc = d['current']
    z0 = -ts.get('platform_depth_m', 0.0)
    up = np.array([ts.get('propulsion_east_mps', 0.0), ts.get('propulsion_north_mps', 0.0)])
    cur0 = platform_current(d['current'], ts)  # the mean current the platform takes (issue 16 item 3)
    t_start = d['t0'] + int(skip_s * 1e9)
    groups = {}
    for stamp, p in sorted(d['pings'].items()):
        if stamp < t_start or PROFILE_ATT not in p or PROFILE_BC not in p:
            continue
        (z, a), (_, b) = p[PROFILE_ATT], p[PROFILE_BC]
        pr = p.get(PROFILE_BIAS, (z, np.full_like(a, np.nan)))[1]
        if need_bias and not np.isfinite(b).any():
            out['excluded'] = out.get('excluded', 0) + 1
            continue  # no valid bias correction: left out for both, as wavebias evaluate does
        groups.setdefault(_head_key(z), []).append((stamp, z, a, b, pr))
    for key, rows in groups.items():
        t = np.array([r[0] for r in rows], float) * 1e-9
        z = np.nanmean(np.array([r[1] for r in rows]), 0)
        a = np.array([r[2] for r in rows])
        b = np.array([r[3] for r in rows])
        pr = np.array([r[4] for r in rows])
        if need_bias:
            both = np.isfinite(a) & np.isfinite(b)
            a, b = np.where(both, a, np.nan), np.where(both, b, np.nan)
        truth = np.stack([np.interp(z, zc, uc), np.interp(z, zc, vc)], 1) - cur0 - up
        with np.errstate(all='ignore'):
            bias = np.nanmean(a, 0) - truth
            resid = np.nanmean(b, 0) - truth
            pred = np.nanmean(pr, 0)
        # sampling error of the mean residual: batch means over BLOCK_S blocks, and the iid figure
        # (of the attitude-corrected series for a calm twin)
        series = b if need_bias else a
        blk = np.floor((t - t[0]) / BLOCK_S).astype(int)
        means = []
        for k in range(blk.max() + 1):
            sel = blk == k
            if sel.sum() >= 0.5 * np.median(np.bincount(blk)):
                with np.errstate(all='ignore'):
                    means.append(np.nanmean(series[sel], 0))
        means = np.array(means)
        se_batch = math.nan
        if len(means) >= 3:
            se = np.nanstd(means, 0, ddof=1) / np.sqrt(len(means))
            se_batch = float(np.sqrt(np.nanmean(np.sum(se ** 2, 1))))
        n = np.sum(np.isfinite(series[..., 0]), 0)
        with np.errstate(all='ignore'):
            se_iid = np.nanstd(series, 0) / np.sqrt(np.maximum(n, 1))[:, None]
        h = dict(z=z, n_pings=len(rows), bias=bias, resid=resid, pred=pred, truth=truth,
                 se_batch=se_batch, se_iid=float(np.sqrt(np.nanmean(np.sum(se_iid ** 2, 1)))))
        tb = d['truth_bias'].get(key)
        if tb:
            h['truth_bias'] = np.stack([np.mean([c['total_u'] for c in tb], 0),
                                        np.mean([c['total_v'] for c in tb], 0)], 1)
        if key in extra_truth:
            h.update(extra_truth[key])
        out['heads'][key] = h
    # section 8 and our own averaged output, from wavebias/profile/averaged
    out['has_averaged'] = d['has_averaged']
    if d['averaged']:
        acc = {}
        for stamp, c in d['averaged']:
            if stamp - int(average_s * 1e9) < t_start or 'z' not in c or c['z'].size == 0:
                continue
            key = _head_key(c['z'])
            if key not in out['heads']:
                continue
            w = c.get('n', np.ones_like(c['z']))
            w = np.where(np.isfinite(w), w, 0.0)
            slot = acc.setdefault(key, {})
            for name, v in c.items():
                ok = np.isfinite(v) & (w > 0)
                s, ws = slot.get(name, (np.zeros_like(v), np.zeros_like(v)))
                slot[name] = (s + np.where(ok, v * w, 0.0), ws + np.where(ok, w, 0.0))
        for key, slot in acc.items():
            h = out['heads'][key]
            with np.errstate(all='ignore'):
                m = {name: s / ws for name, (s, ws) in slot.items()}
            h['averaged_windows'] = sum(1 for stamp, c in d['averaged'] if 'z' in c and _head_key(c['z']) == key
                                        and stamp - int(average_s * 1e9) >= t_start)
            if 'u_corrected2' in m and 'v_corrected2' in m and m['z'].size == h['truth'].shape[0]:
                h['resid8'] = np.stack([m['u_corrected2'], m['v_corrected2']], 1) - h['truth']
            if 'u_corrected' in m and 'v_corrected' in m and m['z'].size == h['truth'].shape[0]:
                h['resid_avg'] = np.stack([m['u_corrected'], m['v_corrected']], 1) - h['truth']
            if 'rotation_measured_u' in m and 'rotation_measured_v' in m:
                h['rotation_measured'] = np.stack([m['rotation_measured_u'], m['rotation_measured_v']], 1)
            if 'bias2_u' in m and 'bias2_v' in m:
                h['bias2'] = np.stack([m['bias2_u'], m['bias2_v']], 1)
    # attitude errors over the scored span
    common = sorted(k for k in set(d['att']) & set(d['att_truth']) if k >= t_start)
    if common:
        re, pe, ye = rpy_from_matrix(matrix_from_quaternion(np.array([d['att'][k] for k in common])))
        rt, pt, yt = rpy_from_matrix(matrix_from_quaternion(np.array([d['att_truth'][k] for k in common])))
        err = _wrap_deg(np.rad2deg(np.stack([re - rt, pe - pt, ye - yt], 1)))
        out['attitude'] = dict(mean=err.mean(0), rms=np.sqrt(np.mean(err ** 2, 0)))
    # sea state over the scored span
    sea = [kv for t_ns, kv in d['sea'] if t_ns >= t_start]
    if sea:
        def num(kv, k):
            try:
                return float(kv.get(k, 'nan'))
            except ValueError:
                return math.nan
        out['sea'] = dict(hs=float(np.nanmedian([num(kv, 'hs_m') for kv in sea])),
                          tp=float(np.nanmedian([num(kv, 'tp_s') for kv in sea])),
                          gamma=sea[-1].get('gamma', '?'),
                          estimated=float(np.mean([kv.get('gamma_source') == 'estimated' for kv in sea])),
                          n=len(sea))
    out['truth_sea'] = ts
    out['u_rel_cur0'] = float(np.linalg.norm(up))
    return out


def calm_true_attitude_error(out, skip_s):
    """Per head of a calm twin's output bag: the mean error of its true-attitude twin over the
    scored span, mean(A*_calm) - truth (n_cells, 2; m/s), keyed like `evaluate`'s heads by
    their rounded cell heights. The calm twin has the wavy run's ADCP noise and dropouts (the
    same draws) and no wave bias, so this is the non-wave, non-attitude error of the same pings:
    the ADCP noise's mean. Taken out of the wavy run's (a) (`wave_residual_vs_calm`), it leaves
    the wave-bias residual without the noise, with the same true-attitude twin on both sides
    (the AHRS's attitude error then cancels exactly, where the calm twin's own attitude
    differs from the wavy run's by ~0.01 deg)."""
    from wavebias_ros.cli.evaluate import _attitude_lookups, _propulsion_of, collect, true_attitude_twin
    from wavebias_ros.evaluation import relative_truth
    from wavebias_ros.ros.wire import topics
    d = collect(out, skip_s)
    R_ahrs, R_true = _attitude_lookups(d)
    if R_ahrs is None or R_true is None:
        return {'error': 'no attitude or truth/attitude'}
    ts = {k: float(v) for k, v in d['truth_sea'].items()}
    t_from = d['t_first'] + int(skip_s * 1e9)
    groups = {}
    for stamp, (z, uv) in sorted(d['profiles'][topics.PROFILE_ATTITUDE_CORRECTED].items()):
        if stamp >= t_from and np.isfinite(uv).any():
            groups.setdefault(tuple(np.round(z, 2)), []).append((stamp, uv))
    heads = {}
    for key, rows in groups.items():
        stamps = np.array([r[0] for r in rows])
        a = np.array([r[1] for r in rows])
        a_true = true_attitude_twin(d, stamps, a, R_ahrs, R_true)
        truth = relative_truth(np.array(key), d['current'], _propulsion_of(d, stamps, ts))
        with np.errstate(all='ignore'):
            heads[key] = (np.nanmean(a_true, 0) - truth).tolist()
    return {'heads': heads}


def wave_residual_vs_calm(wavy_budget, calm_res):
    """(a) with the calm twin's true-attitude error taken out of both sides, pooled over the
    heads (RMS over the cells of all heads of the vector): (rms(W - S_c), rms(S - S_c)) in m/s,
    W the wavy run's wave residual, S its raw wave bias (true attitude), S_c the calm twin's
    `calm_true_attitude_error`; None where either is missing."""
    ct = (calm_res or {}).get('calm_true_attitude') or {}
    profiles = (wavy_budget or {}).get('profiles') or []
    if 'heads' not in ct or not profiles:
        return None
    calm = {tuple(np.round(np.asarray(k, float), 1)): np.asarray(v, float) for k, v in ct['heads'].items()}
    w_all, s_all = [], []
    for h in profiles:
        b = h.get('budget') or {}
        if 'error' in b or 'wave_residual' not in b:
            return None
        key = tuple(np.round(np.asarray(h['z'], float), 1))
        sc = calm.get(key)
        if sc is None or sc.shape != np.asarray(b['wave_residual']['mean']).shape:
            return None
        w_all.append(np.asarray(b['wave_residual']['mean'], float) - sc)
        s_all.append(np.asarray(b['raw_wave_bias']['mean'], float) - sc)
    return _rms(np.concatenate(w_all)), _rms(np.concatenate(s_all))


def run_key(name, seed, calm):
    return f'{name}@{seed}' + ('_calm' if calm else '')


def run_one(job):
    """Simulate, write the bag, process it, score it. Returns a picklable dict; with ``results``
    (a folder) also writes it there as ``<name>@<seed>[_calm].pkl`` and the error budget as
    ``.json`` the moment it is done, so that a run cut short keeps what it finished."""
    name, calm, duration, skip_s, window_s, seed, keep, results = job
    logging.getLogger('wavebias').addHandler(logging.NullHandler())
    logging.getLogger('wavebias').propagate = False
    from wavebias_ros.cli.evaluate import evaluate
    from wavebias_ros.ros.nodes import suite
    from wavebias_ros.ros.nodes.correction_processor import CorrectionProcessor
    from wavebias_ros.ros.bag.scenario import write_scenario_bag

    sc, _extra = MATRIX[name]
    if calm:
        sc = calm_twin(sc)
    t0 = time.perf_counter()
    data = simulate_scenario(sc, duration, seed=seed)
    t_sim = time.perf_counter() - t0
    # the frame-rotation part that attitude correction removes, for the section-8 comparison:
    # the full (uncorrected) rotation bias minus the attitude-corrected residual one, true sea
    extra_truth = {}
    for h in sc.heads:
        full = predict(data.wavefield, sc.platform, h.head, attitude_corrected=False)
        corr = predict(data.wavefield, sc.platform, h.head, attitude_corrected=True)
        extra_truth[_head_key(full.z)] = {'rotation_removed_true': (full.rotation - corr.rotation)[:, :2],
                                          'bias_uncorrected_true': full.total[:, :2]}
    if not calm and not sc.platform.manoeuvring:  # (d) split: a perfect motion sensor's (record_prediction.py)
        for key, pr in _record_prediction(data.wavefield, sc, window_s, skip_s, duration).items():
            extra_truth.setdefault(key, {})['pred_record'] = pr
    avg = CorrectionProcessor.PARAMETERS.get('average_s')
    average_s = float(avg.default) if avg is not None else 300.0
    budget = None
    with tempfile.TemporaryDirectory(prefix='wavebias_corr_') as tmp:
        bag, out = os.path.join(tmp, 'in.mcap'), os.path.join(tmp, 'out.mcap')
        write_scenario_bag(data, bag)
        del data
        params = os.path.join(tmp, 'params.yaml')
        with open(params, 'w') as f:
            node_params = params_for(sc, window_s)
            for node in ('spectrum_node', 'correction_node'):  # a scenario's configuration errors
                node_params[node].update(_extra.get('configured', {}))
            yaml.safe_dump({k: {'ros__parameters': v} for k, v in node_params.items()}, f)
        t1 = time.perf_counter()
        counts = suite.process_bag(bag, out, params)
        t_proc = time.perf_counter() - t1
        res = score(read_outputs(out), skip_s, average_s, extra_truth, need_bias=not calm)
        if not calm:
            try:
                budget = evaluate(out, skip_s, profiles_from_s=skip_s)
            except Exception as exc:  # noqa: BLE001 - the bench goes on; the figure says n/a
                budget = {'error': f'{type(exc).__name__}: {exc}'}
        else:
            try:
                res['calm_true_attitude'] = calm_true_attitude_error(out, skip_s)
            except Exception as exc:  # noqa: BLE001 - the bench goes on; the figure says n/a
                res['calm_true_attitude'] = {'error': f'{type(exc).__name__}: {exc}'}
        if keep:
            os.makedirs(keep, exist_ok=True)
            shutil.copy(out, os.path.join(keep, f'{run_key(name, seed, calm)}.mcap'))
            shutil.copy(params, os.path.join(keep, f'{run_key(name, seed, calm)}.yaml'))
    res.update(name=name, calm=calm, seed=seed, wall=time.perf_counter() - t0, t_sim=t_sim, t_proc=t_proc,
               flagged=counts.get('correction_node', {}).get('flagged'), average_s=average_s,
               budget=budget, scored_s=duration - skip_s, duration=duration, skip=skip_s)
    if results:
        import json
        import pickle
        os.makedirs(results, exist_ok=True)
        base = os.path.join(results, run_key(name, seed, calm))
        with open(base + '.pkl.tmp', 'wb') as f:
            pickle.dump(res, f)
        os.replace(base + '.pkl.tmp', base + '.pkl')
        with open(base + '.json', 'w') as f:
            json.dump(dict(name=name, seed=seed, calm=calm, description=describe(sc), duration_s=duration,
                           scored_s=duration - skip_s, wall_s=res['wall'], machine=machine_line(''), code_rev=CODE_REV,
                           finished=time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()), budget=budget,
                           prediction_split=None if calm else prediction_split(res)),
                      f, indent=1, default=float)
    print(f'  done {sc.name} seed {seed}: {res["wall"]:.0f} s (simulate {t_sim:.0f} s, process {t_proc:.0f} s)',
          file=sys.stderr, flush=True)
    return res


def _record_prediction(wavefield, sc, window_s, skip_s, duration):
    """`record_prediction.record_prediction` with this benchmark's timing: the spectrum node's
    first window ends at the AHRS node's first motion output plus ``window_s``, updates every 60 s."""
    pr, _ = record_prediction(wavefield, sc, window_s, 60.0, motion_start_s() + window_s, skip_s, duration)
    return pr


def prediction_split(res):
    """The (d) split of a scored wavy run, for its JSON: per head the mean prediction of the
    node and of a perfect motion sensor and the true bias (m/s, (n_cells, 2) as lists), and over
    all heads rms(P - tb), rms(Pr - tb), rms(P - Pr) and rms(tb) (m/s, RMS over cells)."""
    heads, P, Pr, tb = {}, [], [], []
    for key, h in sorted(res['heads'].items()):
        if 'pred_record' not in h or 'truth_bias' not in h:
            return {'error': 'no perfect-sensor prediction or no truth/bias'}
        heads[f'{key[0]} cells {key[1]}'] = {k: np.asarray(h[n], float).tolist() for k, n in
                                             (('node', 'pred'), ('perfect_sensor', 'pred_record'),
                                              ('true_bias', 'truth_bias'))}
        P.append(h['pred'])
        Pr.append(h['pred_record'])
        tb.append(h['truth_bias'])
    P, Pr, tb = (np.concatenate(x) for x in (P, Pr, tb))
    return {'heads': heads, 'node_minus_true_rms': _rms(P - tb), 'perfect_minus_true_rms': _rms(Pr - tb),
            'node_minus_perfect_rms': _rms(P - Pr), 'true_bias_rms': _rms(tb)}


def add_record(folder):
    """Add the perfect sensor's prediction (`_record_prediction`) to the wavy runs in ``folder`` that
    lack it (runs written before it existed), and the split (`prediction_split`) to their JSON
    files. The realised sea is drawn again as `simulate_scenario` draws it (its first draw from
    ``default_rng(seed)``); a run whose truth/bias the redrawn sea does not give back (1e-4 of
    its RMS) is left alone and named."""
    import json
    import pickle
    done = 0
    for f in sorted(os.listdir(folder)):
        if not f.endswith('.pkl') or f.endswith('_calm.pkl'):
            continue
        path = os.path.join(folder, f)
        with open(path, 'rb') as fh:
            res = pickle.load(fh)
        if res['calm']:
            continue
        if not all('pred_record' in h for h in res['heads'].values()):
            sc = MATRIX[res['name']][0]
            wf = sc.sea.wavefield(np.random.default_rng(res['seed']))
            ok = True
            for h in sc.heads:
                tb = predict(wf, sc.platform, h.head, attitude_corrected=True)
                got = res['heads'].get(_head_key(tb.z), {}).get('truth_bias')
                if got is None or _rms(tb.total[:, :2] - got) > 1e-4 * _rms(got):
                    ok = False
            if not ok:
                print(f'  {f}: the redrawn sea does not give its truth/bias back; left without the perfect '
                      'sensor\'s prediction', file=sys.stderr)
                continue
            window = res['skip'] - motion_start_s() - SKIP_MARGIN_S
            t0 = time.perf_counter()
            for key, pr in _record_prediction(wf, sc, window, res['skip'], res['duration']).items():
                res['heads'][key]['pred_record'] = pr
            with open(path + '.tmp', 'wb') as fh:
                pickle.dump(res, fh)
            os.replace(path + '.tmp', path)
            done += 1
            print(f'  {f}: perfect sensor\'s prediction added ({time.perf_counter() - t0:.0f} s)', file=sys.stderr,
                  flush=True)
        js = path[:-4] + '.json'
        if os.path.exists(js):
            with open(js) as fh:
                doc = json.load(fh)
            if doc.get('prediction_split'):
                continue
            doc['prediction_split'] = dict(prediction_split(res), added_code_rev=CODE_REV,
                                           added=time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()))
            with open(js + '.tmp', 'w') as fh:
                json.dump(doc, fh, indent=1, default=float)
            os.replace(js + '.tmp', js)
    return done


# ------------------------------------------------------------------ per-ping time

def ping_timing(window_s, duration):
    """CorrectionProcessor.handle per ping (4 beams x 50 cells), live and inline modes."""
    from rclpy.serialization import deserialize_message

    from wavebias_ros.ros.nodes import suite
    from wavebias_ros.ros.bag.bagfile import BagReader
    from wavebias_ros.ros.nodes.correction_processor import CorrectionProcessor
    from wavebias_ros.ros.wire.messages import get_message, stamp_to_ns
    from wavebias_ros.ros.bag.scenario import write_scenario_bag

    logging.getLogger('wavebias').addHandler(logging.NullHandler())
    logging.getLogger('wavebias').propagate = False
    sc, _ = MATRIX[TIMING_SCENARIO]
    params = params_for(sc, window_s)
    nb, nc = sc.heads[0].head.n_beams, sc.heads[0].head.ranges.size
    with tempfile.TemporaryDirectory(prefix='wavebias_corr_t_') as tmp:
        bag, out = os.path.join(tmp, 'in.mcap'), os.path.join(tmp, 'out.mcap')
        write_scenario_bag(simulate_scenario(sc, duration, seed=1), bag)
        pf = os.path.join(tmp, 'params.yaml')
        with open(pf, 'w') as f:
            yaml.safe_dump({k: {'ros__parameters': v} for k, v in params.items()}, f)
        suite.process_bag(bag, out, pf)
        topics = list(CorrectionProcessor.INPUTS)
        reader = BagReader(out)
        types = reader.topics()
        msgs = []
        for topic, type_name, t_ns, raw in reader.messages([t for t in topics if t in types]):
            msgs.append((topic, deserialize_message(raw, get_message(type_name)), t_ns))
    results = {}
    for mode, asynchronous in (('live (asynchronous)', True), ('inline', False)):
        proc = CorrectionProcessor(dict(params['correction_node'], asynchronous=asynchronous),
                                   logger=logging.getLogger('wavebias'))
        held = []
        times, cpu, n_bad = [], [], 0
        spectrum_seen = None
        after = 0
        for topic, msg, t_ns in msgs:
            if topic == 'adcp/pings':
                held.append((msg, stamp_to_ns(msg.header.stamp), t_ns))
                continue
            proc.handle(topic, msg, t_ns)
            if topic == 'wavebias/spectrum' and spectrum_seen is None:
                spectrum_seen = t_ns
            if topic == 'wavebias/attitude':
                t_att = stamp_to_ns(msg.header.stamp)
                while held and held[0][1] <= t_att:
                    pmsg, _, p_ns = held.pop(0)
                    # paced as in real time: a prediction the worker started (~0.1 s) ends long
                    # before the next ping (1 s later), so it is not left running under this one
                    for fut in list(getattr(proc._predictor, '_pending', {}).values()):
                        fut.result()
                    c0, u0 = time.perf_counter(), time.thread_time()
                    outs = proc.handle('adcp/pings', pmsg, t_ns)
                    dt, du = time.perf_counter() - c0, time.thread_time() - u0
                    if spectrum_seen is not None:
                        after += 1
                        if after > 30:
                            times.append(dt)
                            cpu.append(du)
                            n_bad += len(outs) < 3
        if proc._pool is not None:
            proc._pool.shutdown(wait=True)
        ms, cms = 1e3 * np.array(times), 1e3 * np.array(cpu)
        results[mode] = dict(n=ms.size, median=pct(ms, 50), p90=pct(ms, 90), p99=pct(ms, 99),
                             max=float(ms.max()) if ms.size else math.nan, not_released=n_bad,
                             predictions=proc._predictor.n_predictions,
                             cpu_median=pct(cms, 50), cpu_p90=pct(cms, 90), cpu_p99=pct(cms, 99))
        print(f'  timing {mode}: {ms.size} pings, median {pct(ms, 50):.3f} ms', file=sys.stderr, flush=True)
    return nb, nc, results


# ------------------------------------------------------------------ tables

def combine(wavy, calm):
    """Scenario figures (cm/s) over the cells of all heads."""
    def stack(key, src=None):
        src = src or wavy
        parts = []
        for hk, h in sorted(src['heads'].items()):
            if key not in h:
                return None
            parts.append(np.asarray(h[key], float))
        return np.concatenate(parts) if parts else None

    r = {'name': wavy['name']}
    bias, resid = stack('bias'), stack('resid')
    r['bias'], r['resid'] = 100 * _rms(bias), 100 * _rms(resid)
    r['ratio'] = r['resid'] / r['bias'] if r['bias'] > 0 else math.nan
    r8 = stack('resid8')
    r['resid8'] = 100 * _rms(r8) if r8 is not None else math.nan
    r['ratio8'] = r['resid8'] / r['bias'] if r8 is not None else math.nan
    ravg = stack('resid_avg')
    r['resid_avg'] = 100 * _rms(ravg) if ravg is not None else math.nan
    tb, pred = stack('truth_bias'), stack('pred')
    r['pred_err'] = 100 * _rms(pred - tb) if tb is not None else math.nan
    # (d) split: a perfect motion sensor's (its prediction from the same record, through the same
    # estimator and predictor, minus the true bias: the record's sampling and the method's own
    # error, record_prediction.py) and the sensing's (the node's prediction minus that one)
    split = prediction_split(wavy)
    r['pred_record_err'] = r['pred_est_err'] = math.nan
    if 'error' not in split:
        r['pred_record_err'] = 100 * split['perfect_minus_true_rms']
        r['pred_est_err'] = 100 * split['node_minus_perfect_rms']
    r['true_bias'] = 100 * _rms(tb) if tb is not None else math.nan
    r['oracle'] = 100 * _rms(bias - tb) if tb is not None else math.nan
    r['se'] = 100 * math.sqrt(np.nanmean([h['se_batch'] ** 2 for h in wavy['heads'].values()]))
    r['se_iid'] = 100 * math.sqrt(np.nanmean([h['se_iid'] ** 2 for h in wavy['heads'].values()]))
    b2 = stack('bias2')
    r['pred_err8'] = 100 * _rms(b2 - tb) if b2 is not None and tb is not None and b2.shape == tb.shape else math.nan
    r['floor'] = r['theory'] = r['wave_bias'] = r['wave_resid'] = r['wave_resid8'] = math.nan
    if calm is not None and set(calm['heads']) == set(wavy['heads']):
        fl = stack('bias', calm)
        r['floor'] = 100 * _rms(fl)
        # the calm twin's error (same sensor errors, same ADCP noise draws) taken out of both
        r['wave_bias'] = 100 * _rms(bias - fl)
        r['wave_resid'] = 100 * _rms(resid - fl)
        if r8 is not None:
            r['wave_resid8'] = 100 * _rms(r8 - fl)
        if tb is not None:
            r['theory'] = 100 * _rms(bias - fl - tb)  # realised wave bias (minus the calm error) vs kernels
    r['wave_ratio'] = r['wave_resid'] / r['wave_bias'] if r['wave_bias'] > 0 else math.nan
    r['wave_ratio8'] = r['wave_resid8'] / r['wave_bias'] if r['wave_bias'] > 0 else math.nan
    rm, rt = stack('rotation_measured'), stack('rotation_removed_true')
    r['rot_meas_err'] = 100 * _rms(rm - rt) if rm is not None and rt is not None and rm.shape == rt.shape else math.nan
    r['rot_true'] = 100 * _rms(rt) if rt is not None else math.nan
    r['pings'] = sum(h['n_pings'] for h in wavy['heads'].values())
    r['excluded'] = wavy.get('excluded', 0)
    r['cells'] = bias.shape[0] if bias is not None else 0
    r['wavy'], r['calm_res'] = wavy, calm
    # pass/fail
    r['t1'] = r['ratio'] <= TARGET_RATIO
    r['small'] = r['bias'] < 100 * TARGET_SMALL_BIAS
    r['t2'] = (r['resid'] < 100 * TARGET_SMALL_RESIDUAL) if r['small'] else None
    return r


def _f(v, fmt='6.2f'):
    return f'{v:{fmt}}' if isinstance(v, (int, float)) and math.isfinite(v) else f'{"n/a":>{fmt.split(".")[0]}s}'


def print_table(rows, have8):
    print('per scenario (cm/s, RMS over cells of |mean - truth|; ratio = residual / uncorrected; '
          'T1: ratio <= 0.10 (* also <= 0.05, the aim); T2: residual < 1 cm/s where uncorrected < 10 cm/s)')
    hdr = (f'  {"scenario":44s} {"uncorr":>6s} {"ours":>6s} {"ratio":>6s} {"sec.8":>6s} {"ratio":>6s} '
           f'{"floor":>6s} {"wave":>6s} {"ours":>6s} {"sec.8":>6s} {"pred":>6s} {"sec.8":>6s} {"sampl":>6s} '
           f'{"T1":>5s} {"T2":>5s}')
    print(hdr)
    print(f'  {"":44s} {"(att.)":>6s} {"resid":>6s} {"":>6s} {"resid":>6s} {"":>6s} '
          f'{"(calm)":>6s} {"only":>6s} {"wave":>6s} {"wave":>6s} {"error":>6s} {"error":>6s} {"SE":>6s}')
    print(f'  {"":44s} {"":>6s} {"":>6s} {"":>6s} {"":>6s} {"":>6s} '
          f'{"":>6s} {"bias":>6s} {"ratio":>6s} {"ratio":>6s}')
    for r in rows:
        t1 = ('pass' + ('*' if r['ratio'] <= AIM_RATIO else ' ')) if r['t1'] else 'FAIL '
        t2 = '-' if r['t2'] is None else ('pass' if r['t2'] else 'FAIL')
        print(f'  {r["name"]:44s} {_f(r["bias"])} {_f(r["resid"])} {_f(r["ratio"], "6.3f")} '
              f'{_f(r["resid8"])} {_f(r["ratio8"], "6.3f")} {_f(r["floor"])} {_f(r["wave_bias"])} '
              f'{_f(r["wave_ratio"], "6.3f")} {_f(r["wave_ratio8"], "6.3f")} {_f(r["pred_err"])} '
              f'{_f(r["pred_err8"])} {_f(r["se"])} {t1:>5s} {t2:>5s}')
    if not have8:
        print('  sec.8: n/a -- the correction node has no wavebias/profile/averaged output in this revision')


def print_details(rows):
    print('details per scenario')
    for r in rows:
        w = r['wavy']
        sc, _ = MATRIX[r['name']]
        print(f'  {r["name"]}: {describe(sc)}')
        for hk, h in sorted(w['heads'].items()):
            tb = h.get('truth_bias')
            line = (f'    head {hk[1]} {hk[0]} cells z {h["z"][0]:.1f}..{h["z"][-1]:.1f} m, {h["n_pings"]} pings: '
                    f'uncorrected {100 * _rms(h["bias"]):.2f}, residual {100 * _rms(h["resid"]):.2f}, '
                    f'true bias {100 * _rms(tb) if tb is not None else math.nan:.2f}, predicted '
                    f'{100 * _rms(h["pred"]):.2f}, prediction error '
                    f'{100 * _rms(h["pred"] - tb) if tb is not None else math.nan:.2f}, sampling SE '
                    f'{100 * h["se_batch"]:.2f} (iid {100 * h["se_iid"]:.2f})')
            c = r['calm_res']
            if c is not None and hk in c['heads']:
                line += f', calm {100 * _rms(c["heads"][hk]["bias"]):.2f}'
            print(line)
            if tb is not None:
                # where the residual lives: the 3 shallowest/deepest cells, and the mean vector
                res = h['resid']
                k = np.argsort(np.abs(h['z']))[:3]
                print('      residual (u, v) cm/s at the 3 cells nearest the surface '
                      + ', '.join(f'z {h["z"][i]:.1f}: ({100 * res[i, 0]:+.2f}, {100 * res[i, 1]:+.2f})' for i in k)
                      + f'; mean over cells ({100 * np.nanmean(res[:, 0]):+.2f}, {100 * np.nanmean(res[:, 1]):+.2f});'
                      f' predicted/true bias (projection) {np.nansum(h["pred"] * tb) / np.nansum(tb * tb):.3f}')
            if 'resid8' in h:
                print(f'      section 8 ({h.get("averaged_windows", "?")} windows): residual '
                      f'{100 * _rms(h["resid8"]):.2f}; rotation measured {100 * _rms(h.get("rotation_measured", np.full((1, 2), np.nan))):.2f} '
                      f'vs true {100 * _rms(h["rotation_removed_true"]):.2f} (error '
                      f'{100 * _rms(h["rotation_measured"] - h["rotation_removed_true"]) if "rotation_measured" in h else math.nan:.2f});'
                      f' ours from the averaged topic {100 * _rms(h.get("resid_avg", np.full((1, 2), np.nan))):.2f};'
                      f' bias2 vs truth/bias {100 * _rms(h["bias2"] - tb) if "bias2" in h and tb is not None else math.nan:.2f}'
                      + (f' (projection {np.nansum(h["bias2"] * tb) / np.nansum(tb * tb):.3f})'
                         if 'bias2' in h and tb is not None else ''))
        a, s, ts = w.get('attitude'), w.get('sea'), w['truth_sea']
        bits = []
        if a is not None:
            bits.append(f'attitude error roll/pitch/heading mean {a["mean"][0]:+.3f}/{a["mean"][1]:+.3f}/'
                        f'{a["mean"][2]:+.2f} deg, RMS {a["rms"][0]:.3f}/{a["rms"][1]:.3f}/{a["rms"][2]:.2f} deg')
            if w['u_rel_cur0'] > 0:
                bits.append(f'mean heading error x through-the-water speed = '
                            f'{100 * math.radians(abs(a["mean"][2])) * w["u_rel_cur0"]:.2f} cm/s')
        if s is not None:
            bits.append(f'Hs {s["hs"]:.2f} m (true {ts["hs_m"]:.2f}), Tp {s["tp"]:.1f} s, gamma {s["gamma"]} '
                        f'({100 * s["estimated"]:.0f}% of estimates: estimated)')
        ca = (r['calm_res'] or {}).get('attitude')
        if ca is not None:
            bits.append(f'calm twin attitude error mean {ca["mean"][0]:+.3f}/{ca["mean"][1]:+.3f}/{ca["mean"][2]:+.2f} deg')
        print('    ' + '; '.join(bits))
        print(f'    decomposition (cm/s RMS over cells): uncorrected {r["bias"]:.2f} = wave part (minus calm twin) '
              f'{_f(r["wave_bias"], ".2f")} + non-wave (calm) {_f(r["floor"], ".2f")}; residual {r["resid"]:.2f}: '
              f'oracle (uncorrected - truth/bias) {_f(r["oracle"], ".2f")}, theory+sampling (wave part - truth/bias) '
              f'{_f(r["theory"], ".2f")}, prediction error {_f(r["pred_err"], ".2f")}, sampling SE {_f(r["se"], ".2f")} '
              f'(iid {_f(r["se_iid"], ".2f")}); {r["excluded"]} scored-span pings without a valid bias correction left out')


def summary(rows, have8):
    n = len(rows)
    t1 = sum(r['t1'] for r in rows)
    aim = sum(r['ratio'] <= AIM_RATIO for r in rows)
    small = [r for r in rows if r['small']]
    t2 = sum(bool(r['t2']) for r in small)
    worst = max(rows, key=lambda r: r['ratio'])
    print('summary')
    print(f'  T1 residual <= 10% of the uncorrected bias: {t1}/{n} scenarios (aim 5%: {aim}/{n}); worst '
          f'{worst["name"]} {100 * worst["ratio"]:.0f}% (ratio to target {TARGET_RATIO / worst["ratio"]:.2f})')
    print(f'  T2 residual < 1 cm/s where the uncorrected bias < 10 cm/s: {t2}/{len(small)} scenarios'
          + (f'; worst {max(small, key=lambda r: r["resid"])["name"]} '
             f'{max(r["resid"] for r in small):.2f} cm/s' if small else ''))
    print(f'  median ratio ours {np.median([r["ratio"] for r in rows]):.3f}'
          + (f', section 8 {np.nanmedian([r["ratio8"] for r in rows]):.3f}; section 8 better than ours in '
             f'{sum(r["resid8"] < r["resid"] for r in rows)}/{n}' if have8 else ', section 8 n/a'))
    print(f'  wave-only (calm twin taken out of both): median ratio ours {np.nanmedian([r["wave_ratio"] for r in rows]):.3f}'
          + (f', section 8 {np.nanmedian([r["wave_ratio8"] for r in rows]):.3f}' if have8 else '')
          + f'; <= 10% in {sum(r["wave_ratio"] <= TARGET_RATIO for r in rows)}/{n}')
    print(f'  floor (calm twin) >= 10% of the uncorrected bias in '
          f'{sum(r["floor"] >= TARGET_RATIO * r["bias"] for r in rows)}/{n} scenarios (T1 unreachable there '
          'without a better AHRS)')


TARGET_PRED_RATIO = 0.03      # (d) <= 3% of the true bias
TARGET_SMALL_RAW = 0.02       # m/s: where the raw wave bias is under 2 cm/s ...
TARGET_SMALL_WAVE = 0.002     # ... (a) must be under 0.2 cm/s


def print_budget(rows):
    """The error budget per run (`wavebias evaluate`'s, over the scored span), issue 16's targets."""
    print('error budget per run (cm/s, RMS over the cells of all heads of the mean vector error; +- the RMS of the '
          'per-cell batch-means SE (120 s blocks); `wavebias evaluate`; parts add per cell: total = (a) + (b), '
          '(a) = realised-theory - (d))')
    print('  Ta: (a) <= 10% of the wave bias (* <= 5%), and < 0.2 cm/s where the wave bias < 2 cm/s; '
          'Td: (d) <= 3% of the true bias')
    print(f'  {"run":50s} {"h":>4s} {"uncorr":>6s} {"total":>12s} {"(b) att.":>12s} {"wave":>6s} '
          f'{"(a) wave resid":>14s} {"a/wave":>6s} {"(c)SE":>6s} {"(d) pred":>12s} {"d/true":>6s} '
          f'{"real-theory":>12s} {"Ta":>5s} {"Td":>5s} {"d perf":>6s} {"d sens":>6s}')
    for r in rows:
        ev = r.get('budget') or {}
        b = ev.get('budget') or {'error': ev.get('error', 'not computed')}
        nm = f'{r["name"]}@{r.get("seed")}'
        if 'error' in b:
            print(f'  {nm:50s} budget n/a ({b["error"]})')
            continue

        def pm(part):
            p = b.get(part)
            if not p:
                return f'{"n/a":>12s}'
            return f'{100 * p["rms"]:5.2f}+-' + (f'{100 * p["se"]:4.2f}' if math.isfinite(p['se']) else ' n/a')
        wr, wb = b['wave_ratio'], b['raw_wave_bias']['rms']
        ta = wr <= TARGET_RATIO and (wb >= TARGET_SMALL_RAW or b['wave_residual']['rms'] < TARGET_SMALL_WAVE)
        pr = b.get('prediction_ratio', math.nan)
        td = pr <= TARGET_PRED_RATIO
        print(f'  {nm:50s} {(r.get("scored_s") or 0) / 3600:4.2f} {100 * b["raw_bias"]["rms"]:6.2f} '
              f'{pm("total")} {pm("attitude")} {100 * wb:6.2f} {pm("wave_residual"):>14s} {wr:6.3f} '
              f'{100 * b["sampling"]["rms"]:6.2f} {pm("prediction")} {pr:6.3f} {pm("realised_minus_theory")} '
              f'{("pass" + ("*" if wr <= AIM_RATIO else " ")) if ta else "FAIL ":>5s} {"pass" if td else "FAIL":>5s} '
              f'{_pct_of_true(r, "pred_record_err"):>6s} {_pct_of_true(r, "pred_est_err"):>6s}')
    print('  d perf: (d) of a perfect motion sensor (its prediction from the same record through the same estimator '
          'and predictor, minus the true bias: the record\'s sampling and the method); d sens: the node\'s prediction '
          'minus that one (the AHRS motion, the sensors, the estimated gamma and propulsion); record_prediction.py; '
          '% of the true bias')
    ok = [r for r in rows if 'error' not in ((r.get('budget') or {}).get('budget') or {'error': 1})]
    if ok:
        bb = [r['budget']['budget'] for r in ok]
        print(f'  Ta met in {sum(x["wave_ratio"] <= TARGET_RATIO for x in bb)}/{len(bb)} runs (aim 5%: '
              f'{sum(x["wave_ratio"] <= AIM_RATIO for x in bb)}), Td in '
              f'{sum(x.get("prediction_ratio", math.nan) <= TARGET_PRED_RATIO for x in bb)}/{len(bb)}; runs scored '
              f'>= 1 h: {sum((r.get("scored_s") or 0) >= 3600 for r in ok)}/{len(ok)}')
        split = [r for r in ok if math.isfinite(r.get('pred_record_err', math.nan))]
        if split:
            rec = [r['pred_record_err'] / r['true_bias'] for r in split]
            est = [r['pred_est_err'] / r['true_bias'] for r in split]
            print(f'  (d) split in {len(split)} runs: a perfect motion sensor\'s (d) <= 3% in '
                  f'{sum(x <= TARGET_PRED_RATIO for x in rec)}, the sensing\'s share <= 3% in '
                  f'{sum(x <= TARGET_PRED_RATIO for x in est)}')
        vc = [(r, wave_residual_vs_calm(r.get('budget'), r.get('calm_res'))) for r in ok]
        vc = [(r, v) for r, v in vc if v is not None and v[1] > 0]
        if vc:
            met = [v[0] / v[1] <= TARGET_RATIO and (v[1] >= TARGET_SMALL_RAW or v[0] < TARGET_SMALL_WAVE)
                   for _, v in vc]
            print(f'  (a) with the calm twin\'s true-attitude error taken out of both sides: Ta met in '
                  f'{sum(met)}/{len(vc)} runs that have their calm twin (aim 5%: '
                  f'{sum(v[0] / v[1] <= AIM_RATIO for _, v in vc)}); under 0.2 cm/s in '
                  f'{sum(v[0] < TARGET_SMALL_WAVE for _, v in vc)}/{len(vc)}')


def _pct_of_true(r, key):
    v, tb = r.get(key, math.nan), r.get('true_bias', math.nan)
    return f'{100 * v / tb:.1f}%' if math.isfinite(v) and math.isfinite(tb) and tb > 0 else 'n/a'


def _syst(p):
    from wavebias_ros.evaluation import systematic_rms
    return p.get('systematic', systematic_rms(p['rms'], p['se']))


def budget_markdown(rows):
    """The error-budget table in Markdown (docs/correction.md)."""
    out = ['| run | scored | uncorrected | total | (b) attitude | wave bias | (a) wave residual | (a) / wave | '
           '(a) beyond the scatter | (c) sampling SE | (d) prediction | (d) / true bias | realised - theory | Ta | Td | '
           '(a) minus the calm twin / wave bias minus the calm twin | Ta, calm twin taken out | '
           '(d) of a perfect motion sensor | (d): the sensing\'s share |',
           '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        ev = r.get('budget') or {}
        b = ev.get('budget') or {'error': ev.get('error', 'not computed')}
        nm = f'`{r["name"]}` seed {r.get("seed")}'
        if 'error' in b:
            out.append(f'| {nm} | n/a: {b["error"]} |' + ' |' * 17)
            continue

        def pm(part):
            p = b.get(part)
            if not p:
                return 'n/a'
            return f'{100 * p["rms"]:.2f} +- ' + (f'{100 * p["se"]:.2f}' if math.isfinite(p['se']) else 'n/a')
        wr, wb = b['wave_ratio'], b['raw_wave_bias']['rms']
        ta = wr <= TARGET_RATIO and (wb >= TARGET_SMALL_RAW or b['wave_residual']['rms'] < TARGET_SMALL_WAVE)
        pr = b.get('prediction_ratio', math.nan)
        out.append(f'| {nm} | {(r.get("scored_s") or 0) / 3600:.2f} h | {100 * b["raw_bias"]["rms"]:.2f} | '
                   f'{pm("total")} | {pm("attitude")} | {100 * wb:.2f} | {pm("wave_residual")} | {100 * wr:.1f}% | '
                   f'{100 * _syst(b["wave_residual"]):.2f} | '
                   f'{100 * b["sampling"]["rms"]:.2f} | {pm("prediction")} | {100 * pr:.1f}% | '
                   f'{pm("realised_minus_theory")} | {("pass" + (" (aim)" if wr <= AIM_RATIO else "")) if ta else "**fail**"} | '
                   f'{"pass" if pr <= TARGET_PRED_RATIO else "**fail**"} | {_calm_cells(r, b)} | '
                   f'{_pct_of_true(r, "pred_record_err")} | {_pct_of_true(r, "pred_est_err")} |')
    return '\n'.join(out)


def _calm_cells(r, b):
    """The two calm-twin columns of `budget_markdown`: '(a)' / 'wave' (cm/s) = ratio | Ta."""
    vc = wave_residual_vs_calm(r.get('budget'), r.get('calm_res'))
    if vc is None:
        return 'n/a (no calm twin) | n/a'
    w, sw = vc
    ratio = w / sw if sw > 0 else math.nan
    ta = ratio <= TARGET_RATIO and (sw >= TARGET_SMALL_RAW or w < TARGET_SMALL_WAVE)
    return (f'{100 * w:.2f} / {100 * sw:.2f} = {100 * ratio:.1f}% | '
            + (("pass" + (" (aim)" if ratio <= AIM_RATIO else "")) if ta else "**fail**"))


def load_results(folder):
    import pickle
    out = []
    for f in sorted(os.listdir(folder)):
        if f.endswith('.pkl'):
            with open(os.path.join(folder, f), 'rb') as fh:
                out.append(pickle.load(fh))
    return out


def print_all(results, markdown=False):
    by = {(r['name'], r.get('seed'), r['calm']): r for r in results}
    order = list(PRIORITY) + [n for n in MATRIX if n not in PRIORITY]
    wavy = sorted((r for r in results if not r['calm']),
                  key=lambda r: (order.index(r['name']) if r['name'] in order else 99, r.get('seed', 0)))
    rows = []
    for w in wavy:
        row = combine(w, by.get((w['name'], w.get('seed'), True)))
        row.update(seed=w.get('seed'), budget=w.get('budget'), scored_s=w.get('scored_s'), wall=w.get('wall'))
        rows.append(row)
    have8 = any(r['wavy']['has_averaged'] for r in rows)
    print_budget(rows)
    print()
    if markdown:
        print(budget_markdown(rows))
        print()
    print_table(rows, have8)
    print()
    summary(rows, have8)
    print()
    print_details(rows)
    print()


def print_from(folder, markdown=False):
    results = load_results(folder)
    if not results:
        raise SystemExit(f'correction_accuracy: no runs in {folder}')
    print(machine_line('wave-bias correction accuracy: the tables of the runs in ' + folder))
    print_all(results, markdown)


# ------------------------------------------------------------------ main

def motion_start_s(imu_rate=50.0):
    """When the AHRS node's first wavebias/motion comes (s): levelling plus the motion filters' settling."""
    from wavebias_ros import wave_ahrs
    from wavebias_ros.ros.nodes.ahrs_processor import AhrsProcessor
    init = float(AhrsProcessor.PARAMETERS['init_duration_s'].default)
    try:
        return init + float(wave_ahrs.WaveAHRS(imu_rate).motion_settling_time)
    except (AttributeError, TypeError):
        return init


# the revision whose code this process loaded (the JSON's machine line has the one checked out
# when a run is written, which a long benchmark can outlive)
CODE_REV = None


def git_rev():
    try:
        return subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', 'HEAD'], capture_output=True,
                              text=True, timeout=10).stdout.strip() or '?'
    except (OSError, subprocess.SubprocessError):
        return '?'


def main(argv=None):
    global CODE_REV
    CODE_REV = git_rev()
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help=f'{len(QUICK)} scenarios, 600 s window, 1200 s scored')
    ap.add_argument('--scenarios', default=None, help='comma-separated names (default: all, or the quick set)')
    ap.add_argument('--duration', type=float, default=None, help='seconds scored (default 3600; quick 1200)')
    ap.add_argument('--window', type=float, default=None, help='spectrum window_s (default 1200; quick 600)')
    ap.add_argument('--jobs', type=int, default=os.cpu_count() or 1)
    ap.add_argument('--no-calm', action='store_true', help='skip the calm twins')
    ap.add_argument('--no-timing', action='store_true', help='skip the per-ping timing')
    ap.add_argument('--timing-only', action='store_true', help='only the per-ping timing')
    ap.add_argument('--keep', default=None, metavar='DIR', help='keep the output bags and parameters here')
    ap.add_argument('--list', action='store_true', help='list the scenarios and exit')
    ap.add_argument('--results', default=None, metavar='DIR',
                    help='write every run there the moment it is done (<name>@<seed>[_calm].pkl and the error '
                         'budget as .json) and skip the runs already there (a cut run resumes)')
    ap.add_argument('--table', default=None, metavar='DIR',
                    help='only print the tables from the runs in DIR (a partial run counts)')
    ap.add_argument('--markdown', action='store_true', help='with --table: the budget table in Markdown too')
    ap.add_argument('--no-seeds', action='store_true', help='skip the extra seeds (EXTRA_SEEDS)')
    ap.add_argument('--add-record', default=None, metavar='DIR',
                    help="add a perfect motion sensor's prediction (record_prediction.py) to the runs in DIR written "
                         'before it existed, then print their tables')
    args = ap.parse_args(argv)
    if args.list:
        for name, (sc, _) in MATRIX.items():
            print(f'{name:46s} {describe(sc)}')
        return
    if args.add_record:
        add_record(args.add_record)
        return print_from(args.add_record, args.markdown)
    if args.table:
        return print_from(args.table, args.markdown)
    names = (args.scenarios.split(',') if args.scenarios else
             list(QUICK) if args.quick else list(PRIORITY) + [n for n in MATRIX if n not in PRIORITY])
    for nm in names:
        if nm not in MATRIX:
            raise SystemExit(f'correction_accuracy: unknown scenario {nm!r}; --list shows them')
    scored = args.duration or (1200.0 if args.quick else 3600.0)
    window = args.window or (600.0 if args.quick else 1200.0)
    settle = motion_start_s()
    skip = window + settle + SKIP_MARGIN_S
    duration = skip + scored
    sys.stdout.reconfigure(line_buffering=True)
    wall0 = time.perf_counter()
    print(machine_line('wave-bias correction accuracy: the node chain on a scenario matrix'))
    print(f'# git {git_rev()}; {len(names)} scenarios{"" if args.no_calm else " + calm twins (Hs " + str(CALM_HS) + " m)"}'
          f' x {duration:.0f} s simulated, scored over the last {scored:g} s (from {skip:.0f} s: the AHRS motion '
          f'output from {settle:.0f} s (levelling + motion-filter settling), the spectrum window {window:g} s, '
          f'{SKIP_MARGIN_S:g} s margin); seeds = index in the matrix + 1')
    s0 = Sensors()
    print(f'# sensors: scenarios.Sensors defaults -- ADCP {100 * s0.adcp_noise:g} cm/s radial noise per ping and '
          f'cell, {100 * s0.adcp_dropout:g}% dropouts; IMU 50 Hz, gyro {s0.gyro_arw_deg_rt_h:g} deg/sqrt(h) '
          f'{s0.gyro_bias_deg_h:g} deg/h bias, accelerometer {s0.accel_noise_ug_rt_hz:g} ug/sqrt(Hz) '
          f'{s0.accel_bias_mg:g} mg bias, magnetometer {s0.mag_noise_ut:g} uT; GPS 2 Hz (surface) or pressure 1 Hz')
    print(f'# node parameters per scenario: params_for() (ahrs as config/*.yaml; spectrum window_s {window:g}, '
          'update 60 s; platform depth, propulsion, configured gamma, water depth as the scenario; '
          'use_estimated_gamma true, reference relative)')
    print()
    jobs = []
    wavy_runs = []
    for nm in ([] if args.timing_only else names):
        wavy_runs.append((nm, list(MATRIX).index(nm) + 1))
    if not args.no_seeds and not args.quick:
        wavy_runs += [(nm, sd) for nm in names for sd in EXTRA_SEEDS.get(nm, ())]
    runs = [(nm, False, sd) for nm, sd in wavy_runs]
    if not args.no_calm:  # the calm twins after every wavy run: a cut run has the wavy ones first
        runs += [(nm, True, sd) for nm, sd in wavy_runs]
    done = set()
    if args.results and os.path.isdir(args.results):
        done = {f[:-4] for f in os.listdir(args.results) if f.endswith('.pkl')}
    for nm, calm, sd in runs:
        if run_key(nm, sd, calm) not in done:
            jobs.append((nm, calm, duration, skip, window, sd, args.keep, args.results))
    print(f'  {len(jobs)} runs on {args.jobs} processes ({len(runs) - len(jobs)} already in {args.results})',
          file=sys.stderr, flush=True)
    if args.jobs > 1 and jobs:
        with multiprocessing.get_context('fork').Pool(args.jobs, maxtasksperchild=1) as pool:
            results = pool.map(run_one, jobs, chunksize=1)
    else:
        results = [run_one(j) for j in jobs]
    if args.results:
        results = load_results(args.results)
    if results:
        print_all(results)
    if not args.no_timing:
        load0, steal0 = os.getloadavg()[0], steal_seconds()
        nb, nc, tm = ping_timing(600.0, 600.0 + motion_start_s() + TIMING_AFTER_S)
        print(f'per-ping processing: CorrectionProcessor.handle of one ping, {nb} beams x {nc} cells '
              f'({TIMING_SCENARIO}, {TIMING_AFTER_S:g} s after the first spectrum, the first 30 pings after it '
              f'excluded); target median < {TARGET_PING_MS:g} ms; load average {load0:.2f} -> '
              f'{os.getloadavg()[0]:.2f}, steal {steal_seconds() - steal0:.1f} s')
        for mode, t in tm.items():
            print(f'  {mode:20s} {t["n"]:4d} pings: wall median {t["median"]:.3f} ms, p90 {t["p90"]:.3f}, '
                  f'p99 {t["p99"]:.3f}, max {t["max"]:.1f} ms; ratio {TARGET_PING_MS / t["median"]:.2f}; '
                  f'thread CPU median {t["cpu_median"]:.3f}, p90 {t["cpu_p90"]:.3f}, p99 {t["cpu_p99"]:.3f} ms; '
                  f'{t["predictions"]} bias predictions computed'
                  + (f'; {t["not_released"]} pings not released by their own call' if t['not_released'] else ''))
        print('  live latency (ping published -> bias-corrected profile received, DDS): bench/live_latency.py')
        print()
    print(f'# total wall time {time.perf_counter() - wall0:.0f} s')


if __name__ == '__main__':
    main()
