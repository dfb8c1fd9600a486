"""The spectrum node's logic: wave motion in, directional wave spectrum, sea state and the
platform's tilt response out.

Inputs: ``wavebias/motion`` (nav_msgs/Odometry: pose.position = wave displacement, ENU, m;
pose.orientation = the attitude, ENU <- body, whose up axis gives the tilt);
``wavebias/attitude`` (sensor_msgs/Imu: its specific force and rate are checked for a
clipped, flat-topped sensor); ``gps/vel`` (geometry_msgs/TwistWithCovarianceStamped, ENU
m/s) used only with ``method: gps_velocity``. Outputs (docs/interfaces.md):

- ``wavebias/spectrum`` (sensor_msgs/PointCloud2, height 1, one point per frequency in
  [f_min, f_max], frame ``enu``): float32 ``frequency``, ``energy``, ``a1``, ``b1``, ``a2``,
  ``b2``, ``direction``, ``spread``, ``check`` and the jackknife standard errors
  ``energy_std``, ``a1_std``, ``b1_std``, ``a2_std``, ``b2_std``; NaN where a frequency was
  cut (transfer function below ``noise_floor``);
- ``wavebias/spectrum/directional`` (sensor_msgs/PointCloud2, height = number of frequencies,
  width = number of directions): float32 ``frequency``, ``direction`` (deg, coming from,
  clockwise from North), ``density`` (m^2/Hz/deg) of S(f, theta) by ``directional_method``;
- ``wavebias/tilt_response`` (sensor_msgs/PointCloud2, height 1, one point per frequency):
  float32 ``frequency``, ``gamma_real``, ``gamma_imag``, ``coherence`` (eq. 22, estimated from
  the tilt and the horizontal motion), NaN where cut or not estimated;
- ``wavebias/sea_state`` (diagnostic_msgs/DiagnosticArray): one status ``wavebias: sea state``
  with ``hs_m``, ``tp_s``, ``peak_direction_deg``, ``mean_direction_deg``, ``spread_deg``,
  ``stokes_surface_east_mps``, ``stokes_surface_north_mps``, ``gamma`` (the tilt response the
  correction node should use: the estimate when ``estimate_gamma`` and its coherence passes,
  else the configured ``gamma``), ``gamma_source`` (``estimated`` / ``configured``),
  ``gamma_estimated``, ``gamma_std``, ``gamma_coherence``, ``hs_std_m``, ``window_s``,
  ``quality`` (0..1), plus ``check_factor``, ``n_samples`` and ``flags``.

The estimator is `wavebias_ros.wave_spectrum.SpectrumEstimator` (Welch cross-spectra; the xyz
method by default). The first estimate comes as soon as ``window_s`` of motion has arrived, then one every
``update_s`` (by header stamps); both outputs carry the stamp of the last motion sample of the
window. With ``asynchronous`` the estimate runs in a worker thread and is published from `tick`
once ready (the subscription callback never waits for it); without it (offline processing,
where `wavebias process` forces it off) it runs inside `handle`, which keeps the outputs
deterministic.

The platform's heave is converted to the surface elevation by its vertical response at its
depth, Fs(k, z0) on the material surface or Fp(k, z0) on the isobar through its depth
(``vertical_path``: the correction node's parameter of the same name and values, to be set
alike in both nodes' sections, as ``platform_depth_m`` and ``water_depth_m`` are;
docs/spectrum.md, "The vertical path").

The displacements come from the AHRS node's high-passed double integration; its filter response
is divided out of the spectra when ``motion_highpass_period_s`` > 0 (set the ``motion_*``
parameters to the AHRS node's ``highpass_*`` values; 0 for motion that is not filtered, e.g.
the truth).
"""
import concurrent.futures
import math
import re

import numpy as np

from ...wave_ahrs import DESIGNS, MotionFilter
from ...wave_spectrum import SpectrumEstimator
from ..wire.messages import ns_to_stamp, stamp_to_ns
from ..wire.pointcloud import make_cloud
from ...platform import VERTICAL_PATHS, describe_vertical_path, nominal_gamma
from ...wave_spectrum import DIRECTIONAL_METHODS, clipped_samples
from .processor import (Parameter, ParameterError, Processor, boolean, frame_name, integer_range,
                        non_negative, one_of, positive, tilt_response)
from ..wire import topics


def unit_interval(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
        return 'must be a number in [0, 1]'
    return None

MOTION = topics.MOTION
ATTITUDE = topics.ATTITUDE
GPS = topics.GPS_VEL
SPEED = topics.SPEED_THROUGH_WATER
SPECTRUM = topics.SPECTRUM
DIRECTIONAL = topics.SPECTRUM_DIRECTIONAL
TILT_RESPONSE = topics.TILT_RESPONSE
SEA_STATE = topics.SEA_STATE
SEA_STATE_STATUS = 'wavebias: sea state'
FIELDS = ('frequency', 'energy', 'a1', 'b1', 'a2', 'b2', 'direction', 'spread', 'check',
          'energy_std', 'a1_std', 'b1_std', 'a2_std', 'b2_std')
SPEED_LAG_S = 60.0  # the speed of an estimate is the latest measured at least this long before its window ends
SPEED_STEP_MPS = 0.01  # the measured speed as the encounter correction uses it (`_speed_at`)
METHODS = {'xyz': 'displacement', 'gps_velocity': 'velocity', 'tilt': 'tilt'}


class SpectrumProcessor(Processor):
    NAME = 'spectrum_node'
    INPUTS = {MOTION: 'nav_msgs/msg/Odometry', ATTITUDE: 'sensor_msgs/msg/Imu',
              GPS: 'geometry_msgs/msg/TwistWithCovarianceStamped',
              SPEED: 'geometry_msgs/msg/TwistWithCovarianceStamped'}
    OUTPUTS = {SPECTRUM: 'sensor_msgs/msg/PointCloud2', DIRECTIONAL: 'sensor_msgs/msg/PointCloud2',
               TILT_RESPONSE: 'sensor_msgs/msg/PointCloud2', SEA_STATE: 'diagnostic_msgs/msg/DiagnosticArray'}
    TICK_PERIOD = 0.5
    PARAMETERS = {
        'window_s': Parameter(1200.0, 'length (s) of the motion record of one estimate', positive),
        'update_s': Parameter(60.0, 'interval (s) between estimates once the first window is full', positive),
        'segment_s': Parameter(0.0, 'Welch segment length (s); 0: window_s / 5', non_negative),
        'f_min': Parameter(0.04, 'lowest frequency (Hz) of the spectrum and bulk parameters', non_negative),
        'f_max': Parameter(0.5, 'highest frequency (Hz)', positive),
        'sample_rate_hz': Parameter(2.0, 'rate (Hz) the motion is resampled at (>= 2 f_max)', positive),
        'platform_depth_m': Parameter(
            0.0, 'nominal depth of the platform (m, positive down); sets the orbital attenuation', non_negative),
        'water_depth_m': Parameter(0.0, 'water depth (m); 0: deep water', non_negative),
        'vertical_path': Parameter(
            'material', "the surface through its depth the platform follows, which sets its heave's response: "
                        "'material' (the material surface, a Fs(z0) sin(phi): a drifting float, or a propelled "
                        "platform as in the paper) or 'isobar' (a Fp(z0) sin(phi): a vehicle holding its depth on "
                        "a pressure sensor, a float ballasted to an isobar); they differ in finite water depth "
                        "below the surface only (an isobar follower at 10 m in 30 m of water taken for a material "
                        "one reads Hs ~16 % high under 6-12 s waves); set it as the correction node's parameter "
                        "of the same name", one_of(*VERTICAL_PATHS)),
        'noise_floor': Parameter(
            0.1, 'frequencies whose transfer function (orbital attenuation, motion filter) is below this are cut',
            positive),
        'max_gap_s': Parameter(2.0, 'a longer gap in the motion (s) starts a new window (flagged)', positive),
        'method': Parameter(
            'xyz', "horizontal motion of the directional moments: 'xyz' (the AHRS displacement), "
                   "'gps_velocity' (gps/vel, surface vehicles) or 'tilt' (pitch-roll-heave: the tilt, "
                   "scaled by gamma)", one_of(*METHODS)),
        'directional_method': Parameter(
            'mem', "D(f, theta) from the moments: 'mem' (Shannon maximum entropy), 'mem_lk' (Lygre & "
                   "Krogstad), 'dfm' (weighted direct Fourier) or 'cos2s'", one_of(*DIRECTIONAL_METHODS)),
        'n_directions': Parameter(72, 'directions of the published S(f, theta) (360 / n deg apart)',
                                  integer_range(8, 360)),
        'directional_smooth_bins': Parameter(
            5, 'the moments are averaged over this many neighbouring frequencies (energy-weighted) before '
               'D(f, theta) is fitted (1: per bin)', integer_range(1, 15)),
        'gamma': Parameter(
            'hydrostatic', "configured tilt response, reported on sea_state when no estimate passes (and the "
                           "scale of method 'tilt'): 'hydrostatic', 'inertial', 'none' or a number as a string "
                           "(e.g. '-0.5')", tilt_response),
        'estimate_gamma': Parameter(
            True, 'estimate the tilt response from the tilt and the horizontal motion and report it', boolean),
        'min_coherence': Parameter(
            0.5, 'the estimated gamma is used only if its band coherence reaches this (0..1)', unit_interval),
        'min_hs_m': Parameter(0.05, "below this Hs the estimate is flagged 'motion_too_small' (m)", non_negative),
        'propulsion_mps': Parameter(
            0.0, "the platform's through-the-water speed along its heading (m/s; the heading is the window's "
                 "mean from the motion's orientation): the encounter-frequency correction (0: off)", non_negative),
        'propulsion_source': Parameter(
            'measured', "'measured': the speed through the water the correction node measures "
                        "('wavebias/speed_through_water', while it is younger than window_s), propulsion_mps "
                        "until then; 'configured': propulsion_mps always", one_of('measured', 'configured')),
        'encounter_min_speed_mps': Parameter(
            0.1, 'below this speed through the water (m/s) the encounter-frequency correction is off', positive),
        'asynchronous': Parameter(
            True, 'run the estimate in a worker thread and publish it from the timer (live use)', boolean),
        'motion_highpass_period_s': Parameter(
            35.0, 'the AHRS node\'s highpass_period_s, to divide its response out (0: motion not filtered)',
            non_negative),
        'motion_heave_highpass_period_s': Parameter(
            70.0, 'the AHRS node\'s heave_highpass_period_s (0: the same as motion_highpass_period_s)',
            non_negative),
        'motion_highpass_design': Parameter('compensated', "the AHRS node's highpass_design", one_of(*DESIGNS)),
        'motion_highpass_order': Parameter(3, "the AHRS node's highpass_order", integer_range(3, 8)),
        'frame_id': Parameter('enu', 'frame of the spectrum cloud', frame_name),
    }

    def configure(self):
        p = self.params
        self.gamma = str(p['gamma']).strip()
        gamma_value = nominal_gamma(self.gamma)
        if p['method'] == 'tilt' and not abs(gamma_value) > 1e-6:
            raise ParameterError(self.NAME, 'gamma', "must be non-zero with method 'tilt' (it scales the tilt)")
        response = None
        if p['motion_highpass_period_s'] > 0:
            th = p['motion_highpass_period_s']
            tv = p['motion_heave_highpass_period_s'] or th
            design, order = p['motion_highpass_design'], p['motion_highpass_order']

            def response(f):
                return (MotionFilter.response(f, th, order, design=design),
                        MotionFilter.response(f, tv, order, design=design))
        try:
            self.estimator = SpectrumEstimator(
                window_s=p['window_s'], update_s=p['update_s'], f_min=p['f_min'], f_max=p['f_max'],
                platform_depth=p['platform_depth_m'], water_depth=p['water_depth_m'] or None,
                segment_s=p['segment_s'] or None, sample_rate=p['sample_rate_hz'], noise_floor=p['noise_floor'],
                max_gap_s=p['max_gap_s'], motion_response=response, n_directions=p['n_directions'],
                directional_method=p['directional_method'], horizontal=METHODS[p['method']],
                gamma_prior=gamma_value if abs(gamma_value) > 1e-6 else -1.0, min_coherence=p['min_coherence'],
                min_hs=p['min_hs_m'], smooth_bins=p['directional_smooth_bins'], vertical_path=p['vertical_path'])
        except ValueError as exc:
            name = next((n for n in self.PARAMETERS if re.sub(r'_(m|hz)$', '', n) in str(exc)), 'window_s')
            raise ParameterError(self.NAME, name, f'is unusable: {exc}')
        if self.log is not None:
            self.log.info('vertical path: ' + describe_vertical_path(p['vertical_path']))
        self._t_ref = None
        self._last_ns = None
        self._resets = 0
        self._executor = None
        self._pending = None  # (stamp_ns, future)
        self.estimates = 0
        self.last = None
        self._speeds = []  # sorted (stamp_ns, measured speed through the water along x, m/s)
        self.speed_used = None  # (speed m/s, 'measured' | 'parameter') of the latest estimate
        self._forward = None  # running mean of the body x axis (east, north) over about a window
        self._imu_t = []  # (s, relative to _t_ref) and the six values of wavebias/attitude, for clipping
        self._imu_v = []

    # --- input ------------------------------------------------------------------------

    def handle(self, topic, msg, now_ns):
        try:
            if topic == MOTION:
                return self._on_motion(msg)
            if topic == ATTITUDE:
                self._on_attitude(msg)
            elif topic == GPS and self.params['method'] == 'gps_velocity':
                self._on_gps(msg)
            elif topic == SPEED:
                self._on_speed(msg)
            return []
        except Exception as exc:  # never raise out of handle
            self.counts['dropped'] += 1
            self.warn(f'{topic}: message dropped: {type(exc).__name__}: {exc}')
            return []

    def _on_motion(self, msg):
        ns = stamp_to_ns(msg.header.stamp)
        pos = msg.pose.pose.position
        x = (float(pos.x), float(pos.y), float(pos.z))
        if not all(math.isfinite(v) for v in x):
            self.flag(f'{MOTION}: non-finite displacement; sample dropped')
            return []
        if self._last_ns is not None and ns <= self._last_ns:
            self.flag(f'{MOTION}: stamp repeated or going backwards; sample dropped')
            return []
        if self._t_ref is None:
            self._t_ref = ns
        self._last_ns = ns
        est = self.estimator
        tilt = (math.nan, math.nan)
        if self.params['estimate_gamma'] or self.params['method'] == 'tilt':
            tilt = _tilt_of(msg.pose)
        if self.params['propulsion_mps'] > 0 or self.params['propulsion_source'] == 'measured':
            self._track_heading(msg.pose, ns)
        est.append((ns - self._t_ref) * 1e-9, *x, *tilt)
        if est.resets != self._resets:
            self._resets = est.resets
            self.flag(f'{MOTION}: gap longer than {self.params["max_gap_s"]:g} s; a new window starts')
        if not est.ready():
            return []
        speed = self._speed_at(ns)
        est.propulsion = None
        if abs(speed) >= self.params['encounter_min_speed_mps'] and self._forward is not None:
            fe, fn = self._forward[0], self._forward[1]
            norm = math.hypot(fe, fn)
            est.propulsion = None if norm < 1e-6 else (speed * fe / norm, speed * fn / norm)
        if not self.params['asynchronous']:
            return self._outputs(ns, est.estimate(), self._clipped())
        if self._pending is not None:
            if not self._pending[1].done():
                return []  # the previous estimate still runs: this one waits for the next sample
            return []  # done but not yet published: tick publishes it first
        if self._executor is None:
            self._executor = concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                                   thread_name_prefix='spectrum')
        data = est.snapshot()
        self._pending = (ns, self._executor.submit(est.compute, *data), self._clipped())
        return []

    def _on_speed(self, msg):
        u = float(msg.twist.twist.linear.x)
        if not math.isfinite(u):
            raise ValueError('speed through the water is not finite')
        import bisect
        bisect.insort(self._speeds, (stamp_to_ns(msg.header.stamp), u))
        cut = bisect.bisect_left(self._speeds, (self._speeds[-1][0] - int(2 * self.params['window_s'] * 1e9),))
        del self._speeds[:cut]

    def _speed_at(self, ns):
        """The speed through the water of the encounter correction with ``propulsion_source:
        measured``: the latest measured at least SPEED_LAG_S before ``ns`` and within window_s of
        it (the lag makes live and offline runs use the same one: live, the correction node's
        message may come a little after the motion of its time); else propulsion_mps."""
        import bisect
        p = self.params
        i = bisect.bisect_right(self._speeds, (ns - int(SPEED_LAG_S * 1e9), math.inf))
        if (p['propulsion_source'] == 'measured' and i > 0
                and ns - self._speeds[i - 1][0] <= p['window_s'] * 1e9):
            # to 1 cm/s (SPEED_STEP_MPS): the last digits of the measurement depend on the pings'
            # bias predictions, of which live a few are stand-ins (`BiasPredictor.predict_nowait`);
            # quantised, live and offline spectra stay the same
            self.speed_used = (round(self._speeds[i - 1][1] / SPEED_STEP_MPS) * SPEED_STEP_MPS, 'measured')
        else:
            self.speed_used = (float(p['propulsion_mps']), 'parameter')
        return self.speed_used[0]

    def _track_heading(self, pose, ns):
        """Running mean (time constant window_s / 2) of the body x axis's horizontal direction."""
        if pose.covariance[21] < 0:
            return
        q = pose.pose.orientation
        x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
        fe, fn = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z)
        if self._forward is None:
            self._forward = [fe, fn, ns]
            return
        a = min(1.0, max(0.0, (ns - self._forward[2]) * 1e-9 / (0.5 * self.params['window_s'])))
        self._forward = [self._forward[0] + a * (fe - self._forward[0]),
                         self._forward[1] + a * (fn - self._forward[1]), ns]

    def _on_attitude(self, msg):
        if self._t_ref is None:
            return
        a, w = msg.linear_acceleration, msg.angular_velocity
        self._imu_t.append((stamp_to_ns(msg.header.stamp) - self._t_ref) * 1e-9)
        self._imu_v.append((a.x, a.y, a.z, w.x, w.y, w.z))

    def _clipped(self):
        """Flat-topped (saturated) specific-force or rate samples in the current window."""
        if not self._imu_t:
            return 0
        start = self.estimator.last_time - self.params['window_s']
        k = int(np.searchsorted(self._imu_t, start))
        del self._imu_t[:k]
        del self._imu_v[:k]
        return clipped_samples(np.array(self._imu_v, dtype=float)) if self._imu_v else 0

    def _on_gps(self, msg):
        if self._t_ref is None:
            return
        lin = msg.twist.twist.linear
        t = (stamp_to_ns(msg.header.stamp) - self._t_ref) * 1e-9
        try:
            self.estimator.append_velocity(t, float(lin.x), float(lin.y))
        except ValueError as exc:
            self.flag(f'{GPS}: sample dropped: {exc}')

    def tick(self, now_ns):
        if self._pending is None or not self._pending[1].done():
            return []
        ns, fut, clipped = self._pending
        self._pending = None
        try:
            result = fut.result()
        except Exception as exc:
            self.counts['dropped'] += 1
            self.warn(f'spectrum estimate failed: {type(exc).__name__}: {exc}')
            return []
        return self._outputs(ns, result, clipped)

    def busy(self):
        """An estimate computed in the worker thread and not yet published."""
        return self._pending is not None

    def close(self):
        """Stop the worker thread (waits for a running estimate)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    # --- output -----------------------------------------------------------------------

    def _outputs(self, stamp_ns, e, clipped=0):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from std_msgs.msg import Header

        if clipped:
            e.flags.append('clipped')
        self.estimates += 1
        self.last = e
        header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=self.params['frame_id'])
        band = (e.frequency >= self.params['f_min']) & (e.frequency <= self.params['f_max'])
        cols = {name: np.asarray(getattr(e, name), dtype=float)[band] for name in FIELDS}
        cloud = make_cloud(header, cols, {name: np.float32 for name in FIELDS})
        out = [(SPECTRUM, cloud)]
        if e.directional is not None:
            d = e.directional
            ff, dd = np.meshgrid(d.frequency, d.direction, indexing='ij')
            cols = {'frequency': ff, 'direction': dd, 'density': d.density}
            out.append((DIRECTIONAL, make_cloud(header, cols, {n: np.float32 for n in cols})))
        g = e.gamma_f if e.gamma_f is not None else np.full(e.frequency.size, np.nan)
        coh = e.coherence if e.coherence is not None else np.full(e.frequency.size, np.nan)
        cols = {'frequency': e.frequency[band], 'gamma_real': np.real(g)[band], 'gamma_imag': np.imag(g)[band],
                'coherence': np.asarray(coh, dtype=float)[band]}
        out.append((TILT_RESPONSE, make_cloud(header, cols, {n: np.float32 for n in cols})))
        estimated = (self.params['estimate_gamma'] and np.isfinite(e.gamma)
                     and 'low_coherence' not in e.flags)
        gamma = _gamma_text(e.gamma) if estimated else self.gamma

        st = DiagnosticStatus(name=SEA_STATE_STATUS, hardware_id='wavebias_ros')
        if 'no_valid_band' in e.flags:
            st.level, st.message = DiagnosticStatus.ERROR, 'no usable frequency'
        elif e.flags or e.quality < 0.5:
            st.level, st.message = DiagnosticStatus.WARN, ', '.join(e.flags) or 'low quality'
        else:
            st.level, st.message = DiagnosticStatus.OK, 'ok'
        values = {'hs_m': e.hs, 'tp_s': e.tp, 'peak_direction_deg': e.peak_direction,
                  'mean_direction_deg': e.mean_direction, 'spread_deg': e.spread_deg,
                  'stokes_surface_east_mps': float(e.stokes_surface[0]),
                  'stokes_surface_north_mps': float(e.stokes_surface[1]),
                  'gamma': gamma, 'gamma_source': 'estimated' if estimated else 'configured',
                  'gamma_estimated': _gamma_text(e.gamma), 'gamma_std': e.gamma_std,
                  'gamma_coherence': e.gamma_coherence, 'hs_std_m': e.hs_std,
                  'window_s': self.params['window_s'], 'quality': e.quality,
                  'check_factor': e.check_factor, 'n_samples': e.n_samples, 'flags': ' '.join(e.flags),
                  'encounter_speed_mps': self.speed_used[0] if self.speed_used else 0.0,
                  'encounter_speed_source': self.speed_used[1] if self.speed_used else 'parameter'}
        st.values = [KeyValue(key=k, value=v if isinstance(v, str) else f'{v:.6g}') for k, v in values.items()]
        arr = DiagnosticArray(header=Header(stamp=ns_to_stamp(stamp_ns), frame_id=''), status=[st])
        out.append((SEA_STATE, arr))
        return out

    # --- status -----------------------------------------------------------------------

    def extra_status(self):
        out = {'estimates': str(self.estimates), 'window_fill_s': f'{self.estimator.span:.1f}',
               'busy': str(self._pending is not None)}
        if self.last is not None:
            out['hs_m'] = f'{self.last.hs:.3f}'
            out['tp_s'] = f'{self.last.tp:.2f}'
        return out


def _tilt_of(pose):
    """The horizontal projection (east, north) per unit vertical of the body's up axis from an
    ENU <- body orientation; NaN when the orientation is not given (covariance -1, or not
    a unit quaternion)."""
    if pose.covariance[21] < 0:
        return math.nan, math.nan
    q = pose.pose.orientation
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    if abs(x * x + y * y + z * z + w * w - 1.0) > 1e-3:
        return math.nan, math.nan
    r22 = 1.0 - 2.0 * (x * x + y * y)
    if r22 <= 0.1:
        return math.nan, math.nan
    return 2.0 * (x * z + w * y) / r22, 2.0 * (y * z - w * x) / r22


def _gamma_text(g):
    """A gamma for sea_state, readable by `platform.parse_tilt` ('nan' when not estimated)."""
    g = complex(g)
    if not (math.isfinite(g.real) and math.isfinite(g.imag)):
        return 'nan'
    if abs(g.imag) < 5e-4:
        return f'{g.real:.4g}'
    return f'{g.real:.4g}{g.imag:+.4g}j'
