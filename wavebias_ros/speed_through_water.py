"""The platform's speed through the water, measured by its own ADCP (docs/correction.md).

A moving platform's ADCP measures the water relative to itself. With the wave bias removed
(the bias-corrected profile), the mean relative velocity of a cell at height z is

    v_rel(z) = u_E(z) - u_E(z0) - u_p,

u_E the Eulerian mean current, z0 the platform's height and u_p its velocity through the
water (the quantity the encounter correction, eq. 62, and the bias prediction need). At the
platform's own height the current terms cancel, so

    u_p = -v_rel(z0):

the bias-corrected relative profile of the first good cells (the "reference layer"),
averaged over many wave periods and extrapolated to z0 by a straight line in z, gives the
speed through the water without knowing the current. A plain mean of the reference layer
instead of the extrapolation would carry the current shear between z0 and the layer,
u_E(z_ref) - u_E(z0) (5 cm/s for the asv_down scenario's current between 0.3 m and 3.5 m),
into u_p. GPS minus the current is the same measurement (the current at the layer is GPS +
v_rel) and needs a GPS; this one needs only the profiles. The projection on the mean heading
is the propulsion along the body x axis that `bias_correction.PlatformState` takes; the
across-heading part (a side slip, or current shear the line does not follow) is kept as a
check.

The wave bias that the bias correction removes depends on u_p itself (through the spectrum's
encounter correction and the prediction), so the estimate is a fixed point; the bias is a
few percent of u_p, so one pass over a window already converges (the correction node feeds
each window's estimate into the next predictions).

Example
-------
>>> import numpy as np
>>> from wavebias_ros.speed_through_water import SpeedThroughWater
>>> est = SpeedThroughWater(window_s=100.0, n_cells=4)
>>> z = -0.3 - np.arange(2.0, 8.0)                      # cells below a head at 0.3 m
>>> shear = 0.1 * np.exp(z / 12.0) - 0.1 * np.exp(-0.3 / 12.0)
>>> fwd = np.array([0.0, 1.0])                          # heading north at 0.8 m/s
>>> for k in range(200):
...     v = np.stack([shear, shear - 0.8], 1)          # u_E(z) - u_E(z0) - u_p
...     _ = est.add(k * 1.0, z, v, np.ones(6, bool), fwd, -0.3)
>>> round(est.speed(), 2)
0.8
"""
from collections import deque
import math

import numpy as np


class SpeedThroughWater:
    """Running estimate of u_p from the bias-corrected relative profiles (module docstring).

    ``add(t, z, v, valid, forward, z0)`` takes one ping: cell heights z (m, up), the relative
    velocity v (nc, 2 or 3; ENU m/s, bias-corrected), its validity, the body x axis
    ``forward`` (east, north unit vector) and the platform's height z0. The first
    ``n_cells`` valid cells nearest the platform form the reference layer. Pings older than
    ``window_s`` before the newest are forgotten. ``estimate()`` returns a dict (speed along
    the heading, across it, its standard error from the scatter of ``blocks`` sub-window
    means, the number of pings) or None with fewer than ``min_pings`` pings.
    """

    def __init__(self, window_s=300.0, n_cells=4, min_pings=30, blocks=5):
        if not window_s > 0:
            raise ValueError('window_s must be positive')
        if int(n_cells) < 1:
            raise ValueError('n_cells must be at least 1')
        self.window_s = float(window_s)
        self.n_cells = int(n_cells)
        self.min_pings = max(2, int(min_pings))
        self.blocks = max(2, int(blocks))
        self._pings = deque()  # (t, v at z0 (2,), forward (2,))

    def add(self, t, z, v, valid, forward, z0):
        """One ping; returns True if it had a usable reference layer."""
        z = np.asarray(z, dtype=float)
        v = np.asarray(v, dtype=float)[:, :2]
        ok = np.asarray(valid, bool) & np.isfinite(z) & np.all(np.isfinite(v), axis=1)
        fwd = np.asarray(forward, dtype=float)[:2]
        if not (math.isfinite(float(t)) and math.isfinite(float(z0)) and np.all(np.isfinite(fwd))):
            return False
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return False
        idx = idx[np.argsort(np.abs(z[idx] - z0))][:self.n_cells]
        self._pings.append((float(t), z[idx], v[idx], fwd / max(np.hypot(*fwd), 1e-12), float(z0)))
        while self._pings and self._pings[0][0] < float(t) - self.window_s:
            self._pings.popleft()
        return True

    def __len__(self):
        return len(self._pings)

    def _at_platform(self, pings):
        """The window mean relative velocity extrapolated to the platform's height, (2,):
        a straight line in z through the per-cell means (least squares), the plain mean when
        the layer has one height."""
        z = np.concatenate([p[1] - p[4] for p in pings])  # height above the platform
        v = np.concatenate([p[2] for p in pings])
        if np.ptp(z) < 1e-6:
            return v.mean(axis=0)
        A = np.stack([np.ones_like(z), z], 1)
        coef, *_ = np.linalg.lstsq(A, v, rcond=None)
        return coef[0]

    def estimate(self):
        if len(self._pings) < self.min_pings:
            return None
        pings = list(self._pings)
        fwd = np.mean([p[3] for p in pings], axis=0)
        fwd = fwd / max(np.hypot(*fwd), 1e-12)
        across = np.array([fwd[1], -fwd[0]])
        u_p = -self._at_platform(pings)
        parts = [q for q in np.array_split(np.arange(len(pings)), self.blocks) if q.size >= 2]
        block = np.array([-self._at_platform([pings[i] for i in q]) @ fwd for q in parts])
        std = float(np.std(block, ddof=1) / math.sqrt(block.size)) if block.size > 1 else math.nan
        return dict(speed=float(u_p @ fwd), across=float(u_p @ across), std=std, pings=len(pings),
                    velocity=u_p)

    def speed(self):
        """The speed through the water along the heading (m/s), or NaN."""
        e = self.estimate()
        return math.nan if e is None else e['speed']

    def propulsion(self):
        """`propulsion_from_estimate` of the current estimate, or None without one."""
        e = self.estimate()
        return None if e is None else propulsion_from_estimate(e)


def propulsion_from_estimate(estimate):
    """The propulsion the bias prediction takes from an estimate (``propulsion_source:
    measured``): the speed along the heading rounded to 1 mm/s, so that the predictor's cache
    sees few distinct states.

    >>> propulsion_from_estimate({'speed': 0.41237})
    0.412
    """
    return round(estimate['speed'], 3)
