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
    f = _fft.rfftfreq(nfft, 1.0 / fs)
    H = np.stack([zero_phase_gain(f, highpass_period_s, order)] * 2
                 + [zero_phase_gain(f, heave_highpass_period_s, order)], axis=1)
    A = _fft.rfft((a - a.mean(axis=0)) * w, nfft, axis=0)
    om = 2.0 * np.pi * f[:, None]
    inv = np.zeros_like(om)
    inv[1:] = 1.0 / om[1:]
    X = -A * H * inv ** 2
    V = -1j * A * H * inv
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
    """

    def __init__(self, fs, delay_s=180.0, block_s=30.0, highpass_period_s=35.0,
                 heave_highpass_period_s=70.0, order=4, output_every=1):
        if not fs > 0:
            raise ValueError('fs must be positive')
        if not delay_s > 0 or not block_s > 0 or not 2 * block_s <= delay_s:
            raise ValueError('need delay_s > 0 and 0 < block_s <= delay_s / 2')
        if not (isinstance(output_every, int) and output_every >= 1):
            raise ValueError('output_every must be an integer >= 1')
        self.fs = float(fs)
        self.delay_s = float(delay_s)
        self.block_s = float(block_s)
        self.highpass_period_s = float(highpass_period_s)
        self.heave_highpass_period_s = float(heave_highpass_period_s)
        self.order = int(order)
        self.output_every = output_every
        self.n_delay = int(round(self.delay_s * self.fs))
        self.n_block = max(1, int(round(self.block_s * self.fs)))
        self.n_window = 2 * self.n_delay + self.n_block
        nfft = _fft.next_fast_len(2 * self.n_window, real=True)
        f = _fft.rfftfreq(nfft, 1.0 / self.fs)
        self._nfft = nfft
        self._H = np.stack([zero_phase_gain(f, self.highpass_period_s, self.order)] * 2
                           + [zero_phase_gain(f, self.heave_highpass_period_s, self.order)], axis=1)
        om = 2.0 * np.pi * f[:, None]
        inv = np.zeros_like(om)
        inv[1:] = 1.0 / om[1:]
        self._to_x = -self._H * inv ** 2      # A -> X
        self._to_v = -1j * self._H * inv      # A -> V
        self._taper = tukey(self.n_window, 0.2)[:, None]
        self.reset()

    def reset(self):
        """Forget everything (e.g. after the attitude filter restarts)."""
        cap = self.n_window
        self._t = np.empty(cap)
        self._a = np.empty((cap, 3))
        self._p = np.zeros((cap, 3))
        self._dp = np.zeros((cap, 3))
        self._lever = False
        self._n = 0                # samples in the window's arrays
        self._new_t, self._new_a, self._new_p, self._new_dp = [], [], [], []  # not yet in them
        self._count = 0            # samples pushed since the reset (for output_every)
        self._first_index = 0      # push count of buffer row 0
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
        """Move the samples pushed since the last block into the window's arrays (the oldest
        ones beyond the window dropped)."""
        k = len(self._new_t)
        keep = min(self._n, self.n_window - k)  # rows kept from before
        drop = self._n - keep
        bufs = [(self._t, self._new_t), (self._a, self._new_a)]
        if self._lever:
            bufs += [(self._p, self._new_p), (self._dp, self._new_dp)]
        for buf, new in bufs:
            if drop:
                buf[:keep] = buf[drop:self._n]
            buf[keep:keep + k] = np.asarray(new, dtype=float)
        self._n = keep + k
        self._first_index += drop
        self._new_t, self._new_a, self._new_p, self._new_dp = [], [], [], []

    def _compute_block(self):
        self._take_new()
        n = self.n_window
        w = self._taper
        a = self._a[:n]
        A = _fft.rfft((a - a.mean(axis=0)) * w, self._nfft, axis=0)
        X = A * self._to_x
        V = A * self._to_v
        if self._lever:
            p, dp = self._p[:n], self._dp[:n]
            X += _fft.rfft((p - p.mean(axis=0)) * w, self._nfft, axis=0) * self._H
            V += _fft.rfft((dp - dp.mean(axis=0)) * w, self._nfft, axis=0) * self._H
        # rows [n - D, n - D + B): D + B samples before them, at least D - B after them
        lo, hi = n - self.n_delay, n - self.n_delay + self.n_block
        x = _fft.irfft(X, self._nfft, axis=0)[lo:hi]
        v = _fft.irfft(V, self._nfft, axis=0)[lo:hi]
        first = self._first_index + lo
        k0 = (-first) % self.output_every
        t = self._t[lo:hi]
        self._computed.extend((first + k, float(t[k]), x[k].copy(), v[k].copy())
                              for k in range(k0, hi - lo, self.output_every))
