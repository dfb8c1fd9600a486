"""Sea-state adaptive real-time heave: a bank of causal double integrators, optimally weighted.

No ROS here: numpy and scipy only. `AdaptiveHeave` is used by `wave_ahrs.WaveAHRS`
(``adaptive_heave``, on by default) for the vertical channel of the real-time motion.

Why
---
A causal double integration must reject the accelerometer's noise below the wave band, and
every fixed high-pass then trades its in-band error against its noise (docs/ahrs.md). The
70 s 'compensated' filter errs by 5.5% of the heave at 9 s and 14% at 14 s, and its noise
gain is 3.75 cm RMS for 100 ug/sqrt(Hz). A 14 s sea wants a longer corner, a 4 s sea a
shorter one. The best causal filter depends on the sea: the causal Wiener filter of the
heave ``zeta`` from ``a = zeta'' + n`` errs by only 0.3-1.9 cm on the bench seas (Hs 0.5-4 m,
Tp 4-14 s, periods up to 20 s, white noise only), against 2.7-12.9 cm for the fixed filter.

How
---
K filters run side by side on the same vertical acceleration: the motion filter's own design
(`wave_ahrs.MotionFilter`, 'compensated', order 3) at the corners ``PERIODS`` (twelve, 12-220 s, plus
the fixed filter's own corner). Heave and vertical velocity are the weighted sums

    zeta_hat = sum_k w_k H_k(s) / s^2 a,      w_hat = sum_k u_k H_k(s) / s a.

The weights minimise the predicted mean square error, for the heave spectrum S(f) measured
on board and the accelerometer's white noise density N^2 (``noise_density``):

    E(w) = int |1 - sum_k w_k H_k(f)|^2 S(f) df  +  w' G w,

with ``G_jk = N^2 fs sum_n h_j[n] h_k[n]`` the noise cross-gains of the discrete filters (from
the discrete Lyapunov equation of their joint state space, `noise_gram`). E is a quadratic,
``c - 2 b'w + w'(Q + G) w`` with ``Q_jk = int Re(H_j conj(H_k)) S df``, ``b_k = int Re(H_k) S
df`` and ``c = int S df``, minimised under the constraint ``sum_k w_k = 1`` (a Lagrange
multiplier: ``w = A^-1 b + A^-1 1 (1 - 1'A^-1 b) / (1'A^-1 1)``, ``A = Q + G + lambda I`` with
a small ridge lambda, 1e-6 of the mean diagonal, for the near-collinear members). Every member
tends to 1 above its corner, so with the constraint the weighted response does too. Without it
the weights of a 20 m float, whose heave spectrum has almost nothing above 0.15 Hz, summed to
0.81, and the short waves came out 15-20% low (its spectrum's Hs 6% low). ``E(w)`` at the
weights is the predicted error variance (`predicted_error`). The velocity weights u come from the same problem, with
``(2 pi f)^2 S`` and the velocity members.

In `bench/ahrs_accuracy.py` (docs/ahrs.md), once its weights are set, the bank errs by
0.85-4.44 cm, against 3.7-13.1 cm for the fixed filter. On test_adaptive_heave's 4 m, 13 s
sea its predicted error (4.21 cm) is 10% above the actual one (3.82 cm).

The spectrum comes from the same acceleration: block means at about 4 Hz over the last
``window_s`` (1200 s; the first solve after ``first_solve_s``, 600 s, on what there is), Welch with 256 s Hann segments (50% overlap), corrected for the block
mean's sinc response. The heave spectrum ``S = max(S_a - kappa N^2, 0) / (2 pi f)^4`` keeps only
what stands clear of the noise (``kappa`` = 2, after a 3-bin smoothing), so the low
frequencies where the accelerometer sees only its noise count as empty. The weights are
solved again every ``update_s`` (120 s) and the output moves to the new weights linearly over
``fade_s`` (60 s, in steps of ``FADE_STEP_S``), so the output changes smoothly. Until the first solve the weights select
the fixed filter alone, so the output is exactly the fixed filter's.

Limits: the noise density must be the sensor's (a larger one makes the weights conservative;
a smaller one lets noise in). Energy below the wave band that does not stand above the noise is
treated as absent. A sea that changes within ``window_s`` is followed a window late.
"""
import math

import numpy as np
from scipy import linalg, signal

from .linear_filters import sos_state_space

__all__ = ['AdaptiveHeave', 'PERIODS']

PERIODS = (12.0, 16.0, 20.0, 25.0, 30.0, 38.0, 45.0, 55.0, 70.0, 100.0, 150.0, 220.0)
DECIMATED_RATE = 4.0  # Hz, for the spectrum
SEGMENT_S = 256.0
KAPPA = 2.0
MIN_FREQUENCY = 1.0 / 30.0  # Hz: below it the acceleration is error (bias x tilt drift), not waves
FADE_STEP_S = 0.5  # the fading weights are refreshed this often (s)


class AdaptiveHeave:
    """A weighted bank of vertical double integrators (module docstring).

    ``fs`` the IMU rate (Hz); ``design(fs, period, kind)`` returns the SOS of a member
    ('disp': H/s^2, 'vel': H/s) and ``response(f, period)`` its H(f) at ``fs`` (e.g.
    `wave_ahrs.MotionFilter.design` and `.response` with the order and design bound);
    ``fixed_period`` the corner of the motion filter whose vertical output the bank corrects;
    ``noise_density`` the accelerometer's white noise (m/s^2/sqrt(Hz)).

    `step` (one sample of the vertical acceleration) returns the corrections (dz, dw) to
    add to the fixed filter's heave and vertical velocity: ``sum_k w_k y_k - y_fixed``.
    """

    def __init__(self, fs, design, response, fixed_period, noise_density, window_s=1200.0, update_s=120.0,
                 fade_s=60.0, periods=PERIODS, first_solve_s=600.0):
        for name, v in (('fs', fs), ('fixed_period', fixed_period), ('noise_density', noise_density),
                        ('window_s', window_s), ('update_s', update_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'adaptive heave: {name} must be a positive number, not {v!r}')
        if not (isinstance(fade_s, (int, float)) and math.isfinite(fade_s) and fade_s >= 0):
            raise ValueError(f'adaptive heave: fade_s must be a number >= 0, not {fade_s!r}')
        if window_s < 2 * SEGMENT_S:
            raise ValueError(f'adaptive heave: window_s must be at least {2 * SEGMENT_S:g} s')
        if not 2 * SEGMENT_S <= first_solve_s <= window_s:
            raise ValueError(f'adaptive heave: first_solve_s must be in [{2 * SEGMENT_S:g}, window_s]')
        self.fs = float(fs)
        self.noise_density = float(noise_density)
        self.window = float(window_s)
        self.update = float(update_s)
        self.fade = float(fade_s)
        periods = sorted(set(float(p) for p in periods) | {float(fixed_period)})
        self.periods = tuple(periods)
        self.k_fixed = self.periods.index(float(fixed_period))
        K = len(periods)
        self._response_of = response
        sos = [design(self.fs, T, 'disp') for T in periods] + [design(self.fs, T, 'vel') for T in periods]
        blocks = [sos_state_space(s) for s in sos]
        n = sum(b[0].shape[0] for b in blocks)
        M = np.zeros((n + 2 * K, n + 1))  # [x', y] = M [x, u]
        i = 0
        for c, (A, B, C, D) in enumerate(blocks):
            k = A.shape[0]
            M[i:i + k, i:i + k] = A
            M[i:i + k, n] = B
            M[n + c, i:i + k] = C
            M[n + c, n] = D
            i += k
        self._M, self._n, self.K = M, n, K
        self._z = np.zeros(n + 1)
        self._y = np.zeros(n + 2 * K)
        self._y_out = self._y[n:]  # (a view) the members' outputs: K heaves, K velocities
        self._W = np.zeros((2, 2 * K))
        self._dzdw = np.zeros(2)
        self._fading = False
        self._t_refresh = -math.inf
        self._sos = sos
        # noise cross-gains of the members for white input of unit density (`noise_gram`)
        self._G = {kind: self.noise_gram(sos[j * K:(j + 1) * K]) for j, kind in enumerate(('disp', 'vel'))}
        # spectrum buffer: block means of the acceleration
        self.decimation = max(1, int(round(self.fs / DECIMATED_RATE)))
        self.rate = self.fs / self.decimation
        self._buf = np.zeros(int(round(self.window * self.rate)))
        self._first = int(round(float(first_solve_s) * self.rate))
        self._nbuf = 0  # samples written in total
        self._acc_sum, self._acc_n = 0.0, 0
        fixed = np.zeros(K)
        fixed[self.k_fixed] = 1.0
        self._fixed = fixed
        self.weights = {'disp': fixed.copy(), 'vel': fixed.copy()}  # in force now
        self._w_from = {'disp': fixed.copy(), 'vel': fixed.copy()}
        self._w_to = {'disp': fixed.copy(), 'vel': fixed.copy()}
        self._t_switch = None
        self._t_solve = None
        self.solves = 0
        self.predicted_error = math.nan  # m, RMS, of the weighted heave (nan: not solved yet)
        self.fixed_predicted_error = math.nan  # m, RMS, of the fixed filter for the same spectrum
        self.predicted_velocity_error = math.nan  # m/s, RMS, of the weighted vertical velocity
        self.spectrum = None  # (f, S) of the last solve (`heave_spectrum`)

    def noise_gram(self, sos_list):
        """G_jk = fs sum_n h_j[n] h_k[n]: the output covariance of the members for white input
        of unit density (per-sample variance fs), from the discrete Lyapunov equation of their
        joint state space (``P = A P A' + B B'``, ``G = fs (C P C' + D D')``)."""
        blocks = [sos_state_space(s) for s in sos_list]
        n = sum(b[0].shape[0] for b in blocks)
        A = np.zeros((n, n))
        B = np.zeros(n)
        C = np.zeros((len(blocks), n))
        D = np.zeros(len(blocks))
        i = 0
        for c, (Ab, Bb, Cb, Db) in enumerate(blocks):
            k = Ab.shape[0]
            A[i:i + k, i:i + k] = Ab
            B[i:i + k] = Bb
            C[c, i:i + k] = Cb
            D[c] = Db
            i += k
        P = linalg.solve_discrete_lyapunov(A, np.outer(B, B))
        return self.fs * (C @ P @ C.T + np.outer(D, D))

    def reset_state(self, a0=0.0):
        """Steady state of every member for the constant input ``a0``."""
        n = self._n
        A = self._M[:n, :n]
        B = self._M[:n, n]
        self._z[:n] = np.linalg.solve(np.eye(n) - A, B * float(a0))

    # --- per sample ---------------------------------------------------------------------

    def step(self, t, az):
        """One sample: returns (dz, dw), the corrections to the fixed filter's heave and
        vertical velocity (0, 0 while the weights select the fixed filter)."""
        z, n = self._z, self._n
        z[n] = az
        self._M.dot(z, out=self._y)
        z[:n] = self._y[:n]
        self._acc_sum += az
        self._acc_n += 1
        if self._acc_n == self.decimation:
            self._buf[self._nbuf % self._buf.size] = self._acc_sum / self._acc_n
            self._nbuf += 1
            self._acc_sum, self._acc_n = 0.0, 0
            if self._nbuf >= self._first and (self._t_solve is None or t - self._t_solve >= self.update):
                self._t_solve = t
                self._solve(t)
        if self._t_switch is None:
            return 0.0, 0.0
        if self._fading and t >= self._t_refresh:
            self._refresh_weights(t)
        self._W.dot(self._y_out, out=self._dzdw)
        return float(self._dzdw[0]), float(self._dzdw[1])

    def _refresh_weights(self, t):
        """The weights in force at ``t`` (linear fade from the old to the new ones over
        ``fade_s``, refreshed every ``FADE_STEP_S``) as the output matrix ``W``:
        ``(dz, dw) = W y``, with the fixed member's 1 taken off."""
        frac = 1.0 if self.fade <= 0 else min(1.0, (t - self._t_switch) / self.fade)
        K = self.K
        for j, kind in enumerate(('disp', 'vel')):
            w = self._w_from[kind] + frac * (self._w_to[kind] - self._w_from[kind])
            self.weights[kind] = w
            row = w - self._fixed
            self._W[j, j * K:(j + 1) * K] = row
        self._fading = frac < 1.0
        self._t_refresh = t + FADE_STEP_S

    # --- the weights --------------------------------------------------------------------

    def heave_spectrum(self):
        """(f, S): the one-sided heave spectrum (m^2/Hz) from the acceleration buffer, or None.

        Above ``MIN_FREQUENCY`` what stands ``KAPPA`` times above the white noise is heave.
        Below it the acceleration is not counted as waves: there it carries the slow wander of
        the vertical (a horizontal accelerometer bias times the drift of the tilt error, a few
        1e-4 m/s^2 at periods of minutes), and as heave it would pull the weights to the long
        corners. Nor is it added to the noise model: the members reject it by their zeros at
        DC, and its Welch estimate (256 s segments) is inflated by leakage, which made the
        weights too cautious (7.1 cm against 4.4 cm on the Tp 14 s bench sea)."""
        if self._nbuf < self._first:
            return None
        if self._nbuf < self._buf.size:
            x = self._buf[:self._nbuf].copy()
        else:
            i = self._nbuf % self._buf.size
            x = np.r_[self._buf[i:], self._buf[:i]]
        nper = int(round(SEGMENT_S * self.rate))
        f, Sa = signal.welch(x, fs=self.rate, window='hann', nperseg=nper, noverlap=nper // 2, detrend='linear')
        f, Sa = f[1:], Sa[1:]
        Sa = Sa / np.maximum(np.sinc(f / self.fs * self.decimation) ** 2, 1e-6)  # the block mean
        Sa = np.convolve(Sa, np.ones(3) / 3, mode='same')
        waves = f >= MIN_FREQUENCY
        S = np.where(waves, np.maximum(Sa - KAPPA * self.noise_density ** 2, 0.0) / (2 * np.pi * f) ** 4, 0.0)
        return f, S

    def solve_weights(self, f, S, kind='disp'):
        """Optimal weights for the heave spectrum S(f) (one-sided, m^2/Hz, uniform f): returns
        (w, predicted RMS error of the bank, predicted RMS error of the fixed filter)."""
        f = np.asarray(f, dtype=float)
        S = np.asarray(S, dtype=float)
        w2 = (2 * np.pi * f) ** 2
        if kind == 'vel':
            S = S * w2
        df = float(f[1] - f[0])
        K = self.K
        # the members' responses to the motion itself: H_k (their 'disp' / 'vel' sos times s^2 / s)
        H = np.array([self._response_of(f, T) for T in self.periods])
        w_S = S * df
        Q = (H.real * w_S) @ H.real.T + (H.imag * w_S) @ H.imag.T
        b = H.real @ w_S
        c = float(np.sum(w_S))
        G = self._G[kind] * self.noise_density ** 2
        A = Q + G
        A = A + np.eye(K) * 1e-6 * np.trace(A) / K
        # subject to sum(w) = 1: every member tends to 1 above its corner, so the weighted
        # response does too (no gain error on the short waves, whatever their share of S)
        ones = np.ones(K)
        Ab, A1 = np.linalg.solve(A, b), np.linalg.solve(A, ones)
        w = Ab + A1 * (1.0 - ones @ Ab) / (ones @ A1)
        err = max(c - 2 * b @ w + w @ (Q + G) @ w, 0.0)
        e0 = self._fixed
        err0 = max(c - 2 * b @ e0 + e0 @ (Q + G) @ e0, 0.0)
        return w, math.sqrt(err), math.sqrt(err0)

    def _solve(self, t):
        spec = self.heave_spectrum()
        if spec is None:
            return
        f, S = spec
        if not np.any(S > 0):
            return  # nothing above the noise: keep the weights
        new = {}
        for kind in ('disp', 'vel'):
            w, err, err0 = self.solve_weights(f, S, kind)
            new[kind] = w
            if kind == 'disp':
                self.predicted_error, self.fixed_predicted_error = err, err0
            else:
                self.predicted_velocity_error = err
        self._w_from = {k: self.weights[k].copy() for k in new}
        self._w_to = new
        self._t_switch = t
        self._refresh_weights(t)
        self._fading = self.fade > 0
        self.spectrum = (f, S)
        self.solves += 1
