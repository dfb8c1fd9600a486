"""The spectrum node's logic: wave motion in, directional wave spectrum and sea state out.

Input ``wavebias/motion`` (nav_msgs/Odometry: pose.position = wave displacement, ENU, m);
outputs (docs/interfaces.md)

- ``wavebias/spectrum`` (sensor_msgs/PointCloud2, height 1, one point per frequency in
  [f_min, f_max], frame ``enu``): float32 ``frequency``, ``energy``, ``a1``, ``b1``, ``a2``,
  ``b2``, ``direction``, ``spread``, ``check``; NaN where a frequency was cut (transfer function
  below ``noise_floor``);
- ``wavebias/sea_state`` (diagnostic_msgs/DiagnosticArray): one status ``wavebias: sea state``
  with ``hs_m``, ``tp_s``, ``peak_direction_deg``, ``mean_direction_deg``, ``spread_deg``,
  ``stokes_surface_east_mps``, ``stokes_surface_north_mps``, ``gamma`` (for now the configured
  tilt response), ``window_s``, ``quality`` (0..1), plus ``check_factor``, ``n_samples`` and
  ``flags``.

The estimator is `wavebias_ros.wave_spectrum.SpectrumEstimator` (Welch cross-spectra, xyz
method). The first estimate comes as soon as ``window_s`` of motion has arrived, then one every
``update_s`` (by header stamps); both outputs carry the stamp of the last motion sample of the
window. With ``asynchronous`` the estimate runs in a worker thread and is published from `tick`
once ready (the subscription callback never waits for it); without it (offline processing,
where `wavebias process` forces it off) it runs inside `handle`, which keeps the outputs
deterministic.

The displacements come from the AHRS node's high-passed double integration; its filter response
is divided out of the spectra when ``motion_highpass_period_s`` > 0 (set the ``motion_*``
parameters to the AHRS node's ``highpass_*`` values; 0 for motion that is not filtered, e.g.
the truth).
"""
import concurrent.futures
import math
import re

import numpy as np

from ..wave_ahrs import DESIGNS, MotionFilter
from ..wave_spectrum import SpectrumEstimator
from .messages import ns_to_stamp, stamp_to_ns
from .pointcloud import make_cloud
from .processor import (Parameter, ParameterError, Processor, boolean, frame_name, integer_range,
                        non_negative, one_of, positive, tilt_response)

MOTION = 'wavebias/motion'
SPECTRUM = 'wavebias/spectrum'
SEA_STATE = 'wavebias/sea_state'
SEA_STATE_STATUS = 'wavebias: sea state'
FIELDS = ('frequency', 'energy', 'a1', 'b1', 'a2', 'b2', 'direction', 'spread', 'check')


class SpectrumProcessor(Processor):
    NAME = 'spectrum_node'
    INPUTS = {MOTION: 'nav_msgs/msg/Odometry'}
    OUTPUTS = {SPECTRUM: 'sensor_msgs/msg/PointCloud2', SEA_STATE: 'diagnostic_msgs/msg/DiagnosticArray'}
    TICK_PERIOD = 0.5
    PARAMETERS = {
        'window_s': Parameter(600.0, 'length (s) of the motion record of one estimate', positive),
        'update_s': Parameter(60.0, 'interval (s) between estimates once the first window is full', positive),
        'segment_s': Parameter(0.0, 'Welch segment length (s); 0: window_s / 5', non_negative),
        'f_min': Parameter(0.04, 'lowest frequency (Hz) of the spectrum and bulk parameters', non_negative),
        'f_max': Parameter(0.5, 'highest frequency (Hz)', positive),
        'sample_rate_hz': Parameter(2.0, 'rate (Hz) the motion is resampled at (>= 2 f_max)', positive),
        'platform_depth_m': Parameter(
            0.0, 'nominal depth of the platform (m, positive down); sets the orbital attenuation', non_negative),
        'water_depth_m': Parameter(0.0, 'water depth (m); 0: deep water', non_negative),
        'noise_floor': Parameter(
            0.1, 'frequencies whose transfer function (orbital attenuation, motion filter) is below this are cut',
            positive),
        'max_gap_s': Parameter(2.0, 'a longer gap in the motion (s) starts a new window (flagged)', positive),
        'gamma': Parameter(
            'hydrostatic', "tilt response reported on sea_state: 'hydrostatic', 'inertial', 'none' or a "
                           "number as a string (e.g. '-0.5')", tilt_response),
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
                max_gap_s=p['max_gap_s'], motion_response=response)
        except ValueError as exc:
            name = next((n for n in self.PARAMETERS if re.sub(r'_(m|hz)$', '', n) in str(exc)), 'window_s')
            raise ParameterError(self.NAME, name, f'is unusable: {exc}')
        self._t_ref = None
        self._last_ns = None
        self._resets = 0
        self._executor = None
        self._pending = None  # (stamp_ns, future)
        self.estimates = 0
        self.last = None

    # --- input ------------------------------------------------------------------------

    def handle(self, topic, msg, now_ns):
        try:
            if topic != MOTION:
                return []
            return self._on_motion(msg)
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
        est.append((ns - self._t_ref) * 1e-9, *x)
        if est.resets != self._resets:
            self._resets = est.resets
            self.flag(f'{MOTION}: gap longer than {self.params["max_gap_s"]:g} s; a new window starts')
        if not est.ready():
            return []
        if not self.params['asynchronous']:
            return self._outputs(ns, est.estimate())
        if self._pending is not None:
            if not self._pending[1].done():
                return []  # the previous estimate still runs: this one waits for the next sample
            return []  # done but not yet published: tick publishes it first
        if self._executor is None:
            self._executor = concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                                   thread_name_prefix='spectrum')
        data = est.snapshot()
        self._pending = (ns, self._executor.submit(est.compute, *data))
        return []

    def tick(self, now_ns):
        if self._pending is None or not self._pending[1].done():
            return []
        ns, fut = self._pending
        self._pending = None
        try:
            result = fut.result()
        except Exception as exc:
            self.counts['dropped'] += 1
            self.warn(f'spectrum estimate failed: {type(exc).__name__}: {exc}')
            return []
        return self._outputs(ns, result)

    def close(self):
        """Stop the worker thread (waits for a running estimate)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    # --- output -----------------------------------------------------------------------

    def _outputs(self, stamp_ns, e):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from std_msgs.msg import Header

        self.estimates += 1
        self.last = e
        header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=self.params['frame_id'])
        band = (e.frequency >= self.params['f_min']) & (e.frequency <= self.params['f_max'])
        cols = {name: np.asarray(getattr(e, name), dtype=float)[band] for name in FIELDS}
        cloud = make_cloud(header, cols, {name: np.float32 for name in FIELDS})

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
                  'gamma': self.gamma, 'window_s': self.params['window_s'], 'quality': e.quality,
                  'check_factor': e.check_factor, 'n_samples': e.n_samples, 'flags': ' '.join(e.flags)}
        st.values = [KeyValue(key=k, value=v if isinstance(v, str) else f'{v:.6g}') for k, v in values.items()]
        arr = DiagnosticArray(header=Header(stamp=ns_to_stamp(stamp_ns), frame_id=''), status=[st])
        return [(SPECTRUM, cloud), (SEA_STATE, arr)]

    # --- status -----------------------------------------------------------------------

    def extra_status(self):
        out = {'estimates': str(self.estimates), 'window_fill_s': f'{self.estimator.span:.1f}',
               'busy': str(self._pending is not None)}
        if self.last is not None:
            out['hs_m'] = f'{self.last.hs:.3f}'
            out['tp_s'] = f'{self.last.tp:.2f}'
        return out
