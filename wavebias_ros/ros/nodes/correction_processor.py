"""The correction node's logic: ADCP pings in, attitude- and bias-corrected profiles out.

Per ping (``adcp/pings``, docs/interfaces.md):

1. read the organized cloud (beams x cells) and recover the head's geometry from the cell
   centres x, y, z (cached per frame and geometry);
2. screen the ping (`wavebias_ros.quality_control`, thresholds per ``qc_instrument``): drop
   beams of low correlation or amplitude, RDI's fish filter, spikes against the last
   ``outlier_window`` pings; optionally map bins to the nominal depths with the ping's tilt
   (``bin_mapping``), solve beam -> head frame (3-beam solutions when one beam of a 4-beam
   head is missing); then reject the cells within reach of the surface's (upward head: the
   depth from pressure or a ``platform_depth_m`` > 0) or the bottom's (downward head: the ping's
   ``bottom_range``, else ``water_depth_m`` minus the depth) side-lobe echo and the cells whose
   error velocity exceeds ``error_velocity_max_mps``. Each cell's ``flags`` (a bit mask, one bit
   per rule) says what was screened; rejected cells are invalid, so the averages leave them out;
3. rotate to ENU with the attitude interpolated at the ping's own stamp (``wavebias/attitude``)
   times the mounting rotation. A ping the attitude does not cover yet is held until newer
   attitude arrives or ``attitude_timeout_s`` passes; then the nearest attitude is used if
   it lies within ``attitude_max_offset_s`` (flagged), else the ping's profiles are
   published invalid (flagged). With GPS referencing a ping also waits (as long) for a GPS
   velocity at or after its stamp, to interpolate it;
4. predict the wave-induced bias of every cell from the latest ``wavebias/spectrum`` with
   `bias_correction.BiasPredictor` (attitude-corrected theory: the frame-rotation term is the
   residual per-ping attitude correction leaves), the platform depth (the ``pressure`` sample
   nearest the ping within ``pressure_max_age_s``; else the ``platform_depth_m`` parameter,
   flagged once pressure has been seen), heading (from the attitude), tilt response (``gamma``
   or the sea state's estimate), propulsion and ``vertical_path``, and subtract it;
5. optionally reference to the ground with ``gps/vel``: absolute = relative + GPS velocity -
   the platform's own Stokes drift (the predictor's ``platform_stokes``), reference = 1; with
   ``gps_motion`` the GPS velocity averaged over ``gps_lowpass_s`` plus the AHRS's wave velocity
   of the head at the ping (``wavebias/motion``) instead of the GPS sample.

Every ``average_s`` each head also gets ``wavebias/profile/averaged``: the window means and the
section-8 estimate (`profile_averaging`); the predicted bias carries a per-cell uncertainty
(`bias_correction.prediction_uncertainty`) and, beside it, the velocity uncertainty the AHRS's
attitude covariance implies (``wavebias/attitude`` ``orientation_covariance``, the sample
nearest the ping; `attitude_uncertainty.velocity_uncertainty` of the cell's velocity relative
to the platform); ``platform/velocity`` gives the propulsion while it is fresh.

The speed through the water is measured from the bias-corrected relative profiles
(`speed_through_water`, docs/correction.md), used for the prediction with
``propulsion_source: measured`` and published on ``wavebias/speed_through_water`` (with a ping's
outputs, every 10 s of pings); ``propulsion_check`` in diagnostics says when it disagrees with
``propulsion_mps``.

Every ping gives exactly one message on each profile output, with the ping's stamp and frame
``enu``, whatever is wrong with it (unreadable: zero cells; no usable velocities or
attitude: every cell invalid), and each ping with a problem is counted once as flagged.

Time is the header stamps (the "data clock": the newest stamp seen on any input) -- the
outcome depends only on the messages and their order, so ``wavebias process`` is
deterministic. The node's clock (``now_ns``) is only used to stop waiting for attitude
when the data clock stands still (``tick``), measured from the ping's arrival.

The per-ping science is the public, ROS-free `wavebias_ros.pipeline` (`attitude_correct`,
`subtract_bias`, `reference_to_ground`, `spectrum_error`), which `wavebias_ros.dataset`
runs on xarray Datasets too; this module adds the messages, the buffering and the timing.

The bias-corrected profile subtracts the predicted horizontal bias (u, v) -- the
``wavebias/profile/bias`` layout carries no vertical bias, and w is passed through.
"""
import bisect
import math
from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ...attitude_uncertainty import rotation_error_covariance, velocity_uncertainty
from ...adcp_processing import (BIN_MAPPINGS, COVERED, EMPTY, NOT_YET, AttitudeBuffer,
                               head_geometry_from_cells, rpy_to_matrix)
from ...beam_geometry import rotation_from_one_tilt
from ...bias_correction import BiasPredictor, PlatformState, prediction_uncertainty
from ...profile_averaging import ProfileAverage
from ...speed_through_water import SpeedThroughWater, propulsion_from_estimate
from ...directions import yaw_to_heading
from ...dispersion import GRAVITY
from ...motion_aiding import depth_from_pressure
from ...pipeline import attitude_correct, reference_to_ground, spectrum_error, subtract_bias
from ... import quality_control as qc
from ...platform import VERTICAL_PATHS, describe_tilt_law, describe_vertical_path, nominal_gamma, parse_tilt
from ..wire.messages import ns_to_stamp, stamp_to_ns
from ..wire.pointcloud import PointCloudError, make_cloud, read_cloud
from .processor import (Parameter, Processor, _is_number, boolean, finite_list, integer_range,
                        non_negative, number, one_of, positive, tilt_response)
from ..wire import topics

PINGS = topics.ADCP_PINGS
ATTITUDE = topics.ATTITUDE
SPECTRUM = topics.SPECTRUM
SEA_STATE = topics.SEA_STATE
PRESSURE = topics.PRESSURE
GPS_VEL = topics.GPS_VEL
PROPULSION = topics.PLATFORM_VELOCITY
MOTION = topics.MOTION
OUT_ATTITUDE = topics.PROFILE_ATTITUDE_CORRECTED
OUT_CORRECTED = topics.PROFILE_BIAS_CORRECTED
OUT_BIAS = topics.PROFILE_BIAS
OUT_AVERAGED = topics.PROFILE_AVERAGED
OUT_SPEED = topics.SPEED_THROUGH_WATER

SEA_STATE_STATUS = 'wavebias: sea state'
PROFILE_FIELDS = ('z', 'u', 'v', 'w', 'error')
BIAS_FIELDS = ('z', 'motion_u', 'motion_v', 'sweep_u', 'sweep_v', 'rotation_u', 'rotation_v',
               'total_u', 'total_v', 'uncertainty_u', 'uncertainty_v', 'attitude_uncertainty_u',
               'attitude_uncertainty_v')
AVERAGED_FIELDS = ('z', 'u_attitude', 'v_attitude', 'u_corrected', 'v_corrected', 'bias_u', 'bias_v',
                   'uncertainty_u', 'uncertainty_v', 'rotation_measured_u', 'rotation_measured_v',
                   'bias2_u', 'bias2_v', 'u_corrected2', 'v_corrected2', 'n')
_U8 = np.uint8
_F4 = np.float32


def _instrument_default_or_non_negative(v):
    return None if _is_number(v) and (v >= 0 or v == -1) else \
        "must be a number >= 0 (0: off) or -1 (qc_instrument's default)"


def _positive_or_zero_deep(v):
    return None if _is_number(v) and v >= 0 else 'must be a number >= 0 (0: deep water)'


@dataclass
class _Geometry:
    """A recovered head: geometry (head frame), the ADCPHead in the body frame, per-cell z offsets."""
    geom: object = None
    head: object = None          # beam_geometry.ADCPHead (body frame), or None
    exact: bool = False          # head describes the geometry exactly
    z_offset: Optional[np.ndarray] = None  # (nc,) vertical offset of the cells below/above the head (body frame)
    error: Optional[str] = None  # why the geometry is unusable
    head_error: Optional[str] = None  # why no ADCPHead (no bias prediction)
    outliers: Optional[qc.OutlierDetector] = None  # this head's spike test (its window of pings)


@dataclass
class _Entry:
    """A ping waiting for its turn (and, if parsed, for attitude)."""
    stamp_ns: int
    received_ns: Optional[int]
    n_cells: int = 0
    geometry: Optional[_Geometry] = None
    velocity: Optional[np.ndarray] = None
    correlation: Optional[np.ndarray] = None
    amplitude: Optional[np.ndarray] = None
    bottom_range: Optional[float] = None  # vertical range to the bottom (m), the nearest beam's
    failure: Optional[str] = None   # set: publish invalid profiles for this reason
    z_offset: Optional[np.ndarray] = None


class CorrectionProcessor(Processor):
    NAME = 'correction_node'
    TICK_PERIOD = 0.1
    INPUTS = {
        PINGS: 'sensor_msgs/msg/PointCloud2',
        ATTITUDE: 'sensor_msgs/msg/Imu',
        SPECTRUM: 'sensor_msgs/msg/PointCloud2',
        SEA_STATE: 'diagnostic_msgs/msg/DiagnosticArray',
        PRESSURE: 'sensor_msgs/msg/FluidPressure',
        GPS_VEL: 'geometry_msgs/msg/TwistWithCovarianceStamped',
        PROPULSION: 'geometry_msgs/msg/TwistStamped',
        MOTION: 'nav_msgs/msg/Odometry',
    }
    OUTPUTS = {
        OUT_ATTITUDE: 'sensor_msgs/msg/PointCloud2',
        OUT_CORRECTED: 'sensor_msgs/msg/PointCloud2',
        OUT_BIAS: 'sensor_msgs/msg/PointCloud2',
        OUT_AVERAGED: 'sensor_msgs/msg/PointCloud2',
        OUT_SPEED: 'geometry_msgs/msg/TwistWithCovarianceStamped',
    }
    PARAMETERS = {
        'attitude_timeout_s': Parameter(
            0.5, 'longest time (s, by header stamps) a ping waits for attitude that covers its stamp',
            positive),
        'attitude_max_offset_s': Parameter(
            0.25, 'when attitude does not cover a ping in time, the nearest attitude sample is used if '
                  'it lies within this many seconds of the ping (flagged); otherwise the ping is invalid',
            non_negative),
        'attitude_max_gap_s': Parameter(
            0.5, 'widest interval (s) between two attitude samples that is interpolated across', positive),
        'attitude_extrapolation_s': Parameter(
            0.05, 'a ping up to this long (s) after the newest attitude sample is processed at once with the '
                  'attitude continued along its last interval, instead of waiting for the next sample '
                  '(0: always wait); wave motion changes little in 50 ms', non_negative),
        'platform_depth_m': Parameter(
            0.0, 'depth of the ADCP head (m, positive down) when no pressure message is recent', non_negative),
        'pressure_max_age_s': Parameter(
            10.0, 'a pressure message is used for pings within this many seconds of it', positive),
        'atmospheric_pressure': Parameter(101325.0, 'atmospheric pressure (Pa) for depth from pressure', positive),
        'water_density': Parameter(1025.0, 'water density (kg/m^3) for depth from pressure', positive),
        'water_depth_m': Parameter(
            0.0, 'water depth (m) for the bias prediction; 0 for deep water', _positive_or_zero_deep),
        'propulsion_mps': Parameter(
            0.0, 'the platform\'s through-the-water speed along its heading (m/s) for the bias prediction; '
                 "'platform/velocity' overrides it while it is fresh", number),
        'propulsion_source': Parameter(
            'measured', "'measured': the speed through the water from the ADCP's own reference layer (the "
                        "bias-corrected relative velocity of the first speed_reference_cells cells, averaged over "
                        "speed_window_s and extrapolated to the platform; published on "
                        "'wavebias/speed_through_water'), propulsion_mps until it has one; 'configured': "
                        "propulsion_mps always", one_of('measured', 'configured')),
        'speed_window_s': Parameter(300.0, 'averaging window (s, by ping stamps) of the measured speed through '
                                    'the water', positive),
        'speed_reference_cells': Parameter(4, 'valid cells nearest the platform of each ping in the reference '
                                           'layer of the measured speed', integer_range(1, 50)),
        'propulsion_tolerance_mps': Parameter(
            0.2, "a measured speed through the water further than this from propulsion_mps is flagged "
                 "('propulsion_check' in diagnostics)", positive),
        'propulsion_max_age_s': Parameter(
            10.0, "a 'platform/velocity' sample is used for pings within this many seconds of it, else "
                  'propulsion_mps', positive),
        'gamma': Parameter(
            'hydrostatic', "tilt response: 'hydrostatic', 'inertial', 'none' or a number gamma (relative to "
                           "the wave slope at the platform, e.g. '-0.5' or '0.5+0.2j')", tilt_response),
        'vertical_path': Parameter(
            'material', "the surface through its depth the platform follows, for the bias prediction: "
                        "'material' (the material surface: a drifting float, or a propelled platform as in the "
                        "paper) or 'isobar' (a vehicle holding its depth on a pressure sensor, a float ballasted "
                        "to an isobar); they differ in finite water depth only (~10 % of the motion bias at 10 m "
                        "in 30 m of water under 9 s waves)", one_of(*VERTICAL_PATHS)),
        'spectrum_tail': Parameter(
            True, "extend the spectrum above its last valid frequency, up to its highest one (the spectrum "
                  "node's f_max), with an f^-5 tail (spectra.extend_tail): a platform below the surface "
                  "measures the waves only down to where their heave reaches it, the cells near the surface "
                  "feel the shorter ones too", boolean),
        'use_estimated_gamma': Parameter(
            True, "use the gamma the spectrum node estimated ('wavebias/sea_state' with gamma_source "
                  "'estimated') when there is one; else the configured gamma", boolean),
        'mounting_rpy_deg': Parameter(
            [0.0, 0.0, 0.0], 'mounting rotation base_link <- head frame, roll pitch yaw (deg, REP-103)',
            finite_list(3)),
        'bin_mapping': Parameter(
            'none', "map each beam's cells to the nominal depths with the ping's tilt: "
                    "'none', 'nearest' (RDI) or 'linear' (Ott 2002)", one_of(*BIN_MAPPINGS)),
        'qc_instrument': Parameter(
            'generic', "the instrument whose screening defaults apply (quality_control.INSTRUMENT_DEFAULTS): "
                       "'rdi', 'nortek', 'generic' (RDI's correlation and fish thresholds, no amplitude test) or "
                       "'none' (only the side lobes); the thresholds below at -1 take its values",
            one_of(*qc.INSTRUMENT_DEFAULTS)),
        'correlation_threshold': Parameter(
            -1.0, "beams whose 'correlation' is below this are invalid (units of the field: 0..1 from the "
                  "drivers, RDI counts / 255, Nortek % / 100); -1: qc_instrument's (64/255 rdi and generic, 0.5 "
                  "nortek); 0 disables the check", _instrument_default_or_non_negative),
        'amplitude_threshold_db': Parameter(
            -1.0, "beams whose 'amplitude' (dB) is below this are invalid; -1: qc_instrument's (22 rdi, 26 "
                  "nortek, off generic); 0 disables the check", _instrument_default_or_non_negative),
        'error_velocity_max_mps': Parameter(
            -1.0, 'cells whose |error velocity| (m/s, 4- and 5-beam heads) exceeds this are rejected; -1: '
                  "qc_instrument's (1.0: in waves a ping's error velocity is mostly the waves' inhomogeneity across the beams); 0 disables the check", _instrument_default_or_non_negative),
        'fish_threshold_db': Parameter(
            -1.0, "RDI's false-target (fish) filter: where a cell's beam amplitudes spread more than this (dB) "
                  "the strongest beam is dropped; -1: qc_instrument's (22.5 = 50 counts, RDI's WA default, rdi "
                  "and generic; off nortek); 0 disables it", _instrument_default_or_non_negative),
        'outlier_k': Parameter(
            -1.0, 'a beam velocity further than this many robust standard deviations (1.4826 MAD) from the '
                  "median of the head's last outlier_window pings is dropped; -1: qc_instrument's (6); 0 "
                  'disables the test', _instrument_default_or_non_negative),
        'outlier_window': Parameter(
            121, 'pings of the running median / MAD of the outlier test (the deviation of each cell from the neighbours along its beam, whose median and MAD over this many pings set the threshold)', integer_range(3, 10000)),
        'side_lobe_margin_cells': Parameter(
            1.0, 'cells beyond D cos(beam angle) - this many cells are side-lobe contaminated (D: the distance '
                 'to the surface, upward heads, or the bottom, downward heads; 1: RDI, Nortek, dolfyn; 1.5: '
                 'Lentz et al. 2022)', non_negative),
        'reference': Parameter(
            'relative', "'relative' (to the platform), 'gps' (absolute: + gps/vel - the platform's own "
                        "Stokes drift) or 'gps_motion' (absolute with gps/vel averaged over gps_lowpass_s plus "
                        "the AHRS's wave velocity of the head, wavebias/motion, at the ping)",
            one_of('relative', 'gps', 'gps_motion')),
        'gps_lowpass_s': Parameter(
            30.0, "with reference 'gps_motion': the GPS velocities within half of this of the ping are averaged "
                  '(several wave periods: the average keeps the drift, the AHRS gives the waves)', positive),
        'gps_max_age_s': Parameter(
            1.0, 'a GPS velocity is used for pings within this many seconds of it', positive),
        'n_directions': Parameter(
            36, 'directions of the spectrum rebuilt from the moments for the bias prediction',
            integer_range(8, 180)),
        'max_pending_pings': Parameter(
            50, 'most pings held waiting for attitude; older ones are released first', integer_range(1, 100000)),
        'average_s': Parameter(
            300.0, "ensemble-average window (s, by ping stamps, aligned to multiples of it) of "
                   "'wavebias/profile/averaged'; 0: no averages", non_negative),
        'rotation_lowpass_s': Parameter(
            60.0, 'time constant (s) of the slow tilt that the section-8 estimate takes as "no attitude '
                  'correction" (much longer than the wave periods)', positive),
        'asynchronous': Parameter(
            True, 'compute new bias predictions in a worker thread (live); the ping that asks for one '
                  'uses the previous prediction for its head meanwhile. false: inline, deterministic '
                  '(wavebias process sets it)', boolean),
    }

    # ------------------------------------------------------------------ setup

    def configure(self):
        p = self.params
        self._gamma_param = parse_tilt(p['gamma'])
        self._gamma_estimated = None
        if self.log is not None:
            self.log.info('tilt law: ' + describe_tilt_law(self._gamma_param)
                          + (' (until the spectrum node estimates gamma)' if p['use_estimated_gamma'] else ''))
            self.log.info('vertical path: ' + describe_vertical_path(p['vertical_path']))
        self._mount = rpy_to_matrix(*np.deg2rad(np.asarray(p['mounting_rpy_deg'], float)))
        self._attitude = AttitudeBuffer(keep_s=max(30.0, 4 * p['attitude_timeout_s']),
                                        max_gap_s=p['attitude_max_gap_s'],
                                        max_extrapolation_s=p['attitude_extrapolation_s'])
        self._predictor = BiasPredictor(n_directions=p['n_directions'])
        self._pool = None
        if p['asynchronous']:
            from concurrent.futures import ThreadPoolExecutor
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='wavebias-bias')
        self._spectrum_stamp_ns = None
        self._pressure = []                 # sorted (stamp_ns, depth)
        self._gps = []                      # sorted (stamp_ns, east, north)
        self._propulsion = []               # sorted (stamp_ns, through-the-water speed along x, m/s)
        self._speed = SpeedThroughWater(window_s=p['speed_window_s'], n_cells=p['speed_reference_cells'])
        self._speed_estimate = None         # the latest SpeedThroughWater.estimate()
        self._speed_published_ns = None
        self._propulsion_used = 'parameter'
        self._wave_velocity = []            # sorted (stamp_ns, east, north): the AHRS's head wave velocity
        self._attitude_cov = []             # sorted (stamp_ns, orientation_covariance (9,), quaternion x y z w)
        self._attitude_cov_keep_ns = int(max(30.0, 4 * p['attitude_timeout_s']) * 1e9)
        self._pending = deque()
        self._geometries = {}
        self._clock_ns = None               # newest header stamp seen on any input
        self._timeout_ns = int(p['attitude_timeout_s'] * 1e9)
        self._depth_source = 'parameter'
        self._spectrum_error = None          # (relative Stokes-weighted std, direction std rad)
        self._gamma_std = None
        self._averages = {}                  # id(geometry) -> ProfileAverage
        self._slow_tilt = None               # [tilt east, tilt north, stamp ns] (low-passed)
        self.ping_counts = {'pings': 0, 'no_attitude': 0, 'nearest_attitude': 0, 'no_spectrum': 0,
                            'malformed': 0}
        self._qc = qc.thresholds_from_parameters(
            p['qc_instrument'], side_lobe_margin_cells=p['side_lobe_margin_cells'],
            outlier_window=p['outlier_window'], **{name: p[name] for name in qc.THRESHOLD_PARAMETERS})
        # cells screened, cells each rule flagged, cells the screening made invalid
        self.qc_counts = qc.new_counts()

    # ------------------------------------------------------------------ entry points

    def handle(self, topic, msg, now_ns):
        try:
            if topic == PINGS:
                self._on_ping(msg, now_ns)
            elif topic == ATTITUDE:
                self._on_attitude(msg)
            elif topic == SPECTRUM:
                self._on_spectrum(msg)
            elif topic == SEA_STATE:
                self._on_sea_state(msg)
            elif topic == PRESSURE:
                self._on_pressure(msg)
            elif topic == GPS_VEL:
                self._on_gps(msg)
            elif topic == PROPULSION:
                self._on_propulsion(msg)
            elif topic == MOTION:
                self._on_motion(msg)
            else:
                self.warn(f'unexpected topic {topic!r}')
                return []
        except Exception as exc:  # bad input must never escape
            self.counts['dropped'] += 1
            self.warn(f'{topic}: message dropped: {type(exc).__name__}: {exc}')
        return self._release(now_ns)

    def tick(self, now_ns):
        return self._release(now_ns)

    def busy(self):
        """A bias prediction being computed in the worker thread."""
        return self._predictor.computing()

    def flush(self):
        """Release every held ping now, then the open averaging windows (end of an offline run)."""
        out = self._release(None, force=True)
        for key in list(self._averages):
            out.extend(self._close_average(key))
        return out

    def extra_status(self):
        g = self._tilt()
        return {'pending_pings': len(self._pending), 'spectrum_id': self._predictor.spectrum_id,
                'spectrum_stamp_ns': self._spectrum_stamp_ns,
                'bias_predictions': self._predictor.n_predictions, 'gamma': str(g),
                'depth_source': self._depth_source,
                'propulsion_source': self._propulsion_used,
                'speed_through_water_mps': ('nan' if self._speed_estimate is None
                                            else f"{self._speed_estimate['speed']:.3f}"),
                'speed_through_water_std_mps': ('nan' if self._speed_estimate is None
                                                else f"{self._speed_estimate['std']:.3f}"),
                'propulsion_configured_mps': f"{float(self.params['propulsion_mps']):g}",
                'propulsion_check': self.propulsion_check(),
                **{('pings' if k == 'pings' else f'pings_{k}'): v for k, v in self.ping_counts.items()},
                'qc_instrument': self.params['qc_instrument'],
                **{f'qc_{k}': v for k, v in self.qc_counts.items()}}

    # ------------------------------------------------------------------ inputs

    def _advance(self, stamp_ns):
        if self._clock_ns is None or stamp_ns > self._clock_ns:
            self._clock_ns = stamp_ns

    @staticmethod
    def _keep(samples, sample, keep_ns=120 * 10**9):
        """Insert ``sample`` (stamp first) in order; forget samples older than ``keep_ns`` before the newest."""
        bisect.insort(samples, sample)
        cut = bisect.bisect_left(samples, (samples[-1][0] - keep_ns,))
        if cut:
            del samples[:cut]

    def _on_attitude(self, msg):
        t = stamp_to_ns(msg.header.stamp)
        if msg.orientation_covariance[0] == -1.0:
            self.warn(f'{ATTITUDE}: message without orientation (covariance[0] = -1) ignored')
            return
        q = (msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w)
        self._attitude.add(t, q)  # raises on a zero / NaN quaternion -> dropped
        self._advance(t)
        c = tuple(float(x) for x in msg.orientation_covariance)
        if any(c) and all(math.isfinite(x) for x in c):  # all 0: unknown
            self._keep(self._attitude_cov, (t, c, q), self._attitude_cov_keep_ns)

    def _on_pressure(self, msg):
        t = stamp_to_ns(msg.header.stamp)
        p = float(msg.fluid_pressure)
        if not np.isfinite(p):
            raise ValueError('fluid_pressure is not finite')
        depth = float(depth_from_pressure(p, self.params['atmospheric_pressure'], self.params['water_density'],
                                          GRAVITY))
        self._keep(self._pressure, (t, depth))
        self._advance(t)

    def _on_gps(self, msg):
        t = stamp_to_ns(msg.header.stamp)
        lin = msg.twist.twist.linear
        if not (np.isfinite(lin.x) and np.isfinite(lin.y)):
            raise ValueError('GPS velocity is not finite')
        self._keep(self._gps, (t, float(lin.x), float(lin.y)))
        self._advance(t)

    def _on_propulsion(self, msg):
        """The through-the-water velocity in the body frame (base_link: x forward, m/s), e.g. a
        DVL's water track or the vehicle's speed log; its x component is the propulsion."""
        t = stamp_to_ns(msg.header.stamp)
        u = float(msg.twist.linear.x)
        if not math.isfinite(u):
            raise ValueError('platform velocity is not finite')
        self._keep(self._propulsion, (t, u))
        self._advance(t)

    def _on_motion(self, msg):
        if self.params['reference'] != 'gps_motion':
            return
        t = stamp_to_ns(msg.header.stamp)
        lin = msg.twist.twist.linear
        if not (math.isfinite(lin.x) and math.isfinite(lin.y)):
            raise ValueError('wave velocity is not finite')
        self._keep(self._wave_velocity, (t, float(lin.x), float(lin.y)))

    def _gps_lowpassed(self, stamp_ns):
        """The mean of the GPS velocities within ``gps_lowpass_s`` / 2 of the ping that have
        arrived (live: mostly the past half; offline: centred), or None."""
        half = int(0.5 * self.params['gps_lowpass_s'] * 1e9)
        i = bisect.bisect_left(self._gps, (stamp_ns - half,))
        j = bisect.bisect_right(self._gps, (stamp_ns + half, math.inf))
        if j - i < 2:
            return None
        arr = np.array([g[1:] for g in self._gps[i:j]])
        return arr.mean(axis=0)

    def _wave_velocity_at(self, stamp_ns):
        samples = self._wave_velocity
        i = bisect.bisect_left(samples, (stamp_ns,))
        if not 0 < i < len(samples):
            return None
        (t0, e0, n0), (t1, e1, n1) = samples[i - 1], samples[i]
        if t1 - t0 > 1e9:  # a gap in the motion: no interpolation across it
            return None
        f = (stamp_ns - t0) / (t1 - t0) if t1 > t0 else 0.0
        return np.array([e0 + f * (e1 - e0), n0 + f * (n1 - n0)])

    def _platform_velocity(self, stamp_ns, reasons):
        """The head's velocity over ground at the ping for referencing, or None (said in reasons)."""
        if self.params['reference'] == 'gps':
            gv = self._gps_at(stamp_ns)
            if gv is None:
                reasons.append('no GPS velocity near the ping: profiles stay relative')
            return gv
        low = self._gps_lowpassed(stamp_ns)
        wave = self._wave_velocity_at(stamp_ns)
        if low is None or wave is None:
            reasons.append('no GPS velocity over gps_lowpass_s or no wave velocity (wavebias/motion) at the '
                           'ping: profiles stay relative')
            return None
        return low + wave

    def _propulsion_at(self, stamp_ns):
        """platform/velocity while fresh, else the measured speed through the water
        (``propulsion_source: measured``, once it has one), else ``propulsion_mps``."""
        best = self._nearest(self._propulsion, stamp_ns)
        if best is not None and abs(best[0] - stamp_ns) <= self.params['propulsion_max_age_s'] * 1e9:
            self._propulsion_used = PROPULSION
            return best[1]
        if self.params['propulsion_source'] == 'measured' and self._speed_estimate is not None:
            self._propulsion_used = 'measured'
            return propulsion_from_estimate(self._speed_estimate)
        self._propulsion_used = 'parameter'
        return float(self.params['propulsion_mps'])

    def _measure_speed(self, entry, r, R_att):
        """Add the ping's bias-corrected (where predicted, else attitude-corrected) relative
        profile to the speed-through-the-water estimate; its message every 10 s of pings."""
        if r['z'].size == 0 or R_att is None:
            return []
        att, corr = r.get('relative', (r['att'], r['corr']))  # relative to the platform
        v = np.where(r['corr_valid'][:, None], corr, att)
        forward = np.array([R_att[0, 0], R_att[1, 0]])
        z0 = -self._depth(entry.stamp_ns)
        if not self._speed.add(entry.stamp_ns * 1e-9, r['z'], v, r['att_valid'], forward, z0):
            return []
        est = self._speed.estimate()
        if est is None:
            return []
        self._speed_estimate = est
        configured = float(self.params['propulsion_mps'])
        if abs(est['speed'] - configured) > self.params['propulsion_tolerance_mps']:
            self.warn(f'propulsion_mps ({configured:g} m/s) disagrees with the measured speed through the water '
                      f"({est['speed']:.2f} +- {est['std']:.2f} m/s)")
        if self._speed_published_ns is not None and entry.stamp_ns - self._speed_published_ns < 10 * 10**9:
            return []
        self._speed_published_ns = entry.stamp_ns
        from geometry_msgs.msg import TwistWithCovarianceStamped
        from std_msgs.msg import Header
        msg = TwistWithCovarianceStamped(header=Header(stamp=ns_to_stamp(entry.stamp_ns), frame_id='base_link'))
        msg.twist.twist.linear.x = est['speed']
        msg.twist.twist.linear.y = est['across']
        cov = [0.0] * 36
        var = est['std'] ** 2 if math.isfinite(est['std']) else -1.0
        cov[0] = cov[7] = var
        msg.twist.covariance = cov
        return [(OUT_SPEED, msg)]

    def health(self):
        """The processor's level, WARN too while the measured speed disagrees with propulsion_mps."""
        from diagnostic_msgs.msg import DiagnosticStatus
        level, message = super().health()
        if level == DiagnosticStatus.OK and self.propulsion_check() == 'disagrees':
            return DiagnosticStatus.WARN, 'propulsion_mps disagrees with the measured speed through the water'
        return level, message

    def propulsion_check(self):
        """'ok', 'disagrees' (measured and configured further apart than the tolerance) or
        'not measured yet'."""
        if self._speed_estimate is None:
            return 'not measured yet'
        d = abs(self._speed_estimate['speed'] - float(self.params['propulsion_mps']))
        return 'disagrees' if d > self.params['propulsion_tolerance_mps'] else 'ok'

    def _on_spectrum(self, msg):
        data = read_cloud(msg, required=('frequency', 'energy', 'a1', 'b1'))
        cols = {k: data[k].ravel() for k in ('frequency', 'energy', 'a1', 'b1')}
        for k in ('a2', 'b2'):
            cols[k] = data[k].ravel() if k in data else None
        if cols['frequency'].size == 0:
            raise ValueError('the spectrum has no frequencies')
        self._spectrum_error = None
        if all(k in data for k in ('energy_std', 'a1_std', 'b1_std')):
            self._spectrum_error = spectrum_error(cols['frequency'], cols['energy'], cols['a1'], cols['b1'],
                                                  data['energy_std'].ravel(), data['a1_std'].ravel(),
                                                  data['b1_std'].ravel())
        top = np.nanmax(cols['frequency']) if np.isfinite(cols['frequency']).any() else None
        self._predictor.set_spectrum(cols['frequency'], cols['energy'], cols['a1'], cols['b1'],
                                     cols['a2'], cols['b2'],
                                     tail_to_hz=top if self.params['spectrum_tail'] else None)
        self._spectrum_stamp_ns = stamp_to_ns(msg.header.stamp)

    def _on_sea_state(self, msg):
        for st in msg.status:
            if st.name != SEA_STATE_STATUS:
                continue
            kv = {v.key: v.value for v in st.values}
            if 'gamma' not in kv:
                continue
            if kv.get('gamma_source', 'estimated') != 'estimated':
                self._gamma_estimated = None  # the spectrum node fell back to its configured gamma
                self._gamma_std = None
                continue
            try:
                self._gamma_std = float(kv['gamma_std']) if 'gamma_std' in kv else None
            except ValueError:
                self._gamma_std = None
            try:
                self._gamma_estimated = parse_tilt(kv['gamma'])
            except (ValueError, TypeError):
                self._gamma_estimated = None
                self.warn(f"{SEA_STATE}: unusable gamma {kv['gamma']!r} ignored")

    def _tilt(self):
        if self.params['use_estimated_gamma'] and self._gamma_estimated is not None:
            return self._gamma_estimated
        return self._gamma_param

    # ------------------------------------------------------------------ pings

    def _on_ping(self, msg, now_ns):
        self.ping_counts['pings'] += 1
        try:
            t = stamp_to_ns(msg.header.stamp)
        except Exception:  # noqa: BLE001 - a header we cannot read
            t = self._clock_ns or 0
        entry = _Entry(stamp_ns=t, received_ns=now_ns)
        try:
            self._parse_ping(msg, entry)
        except Exception as exc:  # noqa: BLE001 - anything unexpected: still one output per ping
            entry.failure = entry.failure or f'unreadable ping ({type(exc).__name__}: {exc})'
        self._advance(t)
        self._pending.append(entry)

    def _parse_ping(self, msg, entry):
        try:
            data = read_cloud(msg, required=('x', 'y', 'z'))
        except PointCloudError as exc:
            entry.failure = f'unreadable ping: {exc}'
            return
        x, y, z = data['x'], data['y'], data['z']
        if x.ndim != 2 or x.size == 0:
            entry.failure = 'ping has no cells'
            return
        entry.n_cells = x.shape[1]
        geo = self._geometry(msg.header.frame_id, x, y, z)
        entry.geometry = geo
        entry.z_offset = geo.z_offset
        if geo.error is not None:
            entry.failure = f'unusable geometry: {geo.error}'
            return
        if 'velocity' not in data:
            entry.failure = "ping has no 'velocity' field"
            return
        vel = np.asarray(data['velocity'], float)
        if vel.shape != x.shape:
            entry.failure = f"'velocity' has shape {vel.shape}, cells {x.shape}"
            return
        entry.velocity = vel
        if 'correlation' in data and data['correlation'].shape == x.shape:
            entry.correlation = np.asarray(data['correlation'], float)
        if 'amplitude' in data and data['amplitude'].shape == x.shape:
            entry.amplitude = np.asarray(data['amplitude'], float)
        if 'bottom_range' in data and data['bottom_range'].shape == x.shape:
            br = np.asarray(data['bottom_range'], float)
            br = br[np.isfinite(br) & (br > 0)]
            entry.bottom_range = float(br.min()) if br.size else None

    def _geometry(self, frame_id, x, y, z):
        key = (frame_id, x.shape, x.dtype.str, x.tobytes(), y.tobytes(), z.tobytes())
        geo = self._geometries.get(key)
        if geo is not None:
            return geo
        p = np.stack([x, y, z], axis=-1).astype(float) @ self._mount.T  # body frame
        with np.errstate(invalid='ignore'):
            zoff = np.nanmean(p[..., 2], axis=0) if np.isfinite(p[..., 2]).any() else np.full(x.shape[1], np.nan)
        geo = _Geometry(z_offset=zoff, outliers=qc.head_outlier_detector(self._qc))
        try:
            geo.geom = head_geometry_from_cells(x, y, z)
            try:
                geo.head, geo.exact = geo.geom.adcp_head(rotation=self._mount)
            except ValueError as exc:
                geo.head_error = str(exc)
        except ValueError as exc:
            geo.error = str(exc)
        if len(self._geometries) >= 32:
            self._geometries.pop(next(iter(self._geometries)))
        self._geometries[key] = geo
        return geo

    def _waiting_for_gps(self, entry):
        """GPS referencing interpolates: wait for a GPS velocity at or after the ping too (with
        'gps_motion', for the end of its averaging window and for the wave velocity)."""
        ref = self.params['reference']
        if ref == 'gps':
            return not self._gps or self._gps[-1][0] < entry.stamp_ns
        if ref == 'gps_motion':
            return (not self._gps or self._gps[-1][0] < entry.stamp_ns or not self._wave_velocity
                    or self._wave_velocity[-1][0] < entry.stamp_ns)
        return False

    def _timed_out(self, entry, now_ns):
        if self._clock_ns is not None and self._clock_ns - entry.stamp_ns > self._timeout_ns:
            return True
        return (now_ns is not None and entry.received_ns is not None
                and now_ns - entry.received_ns > self._timeout_ns)

    def _release(self, now_ns, force=False):
        out = []
        while self._pending:
            entry = self._pending[0]
            overflow = len(self._pending) > self.params['max_pending_pings']
            if entry.failure is None:
                att = self._attitude.lookup(entry.stamp_ns)
                waiting = att.status in (NOT_YET, EMPTY) or self._waiting_for_gps(entry)
                if waiting and not (force or overflow or self._timed_out(entry, now_ns)):
                    break
            else:
                att = None
            self._pending.popleft()
            out.extend(self._emit(entry, att))
        return out

    # ------------------------------------------------------------------ processing

    def _emit(self, entry, att):
        """The three output messages of one ping; never raises."""
        reasons = []
        try:
            result = self._process(entry, att, reasons)
        except Exception as exc:  # noqa: BLE001
            reasons.append(f'ping processing failed ({type(exc).__name__}: {exc})')
            result = self._invalid(entry)
        if reasons:
            self.flag(f'{PINGS}: ' + '; '.join(reasons))
        out = self._messages(entry.stamp_ns, result)
        try:
            out.extend(self._measure_speed(entry, result, result.get('R_att')))
        except Exception as exc:  # noqa: BLE001 - the per-ping outputs are out already
            self.warn(f'speed through the water failed: {type(exc).__name__}: {exc}')
        try:
            out.extend(self._average(entry, result))
        except Exception as exc:  # noqa: BLE001 - the per-ping outputs are out already
            self.warn(f'averaging failed: {type(exc).__name__}: {exc}')
        return out

    @staticmethod
    def _nearest(samples, stamp_ns):
        i = bisect.bisect_left(samples, (stamp_ns,))
        cands = [samples[j] for j in (i - 1, i) if 0 <= j < len(samples)]
        return min(cands, key=lambda s: abs(s[0] - stamp_ns)) if cands else None

    def _depth(self, stamp_ns):
        max_age = int(self.params['pressure_max_age_s'] * 1e9)
        best = self._nearest(self._pressure, stamp_ns)
        if best is not None and abs(best[0] - stamp_ns) <= max_age:
            self._depth_source = 'pressure'
            return max(0.0, float(best[1]))
        self._depth_source = 'parameter (pressure stale)' if self._pressure else 'parameter'
        return float(self.params['platform_depth_m'])

    def _gps_at(self, stamp_ns):
        samples = self._gps
        if not samples:
            return None
        i = bisect.bisect_left(samples, (stamp_ns,))
        max_gap = int(self.params['gps_max_age_s'] * 1e9)
        if 0 < i < len(samples):
            (t0, e0, n0), (t1, e1, n1) = samples[i - 1], samples[i]
            if t1 - t0 <= 2 * max_gap:
                f = (stamp_ns - t0) / (t1 - t0) if t1 > t0 else 0.0
                return np.array([e0 + f * (e1 - e0), n0 + f * (n1 - n0)])
        t, e, n = self._nearest(samples, stamp_ns)
        if abs(t - stamp_ns) <= max_gap:
            return np.array([e, n])
        return None

    def _invalid(self, entry):
        nc = entry.n_cells if entry.z_offset is not None else 0
        z = np.full(nc, np.nan)
        if nc:
            z = -self._depth(entry.stamp_ns) + entry.z_offset
        nan3 = np.full((nc, 3), np.nan)
        return dict(z=z, att=nan3, err=np.full(nc, np.nan), att_valid=np.zeros(nc, bool), flags=np.zeros(nc, _U8),
                    corr=nan3.copy(), corr_valid=np.zeros(nc, bool), bias=None,
                    bias_valid=np.zeros(nc, bool), reference=0, uncertainty=None, v_head=None, dR=None,
                    attitude_uncertainty=None)

    def _process(self, entry, att, reasons):
        if entry.failure is not None:
            self.ping_counts['malformed'] += 1
            reasons.append(entry.failure)
            return self._invalid(entry)
        geo = entry.geometry
        g = geo.geom
        # attitude at the ping
        if att.status == COVERED:
            R_att = att.rotation
        elif att.rotation is not None and abs(att.offset_s) <= self.params['attitude_max_offset_s']:
            R_att = att.rotation
            self.ping_counts['nearest_attitude'] += 1
            reasons.append(f'attitude does not cover the ping ({att.status}): the nearest sample, within '
                           'attitude_max_offset_s, used')
        else:
            self.ping_counts['no_attitude'] += 1
            reasons.append('no attitude at all: profiles invalid' if att.rotation is None else
                           f'no attitude within attitude_max_offset_s of the ping ({att.status}): '
                           'profiles invalid')
            return self._invalid(entry)
        R_head = R_att @ self._mount

        beams, flags, _ = qc.beam_flags(entry.velocity, self._qc, entry.correlation, entry.amplitude,
                                        geo.outliers if self._qc.outlier_k > 0 else None, g.slanted)
        v, v_head, err, att_valid = attitude_correct(
            beams, g.beam_vectors, R_head, ranges=g.ranges, bin_mapping=self.params['bin_mapping'])
        depth = self._depth(entry.stamp_ns)
        if self._depth_source != 'pressure' and self._pressure:
            reasons.append('no pressure within pressure_max_age_s of the ping: depth from platform_depth_m')
        z = -depth + geo.z_offset
        self._screen_cells(entry, geo, R_head, depth, err, flags, v, v_head, att_valid)
        att_unc = self._attitude_uncertainty(entry.stamp_ns, v, att_valid)
        if not att_valid.any():
            reasons.append('no valid cell in the ping')

        # bias prediction
        bias = None
        nc = z.size
        if geo.head is None:
            reasons.append(f'no bias prediction for this head ({geo.head_error})')
        elif self._predictor.spectrum is None:
            self.ping_counts['no_spectrum'] += 1
            reasons.append('no spectrum yet: bias not predicted')
        else:
            if not geo.exact:
                reasons.append('head is not a symmetric Janus head in the body frame: bias of the '
                               'nearest symmetric head')
            heading = float(yaw_to_heading(np.arctan2(R_att[1, 0], R_att[0, 0])))
            state = PlatformState(depth=depth, tilt=self._tilt(), propulsion=self._propulsion_at(entry.stamp_ns),
                                  heading=heading,
                                  water_depth=self.params['water_depth_m'] or None,
                                  vertical_path=self.params['vertical_path'])
            try:
                if self._pool is None:
                    bias = self._predictor.predict(geo.head, state)
                else:
                    bias, fresh = self._predictor.predict_nowait(geo.head, state, self._pool)
                    if not fresh and bias is None:
                        reasons.append('bias prediction being computed: not yet available')
                if bias is None and not reasons:
                    reasons.append('the spectrum has no energy: bias not predicted')
            except ValueError as exc:
                reasons.append(f'bias prediction failed: {exc}')
        bias_valid = np.zeros(nc, bool)
        corr = v.copy()
        uncertainty = None
        if bias is not None:
            corr, bias_valid = subtract_bias(v, bias.total, z)
            uncertainty = prediction_uncertainty(bias, self._spectrum_error, self._gamma_std, self._tilt())
        corr_valid = att_valid & bias_valid
        dR = self._rotation_difference(entry.stamp_ns, R_att) if self.params['average_s'] > 0 else None

        reference = 0
        relative = (v, corr)
        if self.params['reference'] != 'relative':
            gv = self._platform_velocity(entry.stamp_ns, reasons)
            if gv is not None:
                reference = 1
                stokes = None
                if bias is not None:
                    stokes = bias.platform_stokes[:2]
                else:
                    reasons.append("platform's Stokes drift unknown (no bias prediction): not removed")
                v = reference_to_ground(v, gv, stokes)
                corr = reference_to_ground(corr, gv, stokes)
        return dict(z=z, att=v, err=err, att_valid=att_valid, flags=flags, corr=corr, corr_valid=corr_valid,
                    bias=bias, bias_valid=bias_valid, reference=reference, uncertainty=uncertainty,
                    v_head=v_head, dR=None if dR is None else dR @ self._mount, attitude_uncertainty=att_unc,
                    R_att=R_att, relative=relative)

    def _attitude_uncertainty(self, stamp_ns, v_rel, valid):
        """(nc, 2) east and north velocity uncertainty (m/s, 1 sigma) from the attitude covariance of
        the attitude sample nearest the ping (`attitude_uncertainty`), for the velocity relative to
        the platform ``v_rel`` (ENU, before any referencing); NaN where a cell is invalid, or for
        every cell without a covariance (none published, or all 0: unknown)."""
        nc = v_rel.shape[0]
        best = self._nearest(self._attitude_cov, stamp_ns)
        if best is None:
            return np.full((nc, 2), np.nan)
        _, c, (x, y, zq, w) = best
        n = math.sqrt(x * x + y * y + zq * zq + w * w)
        x, y, zq, w = x / n, y / n, zq / n, w / n
        roll = math.atan2(2 * (w * x + y * zq), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - zq * x))))
        yaw = math.atan2(2 * (w * zq + x * y), 1 - 2 * (y * y + zq * zq))
        P = rotation_error_covariance(c, roll, pitch, yaw)
        with np.errstate(invalid='ignore'):
            s = velocity_uncertainty(v_rel, P)[:, :2]
        s[~valid] = np.nan
        return s

    def _screen_cells(self, entry, geo, R_head, depth, err, flags, v, v_head, valid):
        """The cell rules (`quality_control`): side lobes and error velocity. Rejected cells
        become invalid (NaN) in ``v``, ``v_head`` and ``valid`` (changed in place); their bits
        are set in ``flags``; the counts go to the diagnostics."""
        # the depth is the surface's distance when known: a gauge pressure > 0 or a platform_depth_m > 0
        # (the depth then is that parameter)
        qc.screen_cells(geo.geom, geo.z_offset, R_head, depth, err, flags, valid, self._qc, velocities=(v, v_head),
                        bin_mapping=self.params['bin_mapping'], bottom_range=entry.bottom_range,
                        water_depth=self.params['water_depth_m'])
        qc.count_flags(self.qc_counts, flags, valid)

    def _rotation_difference(self, stamp_ns, R_att):
        """R_slow - R_att: the ping's attitude with its tilt replaced by the low-passed tilt
        (``rotation_lowpass_s``), the heading kept -- "without attitude correction" for the
        section-8 estimate (`profile_averaging`). R_slow = T(slow) T(tilt)^T R_att, T the
        rotation that turns z_hat into (tx, ty, 1) (`beam_geometry.rotation_from_one_tilt`)."""
        tx, ty = R_att[0, 2] / R_att[2, 2], R_att[1, 2] / R_att[2, 2]
        slow = self._slow_tilt
        if slow is None:
            self._slow_tilt = slow = [tx, ty, stamp_ns]
        elif stamp_ns > slow[2]:
            a = min(1.0, (stamp_ns - slow[2]) * 1e-9 / self.params['rotation_lowpass_s'])
            slow[0] += a * (tx - slow[0])
            slow[1] += a * (ty - slow[1])
            slow[2] = stamp_ns
        Q = rotation_from_one_tilt(slow[0], slow[1]) @ rotation_from_one_tilt(tx, ty).T
        Q[0, 0] -= 1.0
        Q[1, 1] -= 1.0
        Q[2, 2] -= 1.0
        return Q @ R_att

    def _average(self, entry, r):
        """Add a ping to its head's window; the averaged message of a window that ended."""
        T = self.params['average_s']
        if T <= 0 or entry.geometry is None or r['z'].size == 0:
            return []
        key = id(entry.geometry)
        start = int(entry.stamp_ns // int(T * 1e9)) * int(T * 1e9)
        out = []
        # windows that ended (of any head: a head that stopped pinging, or whose geometry changed,
        # is closed with the others) and this head's, if its cells changed
        for k in [k for k, a in self._averages.items() if a.start_ns < start
                  or (k == key and a.n_cells != r['z'].size)]:
            out.extend(self._close_average(k))
        avg = self._averages.get(key)
        if avg is None:
            avg = self._averages[key] = ProfileAverage(r['z'].size, start)
        avg.add(r['z'], r['att'], r['att_valid'], r['corr'], r['corr_valid'], r['bias'], r['bias_valid'],
                r['uncertainty'], r['v_head'], r['dR'])
        return out

    def _close_average(self, key):
        from std_msgs.msg import Header
        avg = self._averages.pop(key)
        if avg.pings == 0:
            return []
        res = avg.result(nominal_gamma(self._tilt()))
        end_ns = avg.start_ns + int(self.params['average_s'] * 1e9)
        header = Header(stamp=ns_to_stamp(end_ns), frame_id='enu')
        pairs = {'attitude': ('u_attitude', 'v_attitude'), 'corrected': ('u_corrected', 'v_corrected'),
                 'total': ('bias_u', 'bias_v'), 'uncertainty': ('uncertainty_u', 'uncertainty_v'),
                 'rotation_measured': ('rotation_measured_u', 'rotation_measured_v'),
                 'bias2': ('bias2_u', 'bias2_v'), 'corrected2': ('u_corrected2', 'v_corrected2')}
        cols = {'z': res['z'].astype(_F4)}
        for k, (nu, nv) in pairs.items():
            cols[nu] = res[k][:, 0].astype(_F4)
            cols[nv] = res[k][:, 1].astype(_F4)
        cols['n'] = res['n']
        return [(OUT_AVERAGED, make_cloud(header, {k: cols[k] for k in AVERAGED_FIELDS}))]



    # ------------------------------------------------------------------ messages

    def _messages(self, stamp_ns, r):
        from std_msgs.msg import Header
        nc = r['z'].size
        header = Header(stamp=ns_to_stamp(stamp_ns), frame_id='enu')
        z = r['z'].astype(_F4)
        err = r['err'].astype(_F4)
        ref = np.full(nc, r['reference'], _U8)
        flags = r['flags'].astype(_U8)

        def profile(vel, valid):
            v = vel.astype(_F4)
            return make_cloud(header, {'z': z, 'u': v[:, 0], 'v': v[:, 1], 'w': v[:, 2], 'error': err,
                                       'valid': valid.astype(_U8), 'reference': ref, 'flags': flags},
                              share_fields=True)

        out = [(OUT_ATTITUDE, profile(r['att'], r['att_valid'])),
               (OUT_CORRECTED, profile(r['corr'], r['corr_valid']))]
        b = r['bias']
        names = ('motion', 'sweep', 'rotation', 'total')
        if b is None:
            comps = np.full((nc, 2 * len(names)), np.nan, _F4)
        else:  # u, v of each component, NaN where the prediction is not valid
            comps = np.concatenate([getattr(b, n)[:, :2] for n in names], axis=1).astype(_F4)
            comps[~r['bias_valid']] = np.nan
        cols = {'z': z}
        for k, name in enumerate(names):
            cols[f'{name}_u'] = comps[:, 2 * k]
            cols[f'{name}_v'] = comps[:, 2 * k + 1]
        unc = r.get('uncertainty')
        unc = np.full((nc, 2), np.nan, _F4) if unc is None else np.where(r['bias_valid'][:, None], unc, np.nan)
        cols['uncertainty_u'] = unc[:, 0].astype(_F4)
        cols['uncertainty_v'] = unc[:, 1].astype(_F4)
        au = r.get('attitude_uncertainty')
        au = np.full((nc, 2), np.nan, _F4) if au is None else au.astype(_F4)
        cols['attitude_uncertainty_u'] = au[:, 0]
        cols['attitude_uncertainty_v'] = au[:, 1]
        cols['valid'] = r['bias_valid'].astype(_U8)
        out.append((OUT_BIAS, make_cloud(header, cols, share_fields=True)))
        return out
