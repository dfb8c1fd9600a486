"""Accuracy and speed of the on-board directional wave spectrum against DIWASP (EMEP, IMLM).

Data: the cases of `CASES` are simulated as bench/ahrs_accuracy.py simulates its own (its
`Case`, `TwoPeakSea` and `scenario_of`, imported): `scenarios.simulate_scenario` drives the
semi-analytical model (true specific force and angular rate in the body frame of a drifting
platform that moves and tilts with the waves) and adds the MEMS errors of
`scenarios.Sensors` (gyro 0.2 deg/sqrt(h), bias 10 deg/h with a 1 deg/h/sqrt(h) walk;
accelerometer 100 ug/sqrt(Hz), bias 5 mg; magnetometer 0.5 uT at 10 Hz); IMU at 50 Hz (the
rate of config/asv_down.yaml; ahrs_accuracy's 100 Hz would double the simulation time). Our
AHRS (`wave_ahrs.run_batch` with the ahrs_node parameters of config/asv_down.yaml,
`ahrs_accuracy.our_params`) runs on it from t = 0 and its motion is kept at the node's
published rate (every ``publish_decimation``-th sample, 10 Hz): that displacement (ENU,
high-passed) and its tilt are what the spectrum node sees.
Each run lasts ``--spinup`` (300 s: levelling, Kalman convergence, motion filter settling)
plus one window (``--window``, 1200 s); the estimate is made on the last window. Seas:
JONSWAP (gamma 3.3) with cos-2s spreading from `scenarios.Sea` (bimodal: `TwoPeakSea`, a
wind sea plus a swell), one component per (f, theta) cell with the frequency jittered inside
its bin; frequency step 1/240 Hz (the estimator's bin), 72 directions (5 deg) for spreads up
to 20 deg, 36 above; the sea covers f_min..f_max of the case, which is also the estimator's
band. Deep water. Seed = case number.

Estimators, all on the same window in the same run:

* ours: `wave_spectrum.estimate_spectrum(t, xyz, tilt, ...)` with the band of the case, the
  platform depth, ``n_directions=72``, and ``motion_response`` = the AHRS motion filter's
  response as the spectrum node builds it (`MotionFilter.response` with the ahrs_node's
  corner periods, order and design); its defaults otherwise (Welch segments of window/5,
  50% overlap, 2 Hz grid, noise floor 0.1, directional method of the module). ``tilt`` =
  (R[0,2]/R[2,2], R[1,2]/R[2,2]) of the AHRS attitude (ENU <- body), for gamma. Keyword
  arguments the installed estimator does not take are left out (the header says which),
  and result fields it does not have print n/a.
* ours on the true motion (diagnostic, last column): the same call on the simulated true
  displacement and tilt, no filter response: what a 20-min record of this sea allows with
  error-free motion (random-phase sampling variability of Hs, Tp, spread ...). The
  difference to "ours" is what the AHRS errors cost.
* DIWASP (the `diwasp` package 0.1.1, a port of Johnson's Matlab toolbox), EMEP and IMLM
  through its `dirspec`, on the same 2 Hz grid of the same window: EstimationParameters
  (method, nfft = our segment length, so its frequencies are ours, dres = 72; iter and
  smoothing at their defaults: 100, on), ``freqs`` = our frequencies in the band, ``dirs`` =
  0, 5, ..., 355 deg (its Cartesian convention: the direction the waves travel TO,
  anticlockwise from East; converted to ours, nautical FROM = 270 - theta). What it is
  given: three co-located sensors at the platform's height above the bed of a 500 m deep
  basin (less for f_max > 0.5 Hz: cosh(k z) must not overflow; deep water down to f_min
  either way): the AHRS heave as PRES (its transfer function cosh(k z)/cosh(k d) is the
  vertical excursion's attenuation e^{k z0} in deep water; its ELEV has no depth) and the
  AHRS horizontal displacement differentiated to velocity as VELX, VELY (cosh(k z)/sinh(k d)
  times sigma, the horizontal orbital velocity). The differentiation (i omega) and the
  division by the AHRS filter's response (the same response ours divides out, cut where
  it is below 0.1) are done by FFT over the window, after removing the straight line
  through its end points so that the window wraps continuously; their cost (a few ms) is
  not in DIWASP's time. Why not its displacement types: diwasp 0.1.1's DSPX/DSPY transfer
  functions carry a spurious 1/sigma (the horizontal excursion of a unit wave is
  cosh(k z)/sinh(k d), dimensionless), and its VELZ/ACC* omit the quadrature phase the
  vertical velocity (and the horizontal acceleration) has against the elevation: the
  start-up check prints what each layout gives on error-free motion. EMEP: diwasp 0.1.1's
  EMEP compares the cross-spectra with the transfer-function products without dividing
  them by the surface spectrum as the Matlab original's EMEP.m does
  (phi = Co / (sigCo Ss)): as shipped it returns a broad, nearly flat D (the start-up check
  shows it). The bench runs EMEP with that division restored (a subclass whose
  ``estimate`` divides the cross-spectra by the first sensor's surface spectrum Ss, as
  dirspec computes it, then calls the shipped EMEP; installed in diwasp.core's method table
  for the EMEP runs); IMLM runs as shipped.

Metrics, each estimator against the truth (the simulated sea's `DirectionalSpectrum`):

* Hs: ours = its ``hs`` (4 sqrt(m0) over its valid band); DIWASP = the same over the same
  band from its S(f) = sum_theta S dtheta. Truth = the sea's Hs (all of it; the header line
  of each case also gives the truth within the band). Target 3%.
* Tp: ours = its ``tp`` (parabolic peak); DIWASP: the same rule on its S(f) in the band.
  Truth: the nominal Tp (unimodal), the peak of the true S(f) (bimodal). Error in bins of
  the estimator (1 / segment); target: within one bin.
* peak direction: the direction (atan2 b1, a1) at the peak bin of S(f); DIWASP's b1, a1 from
  its D(f, theta); truth: the sea's direction at its peak frequency. Target 5 deg.
* mean direction (information): energy-weighted a1, b1 over the band.
* spread: Kuik's sqrt(2 (1 - r1)) of the energy-weighted a1, b1 over the band (ours: its
  ``spread_deg``; DIWASP and the truth: the same over the same band). Target 5 deg.
* surface Stokes drift: ours = its ``stokes_surface`` (from its rebuilt directional spectrum,
  with its f^-5 tail where the band is cut); DIWASP: `DirectionalSpectrum.stokes_drift(0)`
  of its whole output (every frequency of the band, no tail model); truth: the sea's.
  Error = |U_est - U_true| / |U_true| (vector); target 5%.
* D error: at every frequency of the energetic band (our valid band where the true S(f) is
  above 10% of its peak) the L1 distance between the estimated and the true normalised
  directional distribution, int |D_est - D_true| dtheta on the common 5 deg grid (each
  normalised to int D dtheta = 1): 0 = perfect, 2 = disjoint; the row gives the RMS over
  those frequencies. No absolute target (ours at most DIWASP's).
* two systems (bimodal seas): at the estimator's bin nearest each system's peak frequency,
  the local maximum of D(theta) (at least 20% of the row's largest) nearest the system's
  direction; error = its distance to the system's direction; target 10 deg for both.
  Information line: the local maxima of the frequency-integrated directional spectrum.
* gamma (ours only; DIWASP does not estimate the tilt response): the band average
  ``gamma``, against the platform's: -1 hydrostatic (deep water), +1 inertial (drifting),
  the number given otherwise (engineering convention, platform.py). Error |gamma - truth|;
  target 0.1.
* time per update: the estimator call alone on the window (ours: estimate_spectrum with the
  tilt; DIWASP: dirspec), wall time (perf_counter), best of ``--reps`` (5 for ours, 3 for
  each DIWASP method), in this process with nothing else running in it (the simulations run
  first, in a pool that is closed before any estimate is timed). Target: ours < 100 ms.

Targets apply as the issue puts them: Hs, Tp, peak direction, spread and Stokes drift on the
unimodal cases (the gamma cases are unimodal too), the two-system test on the bimodal ones,
gamma on every case; and ours at least as accurate as each DIWASP method on every metric
(the summary counts the cases where |ours - truth| <= |theirs - truth| as printed), and faster. Not a
test: nothing fails on a missed target.

Needs diwasp: .venv/bin/pip install -r requirements-bench.txt.

Run: .venv/bin/python bench/spectrum_accuracy.py [--quick] [--cases NAME,...] [--jobs N]
     [--window 1200] [--spinup 300] [--reps 5]
(default: 11 cases, 5-10 min on 2 cores depending on the load, ~7 GB per simulation process at
its peak; --quick: 3 cases of 600 s windows on a coarser sea, ~20 s.)
"""
import argparse
import dataclasses
import importlib.metadata
import inspect
import math
import multiprocessing
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import numpy as np  # noqa: E402
import ahrs_accuracy as aa  # noqa: E402  (its cases, scenario and AHRS parameters)
from bench_common import machine_line  # noqa: E402

from wavebias_ros import wave_ahrs  # noqa: E402
from wavebias_ros.platform import Platform  # noqa: E402
from wavebias_ros.scenarios import Sea, Sensors, fourier_coefficients, simulate_scenario  # noqa: E402
from wavebias_ros.semi_analytical_model import platform_kinematics  # noqa: E402
from wavebias_ros.spectra import DirectionalSpectrum  # noqa: E402
from wavebias_ros.wave_ahrs import MotionFilter  # noqa: E402
from wavebias_ros.wave_spectrum import attitude_tilt, estimate_spectrum, fourier_direction  # noqa: E402

TARGET_HS = 0.03  # relative
TARGET_TP_BINS = 1.0
TARGET_DIR = 5.0  # deg, peak direction
TARGET_SPREAD = 5.0  # deg
TARGET_STOKES = 0.05  # relative (vector)
TARGET_BIMODAL = 10.0  # deg, each system
TARGET_GAMMA = 0.1
TARGET_TIME_MS = 100.0
IMU_RATE = 50.0
N_DIRECTIONS = 72  # the common 5 deg grid
DIWASP_DEPTH = 500.0  # m, "deep" basin for DIWASP (it needs a finite depth)
ENERGETIC = 0.1  # the D error is taken where the true S(f) > 10% of its peak
SIGNIFICANT_PEAK = 0.2  # a local maximum of D counts if >= 20% of the row's largest


# ------------------------------------------------------------------ cases

@dataclass
class SpectrumCase:
    case: aa.Case  # name, sea, platform (ahrs_accuracy's)
    kind: str  # 'unimodal', 'bimodal', 'gamma' (a unimodal sea whose point is the tilt response)
    f_max: float = 0.5  # Hz, the sea's and the estimator's upper band edge

    @property
    def name(self):
        return self.case.name


F_MIN = 0.04  # Hz, the sea's and the estimator's lower band edge (the spectrum node's default)


def _uni(hs, tp, direction, spread):
    return dict(hs=hs, tp=tp, direction=direction, spread=spread)


def _case(name, kind, sea_kw, platform, f_max=0.5, swell=None):
    if swell is None:
        sea = Sea(f_min=F_MIN, f_max=f_max, **sea_kw)
    else:
        sea = aa.TwoPeakSea(f_min=F_MIN, f_max=f_max, **sea_kw, **{f'swell_{k}': v for k, v in swell.items()})
    return SpectrumCase(aa.Case(name, sea, platform), kind, f_max)


def _surface(tilt, heading):
    return Platform(depth=0.3, tilt=tilt, heading=heading)


CASES = [
    _case('surf_hydro_hs2_tp9_s30', 'unimodal', _uni(2.0, 9.0, 250.0, 30.0), _surface('hydrostatic', 60.0)),
    _case('surf_hydro_hs0.5_tp4_s20', 'unimodal', _uni(0.5, 4.0, 60.0, 20.0), _surface('hydrostatic', 10.0),
          f_max=0.8),
    _case('surf_inertial_hs4_tp14_s10', 'unimodal', _uni(4.0, 14.0, 300.0, 10.0), _surface('inertial', 200.0)),
    _case('surf_hydro_hs1_tp6_s40', 'unimodal', _uni(1.0, 6.0, 160.0, 40.0), _surface('hydrostatic', 290.0)),
    _case('sub10_inertial_hs2_tp10_s25', 'unimodal', _uni(2.0, 10.0, 20.0, 25.0),
          Platform(depth=10.0, tilt='inertial', heading=135.0)),
    _case('sub30_hydro_hs3_tp16_s15', 'unimodal', _uni(3.0, 16.0, 210.0, 15.0),
          Platform(depth=30.0, tilt='hydrostatic', heading=45.0)),
    _case('surf_hydro_wind+swell', 'bimodal', _uni(2.0, 6.0, 250.0, 30.0), _surface('hydrostatic', 320.0),
          swell=_uni(1.5, 13.0, 170.0, 15.0)),
    _case('sub10_inertial_wind+swell', 'bimodal', _uni(1.5, 7.0, 90.0, 25.0),
          Platform(depth=10.0, tilt='inertial', heading=250.0), swell=_uni(2.0, 14.0, 200.0, 10.0)),
    _case('gamma_surf_hydro_hs1.5_tp8', 'gamma', _uni(1.5, 8.0, 330.0, 25.0), _surface('hydrostatic', 100.0)),
    _case('gamma_surf_inertial_hs1.5_tp8', 'gamma', _uni(1.5, 8.0, 100.0, 25.0), _surface('inertial', 330.0)),
    _case('gamma_sub10_-0.5_hs2_tp11', 'gamma', _uni(2.0, 11.0, 45.0, 20.0),
          Platform(depth=10.0, tilt=-0.5, heading=200.0)),
]
QUICK_CASES = ('surf_hydro_hs2_tp9_s30', 'surf_hydro_wind+swell', 'gamma_sub10_-0.5_hs2_tp11')


def gridded(sc, window, quick):
    """The case with its sea on the estimator's frequency step (1/segment) and its direction grid."""
    sea = sc.case.sea
    segment = window / 5.0
    step = 2.0 / segment if quick else 1.0 / segment  # quick: a coarser sea (half the components)
    nf = int(round((sc.f_max - F_MIN) / step)) + 1
    spreads = [sea.spread] + ([sea.swell_spread] if isinstance(sea, aa.TwoPeakSea) else [])
    nd = 72 if min(spreads) <= 20.0 and not quick else 36
    sea = dataclasses.replace(sea, n_frequencies=nf, n_directions=nd)
    return dataclasses.replace(sc, case=dataclasses.replace(sc.case, sea=sea))


def gamma_truth(platform):
    t = platform.tilt
    if t == 'hydrostatic':
        return complex(-1.0)  # -Fp/Fs, deep water
    if t == 'inertial':
        return complex(1.0)  # drifting: gamma_p = 1
    if t == 'none':
        return complex(0.0)
    return complex(t)


def systems(sea):
    """[(label, hs, tp, direction)] of the sea's wave systems."""
    out = [('wind sea' if isinstance(sea, aa.TwoPeakSea) else 'sea', sea.hs, sea.tp, sea.direction)]
    if isinstance(sea, aa.TwoPeakSea):
        out.append(('swell', sea.swell_hs, sea.swell_tp, sea.swell_direction))
    return out


def describe(sc, window):
    c = sc.case
    return (f'{c.describe()}; band {F_MIN:g}-{sc.f_max:g} Hz, frequency step {1 / (window / 5):.5f} Hz')


# ------------------------------------------------------------------ simulation (pool)

def sensors():
    return Sensors(imu_rate=IMU_RATE, mag_rate=10.0, truth_rate=IMU_RATE, adcp_rate=1.0 / 7200.0)


def node_decimation():
    import yaml
    with open(ROOT / 'config' / 'asv_down.yaml') as fh:
        p = yaml.safe_load(fh)['ahrs_node']['ros__parameters']
    return int(p.get('publish_decimation', 1))


def simulate(job):
    """One case: the scenario, our AHRS over it, the node-rate motion of the last window (+ truth)."""
    sc, duration, window, seed, params, decimation = job
    t0 = time.perf_counter()
    scen = dataclasses.replace(aa.scenario_of(sc.case, duration), sensors=sensors())
    d = simulate_scenario(scen, duration=duration, seed=seed)
    t_sim = time.perf_counter() - t0
    imu = d.imu
    r = wave_ahrs.run_batch(imu['time'], imu['angular_velocity'], imu['linear_acceleration'], d.mag['time'],
                            d.mag['field'], **params)
    rows = np.arange(0, r.time.size, decimation)  # what the node publishes
    t_end = float(r.time[rows[-1]])
    rows = rows[r.time[rows] >= t_end - window - 1.0]
    tr = d.truth
    if tr['time'].size != imu['time'].size:
        raise SystemExit('spectrum_accuracy: expected the truth at every IMU sample')
    idx = r.index[rows]
    out = dict(name=sc.name, t=r.time[rows].copy(), xyz=r.displacement[rows].copy(), tilt=attitude_tilt(r.matrix[rows]),
               t_true=tr['time'][idx].copy(), xyz_true=tr['displacement'][idx].copy(),
               tilt_true=attitude_tilt(tr['attitude'][idx]), convergence=float(r.convergence_time),
               converged=bool(r.converged[rows[0]]), n_components=len(d.wavefield),
               stokes_truth=np.asarray(tr['stokes_surface']), t_sim=t_sim, t_total=time.perf_counter() - t0)
    return out


# ------------------------------------------------------------------ DIWASP

def _diwasp():
    try:
        import diwasp  # noqa: F401
        from diwasp.methods import EMEP
    except ImportError as exc:
        raise SystemExit(f'spectrum_accuracy: diwasp is not installed ({exc}).\n'
                         '  Install it with: .venv/bin/pip install -r requirements-bench.txt')

    class EMEPNormalised(EMEP):
        """diwasp 0.1.1's EMEP with the Matlab original's division of the cross-spectra by the
        surface spectrum of the first sensor (EMEP.m: phi = Co / (sigCo Ss)), Ss as dirspec
        computes it (auto-spectrum over the largest |transfer function|, at least 0.1)."""

        def estimate(self, csd_matrix, transfer_matrix, kx):
            h = np.maximum(np.max(np.abs(transfer_matrix[:, :, 0]), axis=1), 0.1)
            ss = np.real(csd_matrix[:, 0, 0]) / h ** 2
            ss = np.where(ss > 0, ss, 1.0)
            return super().estimate(csd_matrix / ss[:, None, None], transfer_matrix, kx)

    return EMEP, EMEPNormalised


class Diwasp:
    """dirspec calls with the method table switched as needed."""

    def __init__(self):
        import diwasp.core as core
        from diwasp import EstimationMethod, EstimationParameters, InstrumentData, SensorType, dirspec
        self.core, self.EM, self.EP, self.ID, self.ST, self.dirspec = (core, EstimationMethod, EstimationParameters,
                                                                       InstrumentData, SensorType, dirspec)
        self.EMEP, self.EMEPNormalised = _diwasp()

    def run(self, method, data, types, z_bed, depth, fs, freqs, nfft, emep_fix=True):
        """(SpectralMatrix, seconds); method 'EMEP' or 'IMLM'."""
        core = self.core
        shipped = core.METHOD_CLASSES[self.EM.EMEP]
        if method == 'EMEP':
            core.METHOD_CLASSES[self.EM.EMEP] = self.EMEPNormalised if emep_fix else self.EMEP
        try:
            inst = self.ID(data=np.ascontiguousarray(data), layout=np.array([[0.0, 0.0, z_bed]] * len(types)).T,
                           datatypes=[getattr(self.ST, s) for s in types], depth=depth, fs=fs)
            ep = self.EP(method=getattr(self.EM, method), nfft=int(nfft), dres=N_DIRECTIONS)
            dirs = np.arange(N_DIRECTIONS) * 360.0 / N_DIRECTIONS
            with warnings.catch_warnings(), np.errstate(all='ignore'):
                warnings.simplefilter('ignore')
                t0 = time.perf_counter()
                sm, _ = self.dirspec(inst, ep, freqs=np.asarray(freqs, float), dirs=dirs, verbose=0)
                dt = time.perf_counter() - t0
        finally:
            core.METHOD_CLASSES[self.EM.EMEP] = shipped
        return sm, dt


def diwasp_to_nautical(sm):
    """DIWASP's S (nf, nd) on Cartesian TO directions -> (nf, nd) on our grid 0, 5, ... deg FROM."""
    dirs_c = np.asarray(sm.dirs, float)
    step = 360.0 / N_DIRECTIONS
    j = np.rint(((270.0 - dirs_c) % 360.0) / step).astype(int) % N_DIRECTIONS
    S = np.zeros((sm.S.shape[0], N_DIRECTIONS))
    S[:, j] = np.nan_to_num(np.asarray(sm.S, float), nan=0.0, posinf=0.0)
    return np.maximum(S, 0.0)


def diwasp_depth(f_max):
    """A 'deep' basin for DIWASP: 500 m, less if cosh(k z) would overflow at f_max (k z < 600)."""
    k = (2 * math.pi * f_max) ** 2 / wave_ahrs.GRAVITY
    return min(DIWASP_DEPTH, 600.0 / k)


def diwasp_inputs(t_grid, z, e, n, response, noise_floor=0.1):
    """PRES, VELX, VELY series for DIWASP from the AHRS heave and horizontal displacement on
    the 2 Hz grid: the filter response divided out and the horizontal differentiated (FFT)."""
    fs = 1.0 / float(t_grid[1] - t_grid[0])
    m = t_grid.size
    f = np.fft.rfftfreq(m, 1.0 / fs)
    if response is None:
        hh = hz = np.ones_like(f, dtype=complex)
    else:
        hh, hz = (np.asarray(h, complex) * np.ones_like(f) for h in response(np.where(f > 0, f, 1e-6)))

    def prep(x, h, differentiate):
        x = np.asarray(x, float)
        x = x - (x[0] + (x[-1] - x[0]) * np.arange(m) / (m - 1))  # wraps continuously
        X = np.fft.rfft(x)
        keep = (np.abs(h) >= noise_floor) & (f > 0)
        with np.errstate(divide='ignore', invalid='ignore'):
            X = np.where(keep, X / np.where(keep, h, 1.0), 0.0)
        if differentiate:
            X = X * (2j * np.pi * f)  # numpy's FFT: d/dt -> +i omega
        return np.fft.irfft(X, m)

    return np.stack([prep(z, hz, False), prep(e, hh, True), prep(n, hh, True)], axis=1)


# ------------------------------------------------------------------ metrics

@dataclass
class Estimate:
    label: str
    f: np.ndarray  # the common band's frequencies
    S: np.ndarray  # S(f) (m^2/Hz) there
    D: np.ndarray  # (nf, 72) normalised D(theta) there (1/deg), nautical grid
    hs: float
    tp: float
    peak_dir: float
    mean_dir: float
    spread: float
    stokes: np.ndarray  # (2,) m/s
    gamma: complex = complex('nan')
    seconds: float = math.nan
    note: str = ''
    hs_std: float = math.nan


def dirs_grid():
    return np.arange(N_DIRECTIONS) * 360.0 / N_DIRECTIONS


def moments(D):
    """a1, b1 of rows of D on the nautical grid."""
    th = np.deg2rad(dirs_grid())
    tot = D.sum(1)
    with np.errstate(invalid='ignore', divide='ignore'):
        return (D @ np.cos(th)) / tot, (D @ np.sin(th)) / tot


def normalise_rows(D):
    tot = D.sum(1, keepdims=True) * (360.0 / N_DIRECTIONS)
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(tot > 0, D / np.where(tot > 0, tot, 1.0), 1.0 / 360.0)


def peak_frequency(f, S):
    """Our estimator's rule: the largest bin, refined by a parabola through its neighbours."""
    ip = int(np.argmax(S))
    fp = float(f[ip])
    df = float(f[1] - f[0]) if f.size > 1 else 1.0
    if 0 < ip < f.size - 1 and f[ip + 1] - f[ip - 1] < 2.5 * df:
        y0, y1, y2 = S[ip - 1], S[ip], S[ip + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            fp += 0.5 * df * (y0 - y2) / den
    return fp, ip


def bulk(label, f, S, D, stokes, seconds=math.nan, note=''):
    """An `Estimate` from S(f) and D(f, theta) on the common band, by our estimator's definitions."""
    df = float(f[1] - f[0])
    hs = 4.0 * math.sqrt(max(float(np.sum(S) * df), 0.0))
    fp, ip = peak_frequency(f, S)
    a1, b1 = moments(D)
    peak_dir = float(np.mod(np.degrees(np.arctan2(b1[ip], a1[ip])), 360.0))
    w = S / np.sum(S)
    d, s = fourier_direction(float(np.sum(w * a1)), float(np.sum(w * b1)))
    return Estimate(label, f, S, normalise_rows(D), hs, 1.0 / fp, peak_dir, float(d), float(s), np.asarray(stokes),
                    seconds=seconds, note=note)


def ours_estimate(label, e, band_f, seconds=math.nan):
    """Our result on the common band (its own bulk values, as the node publishes them)."""
    f = e.frequency
    rows = np.searchsorted(f, band_f - 1e-9)
    S = np.asarray(e.energy, float)[rows]
    D = np.full((band_f.size, N_DIRECTIONS), np.nan)
    ds = e.directional
    if ds is not None:
        if ds.direction.size != N_DIRECTIONS:
            raise SystemExit(f'spectrum_accuracy: our directional grid has {ds.direction.size} directions, '
                             f'expected {N_DIRECTIONS}')
        j = np.searchsorted(ds.frequency, band_f - 1e-9)
        j = np.clip(j, 0, ds.frequency.size - 1)
        ok = np.abs(ds.frequency[j] - band_f) < 1e-9
        D[ok] = ds.density[j[ok]]
    D = np.where(np.isfinite(D), D, 1.0)
    est = Estimate(label, band_f, S, normalise_rows(D), float(e.hs), float(e.tp), float(e.peak_direction),
                   float(e.mean_direction), float(e.spread_deg), np.asarray(e.stokes_surface, float),
                   gamma=complex(getattr(e, 'gamma', complex('nan'))), seconds=seconds,
                   note=','.join(getattr(e, 'flags', []) or []), hs_std=float(getattr(e, 'hs_std', math.nan)))
    return est


@dataclass
class Truth:
    spectrum: DirectionalSpectrum  # the simulated sea, on the 5 deg grid
    hs: float
    tp: float
    fp: float
    peak_dir: float
    mean_dir: float
    spread: float
    stokes: np.ndarray
    S: np.ndarray  # on the common band
    D: np.ndarray  # on the common band, normalised
    hs_band: float
    gamma: complex


def truth_of(sc, band_f):
    sea = sc.case.sea
    spec = dataclasses.replace(sea, n_directions=N_DIRECTIONS).spectrum()  # same S(f), 5 deg grid
    f_t = spec.frequency
    dens = np.stack([np.interp(band_f, f_t, spec.density[:, j]) for j in range(N_DIRECTIONS)], axis=1)
    S = dens.sum(1) * spec.direction_step
    D = normalise_rows(dens)
    if isinstance(sea, aa.TwoPeakSea):
        Sf = spec.frequency_spectrum()
        fp = float(f_t[np.argmax(Sf)])
        a1, b1, _, _ = fourier_coefficients(spec)
        peak_dir = float(np.mod(np.degrees(np.arctan2(b1[np.argmax(Sf)], a1[np.argmax(Sf)])), 360.0))
        tp = 1.0 / fp
    else:
        tp, fp, peak_dir = sea.tp, 1.0 / sea.tp, sea.direction
    a1, b1 = moments(D)
    w = S / S.sum()
    d, s = fourier_direction(float(np.sum(w * a1)), float(np.sum(w * b1)))
    df = float(band_f[1] - band_f[0])
    return Truth(spec, float(sea.spectrum().hs()), tp, fp, peak_dir, float(d), float(s),
                 np.asarray(spec.stokes_drift(0.0, depth=sea.water_depth)), S, D,
                 4.0 * math.sqrt(float(np.sum(S) * df)), gamma_truth(sc.case.platform))


def angle_diff(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


def d_error(est, truth):
    """RMS over the energetic band of int |D_est - D_true| dtheta."""
    sel = truth.S >= ENERGETIC * truth.S.max()
    l1 = np.sum(np.abs(est.D[sel] - truth.D[sel]), axis=1) * (360.0 / N_DIRECTIONS)
    return float(np.sqrt(np.mean(l1 ** 2))) if l1.size else math.nan


def local_maxima(row, rel=SIGNIFICANT_PEAK):
    """Indices of the circular local maxima of ``row`` at least ``rel`` of its largest."""
    prev, nxt = np.roll(row, 1), np.roll(row, -1)
    peaks = np.flatnonzero((row >= prev) & (row > nxt) & (row >= rel * row.max()))
    return peaks


def system_errors(est, sc):
    """[(label, f at the bin, nearest peak direction, error deg)] per wave system."""
    out = []
    th = dirs_grid()
    for label, hs, tp, direction in systems(sc.case.sea):
        i = int(np.argmin(np.abs(est.f - 1.0 / tp)))
        if abs(est.f[i] - 1.0 / tp) > 1.5 * (est.f[1] - est.f[0]):
            out.append((label, math.nan, math.nan, math.nan))  # its peak is outside the band
            continue
        peaks = local_maxima(est.D[i])
        if not peaks.size:
            out.append((label, float(est.f[i]), math.nan, math.nan))
            continue
        errs = [angle_diff(th[p], direction) for p in peaks]
        k = int(np.argmin(errs))
        out.append((label, float(est.f[i]), float(th[peaks[k]]), float(errs[k])))
    return out


def integrated_peaks(est):
    """Directions (deg) of the local maxima of the frequency-integrated directional spectrum (>= 10%)."""
    E = (est.D * est.S[:, None]).sum(0)
    return [float(dirs_grid()[p]) for p in local_maxima(E, 0.1)]


# ------------------------------------------------------------------ the estimators on one case

def accepted(func, kw):
    params = inspect.signature(func).parameters
    return {k: v for k, v in kw.items() if k in params}, sorted(k for k in kw if k not in params)


def best_time(fn, reps):
    best = math.inf
    out = None
    for _ in range(max(1, reps)):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def run_case(num, total, sc, data, params, window, reps, dw):
    platform = sc.case.platform
    th, tv, order, design = aa.motion_parameters(params)

    def response(f):  # as the spectrum node builds it (spectrum_processor.configure)
        return (MotionFilter.response(f, th, order, design=design),
                MotionFilter.response(f, tv, order, design=design))

    base = dict(window_s=window, f_min=F_MIN, f_max=sc.f_max, platform_depth=platform.depth, water_depth=None,
                n_directions=N_DIRECTIONS)
    kw_ahrs, missing = accepted(estimate_spectrum, dict(base, tilt=data['tilt'], motion_response=response))
    kw_true, _ = accepted(estimate_spectrum, dict(base, tilt=data['tilt_true']))
    t, xyz = data['t'], data['xyz']
    e, sec = best_time(lambda: estimate_spectrum(t, xyz, **kw_ahrs), reps)
    e_true = estimate_spectrum(data['t_true'], data['xyz_true'], **kw_true)
    band = e.valid & (e.frequency >= F_MIN - 1e-9) & (e.frequency <= sc.f_max + 1e-9)
    band_f = e.frequency[band]
    if band_f.size < 3:
        raise SystemExit(f'spectrum_accuracy: {sc.name}: our estimate has {band_f.size} valid bins')
    ours = ours_estimate('ours', e, band_f, sec)
    ours_true = ours_estimate('ours, true motion', e_true, band_f)
    truth = truth_of(sc, band_f)

    # DIWASP: same 2 Hz grid, same window, same frequencies (nfft = our segment)
    fs = float(kw_ahrs.get('sample_rate', inspect.signature(estimate_spectrum).parameters['sample_rate'].default))
    m = int(math.floor(window * fs + 1e-9))
    grid = t[-1] - np.arange(m)[::-1] / fs
    xi = np.stack([np.interp(grid, t, xyz[:, c]) for c in range(3)], axis=1)
    t0 = time.perf_counter()
    series = diwasp_inputs(grid, xi[:, 2], xi[:, 0], xi[:, 1], response)
    t_prep = time.perf_counter() - t0
    seg = window / 5.0
    nfft = int(round(seg * fs))
    f_all = e.frequency[(e.frequency >= F_MIN - 1e-9) & (e.frequency <= sc.f_max + 1e-9)]
    depth = diwasp_depth(sc.f_max)
    z_bed = depth - platform.depth
    peers = []
    for method in ('EMEP', 'IMLM'):
        runs = [dw.run(method, series, ['PRES', 'VELX', 'VELY'], z_bed, depth, fs, f_all, nfft)
                for _ in range(max(1, min(reps, 3)))]
        sm = runs[-1][0]
        secs = min(r[1] for r in runs)
        Sn = diwasp_to_nautical(sm)  # (nf_all, 72) m^2/Hz/deg
        rows = np.searchsorted(np.asarray(sm.freqs), band_f - 1e-9)
        dens_b = Sn[rows]
        S_b = dens_b.sum(1) * (360.0 / N_DIRECTIONS)
        ok = np.asarray(sm.freqs) > 0
        stokes = DirectionalSpectrum(np.asarray(sm.freqs)[ok], dirs_grid(), Sn[ok]).stokes_drift(0.0)
        peers.append(bulk(method, band_f, S_b, dens_b, stokes, secs))
    ests = [ours] + peers + [ours_true]
    return dict(sc=sc, truth=truth, ests=ests, e=e, e_true=e_true, band_f=band_f, missing=missing, t_prep=t_prep,
                depth=depth, data=data, df=float(band_f[1] - band_f[0]))


# ------------------------------------------------------------------ the tables

def fmt_err(v, unit, target, applies, prec=1):
    """'+1.2% ok' etc."""
    if v is None or not math.isfinite(v):
        return 'n/a'
    mark = ('ok' if abs(v) <= target else 'MISS') if applies else ''
    return f'{v:+.{prec}f}{unit} {mark}'.rstrip()


def case_rows(res):
    """Per metric: (name, truth text, [cell per estimator], [error per estimator], applies)."""
    sc, tr, ests = res['sc'], res['truth'], res['ests']
    df = res['df']
    uni = sc.kind in ('unimodal', 'gamma')
    rows = []

    def row(name, truth_txt, vals, errs, cells, applies):
        rows.append((name, truth_txt, cells, errs, applies))

    errs = [(x.hs / tr.hs - 1.0) * 100 for x in ests]
    row('Hs (m)', f'{tr.hs:.3f}', None, errs,
        [f'{x.hs:.3f} {fmt_err(er, "%", 100 * TARGET_HS, uni)}' for x, er in zip(ests, errs)], uni)
    errs = [(1.0 / x.tp - tr.fp) / df for x in ests]
    row('Tp (s)', f'{tr.tp:.2f}', None, errs,
        [f'{x.tp:.2f} {fmt_err(er, " bin", TARGET_TP_BINS, uni, 2)}' for x, er in zip(ests, errs)], uni)
    errs = [angle_diff(x.peak_dir, tr.peak_dir) for x in ests]
    row('peak direction (deg)', f'{tr.peak_dir:.1f}', None, errs,
        [f'{x.peak_dir:.1f} {fmt_err(er, "", TARGET_DIR, uni)}' for x, er in zip(ests, errs)], uni)
    errs = [angle_diff(x.mean_dir, tr.mean_dir) for x in ests]
    row('mean direction (deg)', f'{tr.mean_dir:.1f}', None, errs,
        [f'{x.mean_dir:.1f} {fmt_err(er, "", 0, False)}' for x, er in zip(ests, errs)], False)
    errs = [x.spread - tr.spread for x in ests]
    row('spread (deg)', f'{tr.spread:.1f}', None, errs,
        [f'{x.spread:.1f} {fmt_err(er, "", TARGET_SPREAD, uni)}' for x, er in zip(ests, errs)], uni)
    us = np.linalg.norm(tr.stokes)
    errs = [100 * float(np.linalg.norm(x.stokes - tr.stokes)) / us for x in ests]

    def stokes_txt(u):
        if not np.all(np.isfinite(u)):
            return 'n/a'
        return f'{100 * np.linalg.norm(u):.2f}@{(math.degrees(math.atan2(u[0], u[1]))) % 360:.0f}'
    row('Stokes surface (cm/s@to)', stokes_txt(tr.stokes), None, errs,
        [f'{stokes_txt(x.stokes)} {fmt_err(er, "%", 100 * TARGET_STOKES, uni)}' for x, er in zip(ests, errs)], uni)
    errs = [d_error(x, tr) for x in ests]
    row('D error (RMS L1)', '0', None, errs, [f'{er:.3f}' for er in errs], False)
    if sc.kind == 'bimodal':
        per = [system_errors(x, sc) for x in ests]
        for k, (label, hs, tp, direction) in enumerate(systems(sc.case.sea)):
            errs = [p[k][3] for p in per]
            cells = []
            for p in per:
                _, fk, dk, ek = p[k]
                cells.append('no peak' if not math.isfinite(ek) else
                             f'{dk:.0f} {fmt_err(ek, "", TARGET_BIMODAL, True, 0)}')
            row(f'{label} peak in D at {1 / tp:.3f} Hz', f'{direction:.0f}', None, errs, cells, True)
        row('peaks of int S df (deg)', ' '.join(f'{s[3]:.0f}' for s in systems(sc.case.sea)), None,
            [math.nan] * len(ests), [' '.join(f'{p:.0f}' for p in integrated_peaks(x)) or '-' for x in ests],
            False)
    g = tr.gamma
    errs = [abs(x.gamma - g) if x.label.startswith('ours') else math.nan for x in ests]
    row('gamma', f'{g.real:+.2f}{g.imag:+.2f}i', None, errs,
        [('n/a' if not math.isfinite(abs(x.gamma)) else
          f'{x.gamma.real:+.2f}{x.gamma.imag:+.2f}i {fmt_err(er, "", TARGET_GAMMA, True, 2)}')
         if x.label.startswith('ours') else '-' for x, er in zip(ests, errs)], True)
    row('time per update (ms)', '', None, [1e3 * x.seconds for x in ests],
        [('-' if not math.isfinite(x.seconds) else
          f'{1e3 * x.seconds:.1f}' + ((' ok' if 1e3 * x.seconds < TARGET_TIME_MS else ' MISS')
                                      if x.label == 'ours' else '')) for x in ests], False)
    return rows


def print_case(num, total, res, window):
    sc, tr, e, data = res['sc'], res['truth'], res['e'], res['data']
    bf = res['band_f']
    print(f'case {num}/{total} {sc.name} ({sc.kind}): {describe(sc, window)}; seed {num}; '
          f'{data["n_components"]} wave components')
    conv = data['convergence']
    print(f'  window {data["t"][0]:.0f}-{data["t"][-1]:.0f} s of AHRS motion at '
          f'{1 / np.median(np.diff(data["t"])):.0f} Hz (AHRS converged at {conv:.0f} s'
          f'{"" if data["converged"] else ", NOT converged at the window start"}); our valid band '
          f'{bf[0]:.3f}-{bf[-1]:.3f} Hz ({bf.size} bins of {res["df"]:.5f} Hz); truth Hs in that band '
          f'{tr.hs_band:.3f} m ({100 * (tr.hs_band / tr.hs) ** 2:.1f}% of the energy); '
          f'DIWASP basin {res["depth"]:.0f} m, '
          f'input preparation {1e3 * res["t_prep"]:.1f} ms (not timed in)')
    extra = []
    hs_std = res['ests'][0].hs_std
    extra.append(f'hs_std {hs_std:.3f} m' if math.isfinite(hs_std) else 'hs_std n/a')
    gc = getattr(e, 'gamma_coherence', None)
    extra.append(f'gamma coherence {gc:.2f}' if gc is not None and math.isfinite(gc) else 'gamma coherence n/a')
    gs = getattr(e, 'gamma_std', None)
    extra.append(f'gamma_std {gs:.3f}' if gs is not None and math.isfinite(gs) else 'gamma_std n/a')
    extra.append(f'check factor {e.check_factor:.3f}, quality {e.quality:.2f}, flags {e.flags or "none"}')
    extra.append(f'true motion: flags {res["e_true"].flags or "none"}')
    print('  ours: ' + '; '.join(extra))
    labels = [x.label for x in res['ests']]
    w = 22
    print(f'  {"metric":32s} {"truth":>11s} ' + ' '.join(f'{lab:>{w}s}' for lab in labels))
    for name, ttxt, cells, errs, applies in case_rows(res):
        print(f'  {name:32s} {ttxt:>11s} ' + ' '.join(f'{c:>{w}s}' for c in cells))
    print()


# ------------------------------------------------------------------ the start-up check of DIWASP

def diwasp_check(dw, window):
    """DIWASP on error-free motion (a 2 Hz record straight from the model) with three sensor
    layouts; EMEP as shipped and with the Matlab normalisation, IMLM. Stops if the layout the
    bench uses is off."""
    fs = 2.0
    t = np.arange(0.0, window, 1.0 / fs)
    seg = window / 5.0
    nfft = int(round(seg * fs))
    f = np.arange(int(math.ceil(F_MIN * seg)), int(0.5 * seg) + 1) / seg
    print(f'DIWASP layout check: error-free motion of a drifting platform at 0.3 m, JONSWAP Hs 2 m Tp 10 s '
          f'spread 20 deg, {window:g} s at 2 Hz; energy-weighted mean direction and spread (Kuik) over '
          f'{f[0]:.3f}-{f[-1]:.3f} Hz, Hs')
    worst = 0.0
    lines = []
    for direction in (250.0, 40.0):
        sea = Sea(hs=2.0, tp=10.0, direction=direction, spread=20.0, f_min=F_MIN, f_max=0.5,
                  n_frequencies=56, n_directions=36)
        kin = platform_kinematics(sea.wavefield(np.random.default_rng(7)), Platform(depth=0.3), t)
        x, v = kin.displacement, kin.velocity
        tr_spec = sea.spectrum()
        a1, b1, _, _ = fourier_coefficients(tr_spec)
        w = tr_spec.frequency_spectrum()
        d_t, s_t = fourier_direction(float(np.sum(w * a1) / w.sum()), float(np.sum(w * b1) / w.sum()))
        e = estimate_spectrum(t, x, window_s=window, f_min=F_MIN, f_max=0.5, platform_depth=0.3)
        lines.append((direction, 'ours (xyz)', '', e.mean_direction, e.spread_deg, e.hs, float(d_t), float(s_t)))
        layouts = (('ELEV+DSPX+DSPY (displacements)', ['ELEV', 'DSPX', 'DSPY'],
                    np.stack([x[:, 2], x[:, 0], x[:, 1]], 1)),
                   ('VELZ+VELX+VELY (velocities)', ['VELZ', 'VELX', 'VELY'], np.stack([v[:, 2], v[:, 0], v[:, 1]], 1)),
                   ('PRES+VELX+VELY (used)', ['PRES', 'VELX', 'VELY'], np.stack([x[:, 2], v[:, 0], v[:, 1]], 1)))
        for lab, types, data in layouts:
            for method, fix in (('EMEP', False), ('EMEP', True), ('IMLM', False)):
                sm, _ = dw.run(method, data, types, DIWASP_DEPTH - 0.3, DIWASP_DEPTH, fs, f, nfft, emep_fix=fix)
                Sn = diwasp_to_nautical(sm)
                est = bulk(method, f, Sn.sum(1) * 5.0, Sn, np.zeros(2))
                mlab = method + (' (Ss division restored)' if fix else ' (as shipped)' if method == 'EMEP' else '')
                lines.append((direction, lab, mlab, est.mean_dir, est.spread, est.hs, float(d_t), float(s_t)))
                if lab.endswith('(used)') and (method == 'IMLM' or fix):
                    worst = max(worst, angle_diff(est.mean_dir, d_t))
    print(f'  {"sea from":>8s}  {"input":32s} {"method":34s} {"mean dir":>8s} {"spread":>7s} {"Hs":>6s}   '
          f'{"true dir":>8s} {"spread":>7s}')
    for d, lab, mlab, md, sp, hs, dt_, st_ in lines:
        print(f'  {d:8.0f}  {lab:32s} {mlab:34s} {md:8.1f} {sp:7.1f} {hs:6.3f}   {dt_:8.1f} {st_:7.1f}')
    if worst > 10.0:
        raise SystemExit(f'spectrum_accuracy: DIWASP with the layout used is {worst:.1f} deg off on error-free '
                         'motion: the conventions are wrong')
    print(f'  ok: the layout used (EMEP with the Ss division restored, IMLM) is within {worst:.1f} deg of the true '
          'mean direction')
    print()


# ------------------------------------------------------------------ summary

def summary(results):
    metrics = ['Hs', 'Tp', 'peak dir', 'spread', 'Stokes', 'D err', 'bimodal', 'gamma', 'time']
    better = {m: {p: [0, 0] for p in ('EMEP', 'IMLM')} for m in metrics}  # [ours <= peer, compared]
    met = {m: [0, 0] for m in metrics}  # ours: [met, applicable]
    met_peer = {p: {m: [0, 0] for m in metrics} for p in ('EMEP', 'IMLM')}
    table = []
    for res in results:
        rows = {r[0]: r for r in case_rows(res)}
        sc = res['sc']
        uni = sc.kind in ('unimodal', 'gamma')

        def errs(name):
            return rows[name][3]
        cells = {}
        # (key, row, target, applies, format, decimals: ours and a peer tie when equal as printed)
        spec = [('Hs', 'Hs (m)', TARGET_HS * 100, uni, '{:+.1f}%', 1),
                ('Tp', 'Tp (s)', TARGET_TP_BINS, uni, '{:+.2f}', 2),
                ('peak dir', 'peak direction (deg)', TARGET_DIR, uni, '{:.1f}', 1),
                ('spread', 'spread (deg)', TARGET_SPREAD, uni, '{:+.1f}', 1),
                ('Stokes', 'Stokes surface (cm/s@to)', TARGET_STOKES * 100, uni, '{:.1f}%', 1),
                ('D err', 'D error (RMS L1)', math.inf, False, '{:.3f}', 3)]
        for key, name, target, applies, f, decimals in spec:
            ev = errs(name)[:3]
            cells[key] = ' / '.join(('n/a' if not math.isfinite(v) else f.format(v)) for v in ev)
            if applies:
                ok = [math.isfinite(v) and abs(v) <= target for v in ev]
                met[key][0] += ok[0]
                met[key][1] += 1
                for p, o in zip(('EMEP', 'IMLM'), ok[1:]):
                    met_peer[p][key][0] += o
                    met_peer[p][key][1] += 1
            for p, v in zip(('EMEP', 'IMLM'), ev[1:]):
                if math.isfinite(ev[0]) and math.isfinite(v):
                    better[key][p][0] += round(abs(ev[0]), decimals) <= round(abs(v), decimals)
                    better[key][p][1] += 1
        if sc.kind == 'bimodal':
            sys_rows = [r for n, r in rows.items() if n.endswith('Hz') and 'peak in D' in n]
            worst = [max((r[3][i] if math.isfinite(r[3][i]) else math.inf) for r in sys_rows) for i in range(3)]
            cells['bimodal'] = ' / '.join('none' if not math.isfinite(v) else f'{v:.0f}' for v in worst)
            ok = [v <= TARGET_BIMODAL for v in worst]
            met['bimodal'][0] += ok[0]
            met['bimodal'][1] += 1
            for p, o, v in zip(('EMEP', 'IMLM'), ok[1:], worst[1:]):
                met_peer[p]['bimodal'][0] += o
                met_peer[p]['bimodal'][1] += 1
                better['bimodal'][p][0] += worst[0] <= v
                better['bimodal'][p][1] += 1
        else:
            cells['bimodal'] = '-'
        g = errs('gamma')[0]
        cells['gamma'] = 'n/a' if not math.isfinite(g) else f'{g:.3f}'
        met['gamma'][0] += math.isfinite(g) and g <= TARGET_GAMMA
        met['gamma'][1] += 1
        tms = errs('time per update (ms)')[:3]
        cells['time'] = ' / '.join(f'{v:.0f}' if v >= 10 else f'{v:.1f}' for v in tms)
        met['time'][0] += tms[0] < TARGET_TIME_MS
        met['time'][1] += 1
        for p, v in zip(('EMEP', 'IMLM'), tms[1:]):
            better['time'][p][0] += tms[0] <= v
            better['time'][p][1] += 1
        table.append((sc.name, cells))
    print('summary: errors against the truth, ours / EMEP / IMLM (Hs %, Tp in bins, peak direction and spread '
          'in deg, Stokes drift % (vector), D error RMS L1, bimodal: the worse system\'s peak offset in deg, '
          'gamma |error| (ours), time per update ms)')
    head = ['case', 'Hs %', 'Tp bins', 'peak dir deg', 'spread deg', 'Stokes %', 'D error', 'bimodal deg',
            'gamma', 'ms/update']
    print('| ' + ' | '.join(head) + ' |')
    print('|' + '---|' * len(head))
    for name, c in table:
        print('| ' + ' | '.join([name] + [c[k] for k in metrics]) + ' |')
    print()
    print('targets met (cases where the target applies): ours / EMEP / IMLM')
    names = dict(Hs='Hs within 3%', Tp='Tp within one bin', **{'peak dir': 'peak direction within 5 deg'},
                 spread='spread within 5 deg', Stokes='surface Stokes drift within 5%',
                 bimodal='both systems of a bimodal sea within 10 deg', gamma='gamma within 0.1 (ours only)',
                 time='an update in under 100 ms (ours)')
    for k, text in names.items():
        m, n = met[k]
        peer = '' if k in ('gamma', 'time') else ''.join(
            f' / {met_peer[p][k][0]}/{met_peer[p][k][1]}' for p in ('EMEP', 'IMLM'))
        print(f'  {text:46s} {m}/{n}{peer}')
    print('ours at least as accurate as (time: at least as fast as) each DIWASP method, cases: vs EMEP, vs IMLM')
    for k in metrics:
        if k == 'gamma':
            continue
        print(f'  {k:10s} ' + ', '.join(f'{better[k][p][0]}/{better[k][p][1]}' for p in ('EMEP', 'IMLM')))
    print()
    print('what the AHRS errors cost: ours on the AHRS motion minus ours on the true motion (same record), and the '
          'true-motion errors against the truth (the record\'s own sampling variability)')
    head = ['case', 'Hs %', 'Tp bins', 'peak dir deg', 'spread deg', 'Stokes % of truth', 'D error', 'gamma',
            'true motion: Hs % / peak dir / spread / Stokes %']
    print('| ' + ' | '.join(head) + ' |')
    print('|' + '---|' * len(head))
    for res in results:
        o, t_ = res['ests'][0], res['ests'][-1]
        tr = res['truth']
        us = float(np.linalg.norm(tr.stokes))
        cells = [f'{100 * (o.hs / t_.hs - 1):+.2f}', f'{(1 / o.tp - 1 / t_.tp) / res["df"]:+.2f}',
                 f'{angle_diff(o.peak_dir, t_.peak_dir):.1f}', f'{o.spread - t_.spread:+.1f}',
                 f'{100 * float(np.linalg.norm(o.stokes - t_.stokes)) / us:.1f}',
                 f'{d_error(o, tr) - d_error(t_, tr):+.3f}', f'{abs(o.gamma - t_.gamma):.3f}',
                 f'{100 * (t_.hs / tr.hs - 1):+.1f} / {angle_diff(t_.peak_dir, tr.peak_dir):.1f} / '
                 f'{t_.spread - tr.spread:+.1f} / {100 * float(np.linalg.norm(t_.stokes - tr.stokes)) / us:.1f}']
        print('| ' + ' | '.join([res['sc'].name] + cells) + ' |')
    print()


# ------------------------------------------------------------------ main

def version(dist):
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return '?'


def pick(names):
    by = {c.name: c for c in CASES}
    out = []
    for x in names:
        x = x.strip()
        if not x:
            continue
        if x.isdigit() and 1 <= int(x) <= len(CASES):
            out.append(int(x))
        elif x in by:
            out.append(CASES.index(by[x]) + 1)
        else:
            raise SystemExit(f'spectrum_accuracy: unknown case {x!r}; choose from: ' + ', '.join(by))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='3 cases, 600 s windows, a coarser sea (~2 min)')
    ap.add_argument('--cases', default=None, help='comma-separated case names or numbers (default all)')
    ap.add_argument('--window', type=float, default=None, help='window (s) of each estimate (1200; quick 600)')
    ap.add_argument('--spinup', type=float, default=300.0, help='seconds simulated before the window')
    ap.add_argument('--reps', type=int, default=5, help='timing repetitions (ours; DIWASP at most 3)')
    ap.add_argument('--jobs', type=int, default=min(2, os.cpu_count() or 1), help='processes for the simulations')
    args = ap.parse_args(argv)
    window = args.window or (600.0 if args.quick else 1200.0)
    nums = pick(args.cases.split(',')) if args.cases else (
        pick(QUICK_CASES) if args.quick else list(range(1, len(CASES) + 1)))
    dw = Diwasp()
    sys.stdout.reconfigure(line_buffering=True)
    wall0 = time.perf_counter()
    params = aa.our_params()
    decimation = node_decimation()
    th, tv, order, design = aa.motion_parameters(params)
    print(machine_line('Directional wave spectrum: ours vs DIWASP (EMEP, IMLM) on simulated AHRS motion'))
    sen = sensors()
    _, missing = accepted(estimate_spectrum, dict(tilt=1, motion_response=1, n_directions=1, window_s=1))
    dm = inspect.signature(estimate_spectrum).parameters.get('directional_method')
    print(f'# diwasp {version("diwasp")}, scipy {version("scipy")}; IMU {sen.imu_rate:g} Hz, magnetometer '
          f'{sen.mag_rate:g} Hz, MEMS errors of scenarios.Sensors; AHRS run_batch{params} (config/asv_down.yaml), '
          f'motion at 1/{decimation} of the IMU rate (publish_decimation); filter response divided out: '
          f'MotionFilter.response({th:g} s horizontal / {tv:g} s vertical, order {order}, {design})')
    print(f'# ours: estimate_spectrum defaults except the band, depth, n_directions={N_DIRECTIONS}, tilt, '
          f'motion_response; directional_method={dm.default if dm else "n/a (not a parameter yet)"}; '
          f'not accepted by the installed estimator: {", ".join(missing) or "none"}')
    print(f'# {len(nums)} cases; window {window:g} s after {args.spinup:g} s of spin-up; timing best of {args.reps} '
          f'(ours), {min(args.reps, 3)} (DIWASP); simulations in {args.jobs} processes, estimates and timings '
          'afterwards in this process alone')
    print(f'# targets: Hs {100 * TARGET_HS:g}%, Tp {TARGET_TP_BINS:g} bin, peak direction {TARGET_DIR:g} deg, '
          f'spread {TARGET_SPREAD:g} deg, Stokes {100 * TARGET_STOKES:g}% (unimodal); two systems within '
          f'{TARGET_BIMODAL:g} deg (bimodal); gamma {TARGET_GAMMA:g}; update < {TARGET_TIME_MS:g} ms')
    print()
    t0 = time.perf_counter()
    diwasp_check(dw, window)
    print(f'  DIWASP layout check done in {time.perf_counter() - t0:.0f} s', file=sys.stderr, flush=True)

    duration = args.spinup + window
    jobs = [(gridded(CASES[n - 1], window, args.quick), duration, window, n, params, decimation) for n in nums]
    data = {}
    t0 = time.perf_counter()
    if args.jobs > 1 and len(jobs) > 1:
        # largest, smallest, second largest, ...: the workers finish together and the two largest
        # seas (~7 GB each while their kinematics are computed) do not run at the same time
        size = sorted(range(len(jobs)), key=lambda i: -jobs[i][0].case.sea.n_frequencies
                      * jobs[i][0].case.sea.n_directions)
        order_ = [size[k // 2] if k % 2 == 0 else size[-1 - k // 2] for k in range(len(size))]
        with multiprocessing.get_context('fork').Pool(args.jobs) as pool:
            for out in pool.imap_unordered(simulate, [jobs[i] for i in order_]):
                data[out['name']] = out
                print(f'  simulated {out["name"]}: {out["n_components"]} components, {duration:g} s in '
                      f'{out["t_sim"]:.0f} s (+ AHRS {out["t_total"] - out["t_sim"]:.0f} s); '
                      f'{len(data)}/{len(jobs)} after {time.perf_counter() - t0:.0f} s', file=sys.stderr, flush=True)
    else:
        for j in jobs:
            out = simulate(j)
            data[out['name']] = out
            print(f'  simulated {out["name"]}: {out["n_components"]} components in {out["t_sim"]:.0f} s '
                  f'(+ AHRS {out["t_total"] - out["t_sim"]:.0f} s)', file=sys.stderr, flush=True)
    print(f'# simulations: {time.perf_counter() - t0:.0f} s; load average before the estimates '
          f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    print()
    results = []
    for (sc, *_), n in zip(jobs, nums):
        t1 = time.perf_counter()
        res = run_case(n, len(CASES), sc, data[sc.name], params, window, args.reps, dw)
        print_case(n, len(CASES), res, window)
        results.append(res)
        print(f'  case {n} {sc.name}: estimates in {time.perf_counter() - t1:.0f} s', file=sys.stderr, flush=True)
    summary(results)
    print(f'# total wall time {time.perf_counter() - wall0:.0f} s')


if __name__ == '__main__':
    main()
