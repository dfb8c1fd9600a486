"""Aiding the wave motion with GPS velocity (surface vehicles) and pressure (subsurface ones).

No ROS here: numpy and scipy only. `MotionAiding` sits between the attitude and the motion
filter of `wave_ahrs.WaveAHRS`: it takes each sample's gravity-free ENU acceleration ``a`` and
returns an *aided* acceleration ``a*``; the motion filters (real-time and delayed) double
integrate ``a*`` instead of ``a``. Every aid is therefore a causal linear correction of the
acceleration, and without measurements ``a* = a`` exactly.

GPS velocity (docs/ahrs.md, "Aiding")
-------------------------------------
A Kalman filter per axis with the states ``[v, b]``: the IMU's velocity (ENU, including the
platform's mean velocity) and a slowly varying acceleration error ``b`` (the horizontal
gravity leak ``g dtheta`` of a wandering tilt error, an accelerometer bias)::

    dv/dt = a - b + w_a,     db/dt = w_b,       measured: v_gps = v + n,   var(n) = sigma^2

Between fixes ``v`` is propagated with every IMU sample; each fix is one Kalman update. As for
the attitude filter, the noise model is a tuning device expressed as time constants, relative
to the measurement's noise density ``r = sigma^2 dt_fix``: ``q_a = r / tau_v^2`` and
``q_b = r / tau_b^4`` (``gps_time_constant_s`` = tau_v, ``gps_bias_time_constant_s`` = tau_b).
The steady-state velocity loop then trusts the GPS below ``1 / (2 pi tau_v)`` and the
accelerometer above it, independently of sigma. The velocity correction ``K_v (v_gps - v)`` of
a fix enters ``a*`` as an impulse over the next sample, the bias ``b`` as a continuous
correction: the motion filter's velocity ``H(s)/s a*`` is then ``H(s)`` times the filter's
aided velocity, to the bilinear transform's precision.

The GPS antenna is not the IMU: ``v_gps`` is converted to the IMU's velocity by
``v_imu = v_gps - R (omega x L_gps)`` (`WaveAHRS.gps_velocity_update`, ``gps_lever_arm``),
a correction of 0.09 m/s RMS for a 1 m mast rolling 10 deg at 9 s. The receiver's latency is
not modelled (fixes are used when they arrive); the vertical channel is aided only with
``gps_vertical`` (GPS vertical velocity is about twice as noisy as horizontal).

Pressure
--------
The depth ``d = (p - p_atm) / (rho g)`` gives the platform's *slow* vertical motion: a
glider's dive, a profiling float's ascent, an AUV's depth change. Without it a dive starting at
0.2 m/s leaves a heave transient of metres through the 70 s high-pass (the accelerometer sees
the start and the end of the descent, not the descent). In the wave band the depth is not the
heave: in deep water a platform that follows the water feels no wave pressure (its isobar moves
with it, p is constant to first order), and a rigid, depth-holding one feels the wave pressure
head eta_p. With the true vertical position ``Z + zeta`` (manoeuvre plus wave heave) the
pressure gives ``z_p = -d = Z + (zeta - eta_p)``, the second term the platform's departure from
its isobar. The pressure's low-passed vertical acceleration is removed from ``a``,

    a*_z = a_z - s^2 L(s) z_p,     L = 1 - H_p,

with ``H_p`` the motion filter's own 'compensated' high-pass (order 3) at
``pressure_crossover_s`` (`wave_ahrs.MotionFilter.analog`): ``L`` is its exact complement,
``(a2 s^2 + a3 s + a4) / B_4(s)``, and ``s^2 L`` is proper. The heave output ``H/s^2 a*_z``
becomes ``H H_p Z + H zeta - H L (zeta - eta_p)``: the manoeuvre is suppressed by the product
of two high-passes (a Butterworth low-pass in place of ``L`` suppresses it only by ``H (1 - L)``
with ``1 - L ~ s``: on a synthetic 20 m dive it left 70 cm RMS at a 30 s crossover, where the
complement leaves 12 cm, and 6 cm at 15 s), and the waves leak through
``L`` only as far as the platform leaves its isobar. Measured on a synthetic 20 m dive at
0.2 m/s under a 0.5 m sea (test_motion_aiding, docs/ahrs.md): heave error 82 cm RMS unaided,
4.7 cm aided with a 15 s crossover for a platform on its isobar; for a rigid platform (z_p =
Z - eta_p) a 15 s crossover leaks the pressure head (63 cm) and 30 s is better (20 cm): set
``pressure_crossover_s`` to the platform (docs/ahrs.md). The filter ``s^2 L`` starts in its
steady state on the first depth (no transient); depths are held between samples.
"""
import math

import numpy as np
from scipy import signal

from .linear_filters import StateSpaceFilter

__all__ = ['MotionAiding', 'depth_from_pressure', 'pressure_filter_sos', 'WATER_DENSITY', 'ATMOSPHERIC_PA']

WATER_DENSITY = 1025.0  # kg/m^3, sea water
ATMOSPHERIC_PA = 101325.0


def depth_from_pressure(pressure_pa, atmospheric_pa=ATMOSPHERIC_PA, density=WATER_DENSITY, gravity=9.81):
    """Depth (m, positive down) of the hydrostatic pressure ``p``: (p - p_atm) / (rho g)."""
    return (np.asarray(pressure_pa, dtype=float) - atmospheric_pa) / (density * gravity)


def pressure_filter_sos(fs, crossover_s):
    """SOS (bilinear, at ``fs``) of ``s^2 L(s)``, ``L = 1 - H_p`` the complement of the
    'compensated' order-3 high-pass ``H_p = s^3 (s + c) / B_4(s)`` at ``crossover_s``:
    ``s^2 L = s^2 (a2 s^2 + a3 s + a4) / B_4(s)`` (c = a1 cancels the s^3 term)."""
    wc = 2 * math.pi / crossover_s
    _, poles, _ = signal.butter(4, wc, 'highpass', analog=True, output='zpk')
    B = np.real(np.poly(poles))  # 1, a1, a2, a3, a4
    zeros = np.r_[np.roots(B[2:]), 0.0, 0.0]
    zd, pd, kd = signal.bilinear_zpk(zeros, poles, float(B[2]), fs)
    return signal.zpk2sos(zd, pd, kd)


def _positive(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f'{name} must be a positive number, not {value!r}')
    return float(value)


class MotionAiding:
    """GPS-velocity and pressure aiding of the gravity-free acceleration (module docstring).

    ``fs`` the IMU rate (Hz); ``gps_time_constant_s`` (tau_v, 5), ``gps_bias_time_constant_s``
    (tau_b, 40), ``gps_vertical`` (False: the vertical channel is not GPS-aided),
    ``gps_timeout_s`` (5: a fix older than this leaves the filter coasting, `gps_active` False),
    ``pressure_crossover_s`` (15), ``gravity``.
    """

    def __init__(self, fs, gps_time_constant_s=5.0, gps_bias_time_constant_s=40.0, gps_vertical=False,
                 gps_timeout_s=5.0, pressure_crossover_s=15.0, gravity=9.81):
        self.fs = _positive('fs', fs)
        self.tau_v = _positive('gps_time_constant_s', gps_time_constant_s)
        self.tau_b = _positive('gps_bias_time_constant_s', gps_bias_time_constant_s)
        if self.tau_b <= self.tau_v:
            raise ValueError('gps_bias_time_constant_s must be longer than gps_time_constant_s')
        self.gps_vertical = bool(gps_vertical)
        self.gps_timeout = _positive('gps_timeout_s', gps_timeout_s)
        self.pressure_crossover = _positive('pressure_crossover_s', pressure_crossover_s)
        self.g = float(gravity)
        self._axes = 3 if self.gps_vertical else 2
        self._sos = pressure_filter_sos(self.fs, self.pressure_crossover)
        self._pressure_filter = StateSpaceFilter(self._sos)
        self.reset()

    def reset(self):
        """Forget every measurement: ``a* = a`` until the next one."""
        n = self._axes
        self.v = np.zeros(n)  # the filter's IMU velocity, ENU (m/s)
        self.b = np.zeros(n)  # acceleration error (m/s^2)
        self._kick = np.zeros(n)  # velocity corrections (m/s) to release over the next sample
        self.P = None  # 2x2 covariance (shared by the axes: same model, same measurement noise)
        self._t_fix = None
        self._t = None
        self.gps_fixes = 0
        self.gps_rejected = 0
        self._depth = None  # the last depth (None: no pressure yet)
        self.pressure_samples = 0

    # --- measurements -------------------------------------------------------------------

    def gps_velocity(self, t, velocity, variance):
        """One GPS velocity fix of the IMU (ENU, m/s; its lever arm already removed) with its
        per-axis variance (m^2/s^2, scalar or per axis: the mean horizontal one is used).
        Returns False (and counts it in ``gps_rejected``) for a non-finite fix or variance."""
        v = np.asarray(velocity, dtype=float).reshape(3)
        var = np.asarray(variance, dtype=float).reshape(-1)
        var = float(np.mean(var[:2])) if var.size >= 2 else float(var[0])
        if not (np.all(np.isfinite(v)) and math.isfinite(t) and math.isfinite(var) and var > 0):
            self.gps_rejected += 1
            return False
        n = self._axes
        if self.P is None or self._t_fix is None or t - self._t_fix > self.gps_timeout:
            # (re)start: the fix is the velocity, the bias is unknown but bounded by the tilt.
            # No correction is released: the motion filters remove the mean velocity anyway,
            # and a step of the platform's speed would only start a transient.
            self.v = v[:n].copy()
            self._kick[:] = 0.0
            self.P = np.diag([var, (self.g * 1e-3) ** 2])
            self._t_fix = t
            self.gps_fixes += 1
            return True
        dt = max(t - self._t_fix, 1e-3)
        self._t_fix = t
        r = var * dt  # noise density of the fixes at their rate (m^2/s)
        qa, qb = r / self.tau_v ** 2, r / self.tau_b ** 4
        F = np.array([[1.0, -dt], [0.0, 1.0]])
        Q = np.array([[qa * dt + qb * dt ** 3 / 3, -qb * dt ** 2 / 2], [-qb * dt ** 2 / 2, qb * dt]])
        P = F @ self.P @ F.T + Q
        s = P[0, 0] + var
        K = P[:, 0] / s
        innovation = v[:n] - self.v
        self._kick += K[0] * innovation
        self.v += K[0] * innovation
        self.b += K[1] * innovation
        IKH = np.eye(2) - np.outer(K, [1.0, 0.0])
        self.P = IKH @ P @ IKH.T + var * np.outer(K, K)  # Joseph form
        self.gps_fixes += 1
        return True

    def pressure(self, t, depth_m):
        """One depth (m, positive down) from the pressure sensor; held until the next one.
        Returns False for a non-finite depth."""
        d = float(depth_m)
        if not math.isfinite(d):
            return False
        if self._depth is None:
            # steady state of s^2 L for a constant input -d: a zero output, no transient
            self._pressure_filter.settle(-d)
        self._depth = d
        self.pressure_samples += 1
        return True

    def gps_active(self, t):
        """True while the last GPS fix is at most ``gps_timeout_s`` old."""
        return self._t_fix is not None and t - self._t_fix <= self.gps_timeout

    # --- per sample ---------------------------------------------------------------------

    def step(self, t, ax, ay, az):
        """The aided acceleration (3 floats) for one sample's gravity-free ENU acceleration.

        Propagates the GPS filter's velocity with ``a - b`` and adds the pending fix
        corrections spread over this sample; removes the pressure's low-passed vertical
        acceleration ``s^2 L z_p``."""
        if self.P is None and self._depth is None:  # nothing to aid with yet
            self._t = t
            return ax, ay, az
        dt = 1.0 / self.fs if self._t is None else max(t - self._t, 1e-6)
        self._t = t
        if self.P is not None:
            a = [ax, ay, az][:self._axes]
            b, kick = self.b, self._kick
            out = [a[i] - b[i] + kick[i] / dt for i in range(self._axes)]
            for i in range(self._axes):
                self.v[i] += (a[i] - b[i]) * dt
            if kick.any():
                kick[:] = 0.0
            ax, ay = out[0], out[1]
            if self._axes == 3:
                az = out[2]
        if self._depth is not None:
            az -= self._pressure_filter.step(-self._depth)
        return ax, ay, az

    @property
    def depth(self):
        """The last depth (m), or None."""
        return self._depth

    @property
    def bias(self):
        """The GPS filter's acceleration error estimate (ENU, m/s^2; zeros when not vertical)."""
        return np.r_[self.b, np.zeros(3 - self._axes)]
