"""Delayed wave motion: zero-phase double integration of the acceleration at a fixed delay.

Marine motion sensors give heave twice: in real time, from a causal high-pass whose phase
error grows towards long periods, and *delayed* by a fixed time of a few minutes, from a
non-causal filter with no phase error at all. This module is the delayed one; the real-time
one is `wave_ahrs.MotionFilter`.

Method. Over a window of the last ``W = 2 D + B`` seconds of the gravity-free earth-frame
acceleration a(t) (``D`` the delay, ``B`` the block), with its mean removed and its ends
tapered (Tukey, 10% each side), zero-padded to twice its length, the displacement and the
velocity are, per Fourier component f,

    X(f) = -A(f) H(f) / (2 pi f)^2,        V(f) = A(f) H(f) / (i 2 pi f),

with the zero-phase high-pass H(f) = 1 / (1 + (f_c / f)^(2n)): the squared magnitude of an
order-n Butterworth high-pass, what filtering forwards and backwards gives. H is real, so the
motion has no phase error; its gain is 1 - (f_c/f)^(2n) to first order (1.1e-2 at a period of
20 s for a 35 s corner, n = 4; 4e-5 for a 70 s corner). Every ``B`` seconds one block is
computed and the samples between ``D + B`` and ``D`` seconds behind the newest one are
released: each has at least ``D - B`` seconds of data after it and ``D`` before it inside the
window, far more than the filter's memory (a few corner periods), so the window's ends do not
reach the outputs. Each block is computed every ``B`` seconds over the window ending at the
newest sample and covers the ``B`` seconds starting ``D`` behind it: each output has ``D + B``
seconds of data before it and at least ``D - B`` after it, far more than the filter's memory
(a few corner periods), so the window's ends do not reach it. The outputs are then released
one by one, each when it is exactly ``D`` behind the newest sample (in samples), stamped with
its own input time; the first once a whole window has been seen.

A lever-arm position p(t) and velocity dp/dt (ENU, the head relative to the IMU) are high-passed
by the same H and added: X += P H, V += DP H, as the real-time filter does.

Numpy only (scipy.fft for the transforms).
"""
from collections import deque

import numpy as np
from scipy import fft as _fft
from scipy.signal.windows import tukey

__all__ = ['DelayedMotion', 'zero_phase_gain', 'zero_phase_motion']


def zero_phase_gain(frequency, period, order=4):
    """H(f) = 1 / (1 + (f_c / f)^(2 order)), f_c = 1 / period; 0 at f = 0."""
    f = np.abs(np.asarray(frequency, dtype=float))
    out = np.zeros_like(f)
    nz = f > 0
    out[nz] = 1.0 / (1.0 + (1.0 / (period * f[nz])) ** (2 * order))
    return out


def _integrators(f, highpass_period_s, heave_highpass_period_s, order):
    """Per frequency f (rfft bins) and component (east, north, up): the high-pass H and the
    factors taking A(f) to X(f) = -A H / (2 pi f)^2 and V(f) = A H / (i 2 pi f) (0 at f = 0)."""
    H = np.stack([zero_phase_gain(f, highpass_period_s, order)] * 2
                 + [zero_phase_gain(f, heave_highpass_period_s, order)], axis=1)
    om = 2.0 * np.pi * f[:, None]
    inv = np.zeros_like(om)
    inv[1:] = 1.0 / om[1:]
    return H, -H * inv ** 2, -1j * H * inv


def zero_phase_motion(acceleration, fs, highpass_period_s=35.0, heave_highpass_period_s=70.0,
                      order=4, position=None, velocity=None, taper=0.2):
    """Displacement and velocity (n, 3) of a whole record of ENU acceleration (n, 3) at ``fs``.

    The horizontal components use the corner period ``highpass_period_s``, the vertical one
    ``heave_highpass_period_s``. ``position``/``velocity`` (n, 3): a lever-arm motion added
    after the same high-pass. The record's mean is removed and its ends tapered (``taper``:
    the Tukey fraction), so its first and last few corner periods are not trustworthy.
    """
    a = np.asarray(acceleration, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f'acceleration must be (n, 3), got {a.shape}')
    n = a.shape[0]
    if n < 4:
        raise ValueError('at least 4 samples are needed')
    w = tukey(n, taper)[:, None]
    nfft = _fft.next_fast_len(2 * n, real=True)
    H, to_x, to_v = _integrators(_fft.rfftfreq(nfft, 1.0 / fs), highpass_period_s,
                                 heave_highpass_period_s, order)
    A = _fft.rfft((a - a.mean(axis=0)) * w, nfft, axis=0)
    X = A * to_x
    V = A * to_v
    if position is not None:
        p = np.asarray(position, dtype=float)
        X = X + _fft.rfft((p - p.mean(axis=0)) * w, nfft, axis=0) * H
    if velocity is not None:
        dp = np.asarray(velocity, dtype=float)
        V = V + _fft.rfft((dp - dp.mean(axis=0)) * w, nfft, axis=0) * H
    x = _fft.irfft(X, nfft, axis=0)[:n]
    v = _fft.irfft(V, nfft, axis=0)[:n]
    return x, v


class DelayedMotion:
    """Fixed-delay zero-phase motion of a stream of acceleration samples (see the module).

    ``fs`` the sample rate (Hz); ``delay_s`` D; ``block_s`` B (<= D / 2); corner periods as
    in `zero_phase_motion`; ``output_every``: release every n-th sample only (the others
    are still used). `push` one sample at a time, `pop` what is ready.

    Above ``max_rate_hz`` (50 Hz) the samples are averaged in groups of m = floor(fs /
    max_rate_hz) before the transforms (waves have no energy near 25 Hz; a 1 kHz IMU then costs
    what a 50 Hz one does), and the outputs are interpolated linearly from the group times to
    their own sample times (a relative error of (omega / rate)^2 / 8: 1e-4 for a 4 s wave at
    50 Hz). D and B are rounded to whole groups.
    """

    def __init__(self, fs, delay_s=180.0, block_s=30.0, highpass_period_s=35.0,
                 heave_highpass_period_s=70.0, order=4, output_every=1, max_rate_hz=50.0):
        if not fs > 0:
            raise ValueError('fs must be positive')
        if not delay_s > 0 or not block_s > 0 or not 2 * block_s <= delay_s:
            raise ValueError('need delay_s > 0 and 0 < block_s <= delay_s / 2')
        if not (isinstance(output_every, int) and output_every >= 1):
            raise ValueError('output_every must be an integer >= 1')
        if not max_rate_hz > 0:
            raise ValueError('max_rate_hz must be positive')
        self.fs = float(fs)
        self.delay_s = float(delay_s)
        self.block_s = float(block_s)
        self.highpass_period_s = float(highpass_period_s)
        self.heave_highpass_period_s = float(heave_highpass_period_s)
        self.order = int(order)
        self.output_every = output_every
        m = self.group = max(1, int(self.fs // max_rate_hz))
        self.n_delay = m * max(1, int(round(self.delay_s * self.fs / m)))
        self.n_block = m * max(1, int(round(self.block_s * self.fs / m)))
        self.n_window = 2 * self.n_delay + self.n_block
        nd = self.n_window // m  # rows of the averaged window
        nfft = _fft.next_fast_len(2 * nd, real=True)
        self._nfft = nfft
        self._H, self._to_x, self._to_v = _integrators(
            _fft.rfftfreq(nfft, m / self.fs), self.highpass_period_s, self.heave_highpass_period_s,
            self.order)
        self._taper = tukey(nd, 0.2)[:, None]
        self.reset()

    def reset(self):
        """Forget everything (e.g. after the attitude filter restarts)."""
        nd = self.n_window // self.group
        self._t = np.empty(self.n_window)  # every sample's time (the outputs are stamped with them)
        self._td = np.empty(nd)             # the group times, and the group means:
        self._a = np.empty((nd, 3))
        self._p = np.zeros((nd, 3))
        self._dp = np.zeros((nd, 3))
        self._lever = False
        self._n = 0                # samples in the window's arrays
        self._new_t, self._new_a, self._new_p, self._new_dp = [], [], [], []  # not yet in them
        self._count = 0            # samples pushed since the reset (for output_every)
        self._first_index = 0      # push count of the window's first sample
        self._computed = deque()   # (push index, t, displacement, velocity) not yet released

    def push(self, t, acceleration, position=None, velocity=None):
        """Add one sample: time (s), gravity-free ENU acceleration (3,) at the IMU, and the
        lever arm's ENU position and velocity (3,) if there is one. (Kept in lists, moved
        into the window's arrays when a block is computed.)"""
        self._new_t.append(t)
        self._new_a.append(acceleration)
        if position is not None or self._lever:
            if not self._lever:  # the first lever-arm sample: zeros for the samples before it
                self._lever = True
                self._new_p = [(0.0, 0.0, 0.0)] * (len(self._new_t) - 1)
                self._new_dp = list(self._new_p)
            self._new_p.append((0.0, 0.0, 0.0) if position is None else position)
            self._new_dp.append((0.0, 0.0, 0.0) if velocity is None else velocity)
        self._count += 1
        if self._n + len(self._new_t) >= self.n_window and len(self._new_t) >= self.n_block:
            self._compute_block()

    def pop(self):
        """The samples released since the last call (each ``delay_s`` behind the newest
        sample): a list of (t, displacement (3,), velocity (3,))."""
        q = self._computed
        if not q or q[0][0] > self._count - 1 - self.n_delay:
            return []
        last = self._count - 1 - self.n_delay
        out = []
        while q and q[0][0] <= last:
            out.append(q.popleft()[1:])
        return out

    def _take_new(self):
        """Move the samples pushed since the last block into the window's arrays, averaged
        in groups (the oldest ones beyond the window dropped). Blocks and windows are whole
        groups, so the groups never straddle two blocks."""
        m = self.group
        k = len(self._new_t)
        keep = min(self._n, self.n_window - k)  # samples kept from before
        drop = self._n - keep
        t_new = np.asarray(self._new_t, dtype=float)
        if drop:
            self._t[:keep] = self._t[drop:self._n]
        self._t[keep:keep + k] = t_new
        groups = [(self._td, t_new)]
        groups.append((self._a, np.asarray(self._new_a, dtype=float)))
        if self._lever:
            groups += [(self._p, np.asarray(self._new_p, dtype=float)),
                       (self._dp, np.asarray(self._new_dp, dtype=float))]
        gk, gkeep, gdrop = k // m, keep // m, drop // m
        for buf, new in groups:
            if gdrop:
                buf[:gkeep] = buf[gdrop:gdrop + gkeep]
            buf[gkeep:gkeep + gk] = new.reshape((gk, m) + new.shape[1:]).mean(axis=1) if m > 1 else new
        self._n = keep + k
        self._first_index += drop
        self._new_t, self._new_a, self._new_p, self._new_dp = [], [], [], []

    def _compute_block(self):
        self._take_new()
        m = self.group
        nd = self.n_window // m
        w = self._taper
        a = self._a[:nd]
        A = _fft.rfft((a - a.mean(axis=0)) * w, self._nfft, axis=0)
        X = A * self._to_x
        V = A * self._to_v
        if self._lever:
            p, dp = self._p[:nd], self._dp[:nd]
            X += _fft.rfft((p - p.mean(axis=0)) * w, self._nfft, axis=0) * self._H
            V += _fft.rfft((dp - dp.mean(axis=0)) * w, self._nfft, axis=0) * self._H
        # samples [n - D, n - D + B): D + B before them, at least D - B after them
        n = self.n_window
        lo, hi = n - self.n_delay, n - self.n_delay + self.n_block
        glo, ghi = max(lo // m - 2, 0), min(hi // m + 2, nd)  # the groups around them
        x = _fft.irfft(X, self._nfft, axis=0)[glo:ghi]
        v = _fft.irfft(V, self._nfft, axis=0)[glo:ghi]
        first = self._first_index + lo
        k0 = (-first) % self.output_every
        rows = np.arange(lo + k0, hi, self.output_every)
        t = self._t[rows]
        if m > 1:
            td = self._td[glo:ghi]
            x = np.stack([np.interp(t, td, x[:, j]) for j in range(3)], axis=1)
            v = np.stack([np.interp(t, td, v[:, j]) for j in range(3)], axis=1)
        else:
            x, v = x[rows - glo], v[rows - glo]
        self._computed.extend((first + int(r - lo), float(tr), xr, vr)
                              for r, tr, xr, vr in zip(rows.tolist(), t, x, v))
