"""The measuring platform: depth, motion, tilt response and propulsion (sections 3, 5).

Tilt responses (section 3.2, eq. 22), relative to the kinematic wave slope at the
platform s = ak Fs(z0) cos(phi) k_hat (the tilt of the vertical material line, eq. 21;
the sea-surface slope at z0 = 0):

- ``'none'``: the platform stays upright;
- ``'hydrostatic'``: the axis follows the local effective gravity, i.e. the normal to
  the isobar through the platform: tilt -ak Fp(z0) (gamma = -1 in deep water, eq. 20);
- ``'inertial'``: the axis follows the platform's own vertical material line. For a
  drifting platform that is eq. (21) (gamma = +1); a self-propelled platform is tilted
  by the shear it meets at the encounter frequency and its tilt is gamma_p times larger
  (docs/derivations.md);
- a number gamma (complex allowed): tilt = gamma * s in the engineering convention of
  a transfer function, x(t) = Re[X e^{+i omega t}] -> Re[gamma X e^{+i omega t}], so
  arg(gamma) > 0 means the tilt leads the slope (the convention of a cross-spectral
  estimate H = S_xy / S_xx).

Propulsion: a constant through-the-water velocity ``propulsion`` (m/s) along the
heading, the platform keeping to the isobaric surface through its depth (eqs. 57-61),
or, with ``isobaric=False``, the unconstrained motion of Amador et al. (2017) that the
paper criticises. In finite depth below the surface the isobar through the platform's depth,
z0 + a Fp(z0) sin(phi), and the material surface through it, z0 + a Fs(z0) sin(phi) (eq. 61
with eq. 66), differ: ``vertical_path`` says which one the platform follows (`VERTICAL_PATHS`,
docs/derivations.md "The vertical path"). A manoeuvring platform (simulator only) carries a
`wavebias_ros.manoeuvres.Track`: its heading and speed through the water then change
with time, and ``heading`` / ``propulsion`` are the track's values at t = 0.
"""
from dataclasses import dataclass

import numpy as np

from .directions import heading_to_yaw
from .manoeuvres import Track

TILT_MODES = ('none', 'hydrostatic', 'inertial')
# 'material': the material surface through the platform's depth (a free-drifting neutrally
# buoyant float; a propelled platform as the paper's eq. 61 with eq. 66); 'isobar': the isobar
# through it (a vehicle holding its depth on a pressure sensor, a float ballasted to an isobar)
VERTICAL_PATHS = ('material', 'isobar')


def check_vertical_path(vertical_path):
    """``vertical_path`` if it is one of `VERTICAL_PATHS`, else ValueError naming it."""
    if not (isinstance(vertical_path, str) and vertical_path in VERTICAL_PATHS):
        raise ValueError(f'vertical_path must be one of {VERTICAL_PATHS}, not {vertical_path!r}')
    return vertical_path


def describe_vertical_path(vertical_path):
    """One line naming the surface through its depth a platform follows, for the nodes' start-up log.

    >>> describe_vertical_path('isobar')
    "the isobar through the platform's depth, z0 + a Fp(z0) sin(phi)"
    """
    if check_vertical_path(vertical_path) == 'isobar':
        return "the isobar through the platform's depth, z0 + a Fp(z0) sin(phi)"
    return "the material surface through the platform's depth, z0 + a Fs(z0) sin(phi)"


def parse_tilt(tilt):
    """Return a tilt mode string or a complex gamma; raise ValueError naming bad input."""
    if isinstance(tilt, str):
        t = tilt.strip().lower()
        if t in TILT_MODES:
            return t
        try:
            return complex(t.replace('i', 'j'))
        except ValueError:
            raise ValueError(f"tilt must be one of {TILT_MODES} or a number (gamma), not {tilt!r}")
    g = complex(tilt)
    if not np.isfinite(g.real) or not np.isfinite(g.imag):
        raise ValueError('tilt response gamma must be finite')
    return g


def nominal_gamma(tilt):
    """The tilt response of a mode or number as a complex gamma (eq. 22): 'hydrostatic' -1,
    'inertial' +1, 'none' 0 (deep-water values; a number as it is)."""
    g = parse_tilt(tilt) if isinstance(tilt, str) else tilt
    if isinstance(g, str):
        return {'hydrostatic': -1.0 + 0j, 'inertial': 1.0 + 0j, 'none': 0j}[g]
    return complex(g)


@dataclass
class Platform:
    """A quasi-Lagrangian platform.

    depth: nominal depth of the ADCP head (m, positive down; 0 at the surface);
    tilt: a mode of `TILT_MODES` or gamma; motion: 'lagrangian' (follows the orbital
    motion at its depth, plus propulsion) or 'fixed'; propulsion: through-the-water
    speed along the heading (m/s); heading: compass heading of body x (deg clockwise
    from North); isobaric: keep to the isobaric surface when propelled (eqs. 57-61);
    track: an optional `wavebias_ros.manoeuvres.Track` (time-varying heading and speed;
    ``heading`` and ``propulsion`` are then set to its values at t = 0, overriding any given;
    the simulator follows the track, while `bias_kernels.predict` sees the t = 0 values: use
    `scenarios.quasi_static_predictions` for a manoeuvring platform's bias);
    vertical_path: the surface through its depth that an isobaric platform keeps to,
    'material' (z0 + a Fs(z0) sin(phi), moving through the water vertically at
    w_p = (u_p . k_hat) a k Fs(z0) cos(phi), eq. 57: not at all when drifting) or
    'isobar' (z0 + a Fp(z0) sin(phi), w_p = a (omega Fs(z0) - omega_e Fp(z0)) cos(phi), which
    is not zero even when drifting: a float that actively holds its isobar). The two coincide
    in deep water and at the surface. 'isobar' needs ``isobaric=True``, a moving platform and no
    track (the manoeuvring simulator has only the material path).

    >>> Platform(depth=10.0, propulsion=1.5, vertical_path='isobar').vertical_path
    'isobar'
    """
    depth: float = 0.0
    tilt: object = 'none'
    motion: str = 'lagrangian'
    propulsion: float = 0.0
    heading: float = 0.0
    isobaric: bool = True
    track: object = None
    vertical_path: str = 'material'

    def __post_init__(self):
        if self.track is not None:
            if not isinstance(self.track, Track):
                raise TypeError(f'track must be a wavebias_ros.manoeuvres.Track, not {type(self.track).__name__}')
            if self.motion == 'fixed':
                raise ValueError('a fixed platform cannot follow a track')
            self.heading = float(self.track.heading(0.0))
            self.propulsion = float(self.track.speed(0.0))
        if not np.isfinite(self.depth) or self.depth < 0:
            raise ValueError(f'platform depth must be >= 0 m (positive down), not {self.depth}')
        self.tilt = parse_tilt(self.tilt)
        if self.motion not in ('lagrangian', 'fixed'):
            raise ValueError(f"motion must be 'lagrangian' or 'fixed', not {self.motion!r}")
        if not np.isfinite(self.propulsion) or not np.isfinite(self.heading):
            raise ValueError('propulsion and heading must be finite')
        if self.motion == 'fixed' and self.propulsion != 0.0:
            raise ValueError('a fixed platform cannot be propelled')
        check_vertical_path(self.vertical_path)
        if self.vertical_path == 'isobar':
            if not self.isobaric:
                raise ValueError("vertical_path='isobar' needs isobaric=True (a platform that crosses the "
                                 "isobars does not follow one)")
            if self.motion == 'fixed':
                raise ValueError("vertical_path='isobar' needs a moving platform (a fixed one follows no surface)")
            if self.track is not None:
                raise ValueError("vertical_path='isobar' is not available with a track (the manoeuvring "
                                 "simulator has only the material path)")

    @property
    def z0(self):
        """Nominal height of the head (m, positive up)."""
        return -float(self.depth)

    @property
    def yaw(self):
        """REP-103 yaw of body x (rad)."""
        return float(heading_to_yaw(self.heading))

    @property
    def forward(self):
        """ENU unit vector (2,) of body x."""
        return np.array([np.cos(self.yaw), np.sin(self.yaw)])

    @property
    def propulsion_vector(self):
        """Through-the-water velocity (2,) ENU (m/s) (at t = 0 for a manoeuvring platform)."""
        return self.propulsion * self.forward

    @property
    def manoeuvring(self):
        """True when the platform follows a `Track` (its heading or speed change with time)."""
        return self.track is not None

    def yaw_at(self, t):
        """REP-103 yaw of body x (rad) at times t (any shape)."""
        if self.track is None:
            return np.full(np.shape(t), self.yaw)
        return self.track.yaw(t)

    def propulsion_at(self, t):
        """Through-the-water velocity (..., 2) ENU (m/s) at times t."""
        if self.track is None:
            return np.broadcast_to(self.propulsion_vector, np.shape(t) + (2,)).copy()
        return self.track.velocity(t)


def encounter_factor(omega, k, k_hat, propulsion_vector):
    """gamma_p = omega / (omega - k . u_p) = c_ph / (c_ph - u_p) (eq. 62) per component.

    Raises ValueError where the platform rides a wave (u_p . k_hat = c_ph).
    """
    up_k = np.asarray(k_hat) @ np.asarray(propulsion_vector, dtype=float)
    omega_e = omega - k * up_k
    if np.any(np.abs(omega_e) <= 1e-6 * omega):
        raise ValueError('the propulsion speed along a wave equals its phase speed (u_p = c_ph): '
                         'the platform rides the wave and the biases are singular (eq. 62)')
    return omega / omega_e, up_k


def describe_tilt_law(tilt, finite_depth=False):
    """One line naming the tilt law a setting assumes (docs/derivations.md sections 5, 6), for
    ``wavebias bias`` and the correction node's start-up log.

    >>> describe_tilt_law('hydrostatic')[:40]
    'hydrostatic (isobar law): the axis follo'
    """
    g = parse_tilt(tilt) if isinstance(tilt, str) else complex(tilt)
    if g == 'none':
        return 'none: the axis stays vertical'
    if g == 'hydrostatic':
        text = ('hydrostatic (isobar law): the axis follows the local effective gravity, the normal to '
                'the isobar through the head, tilt = -ak Fp(z0) cos(phi), gamma_e = -1 at any speed')
        if finite_depth:
            text += ('; in finite depth the material-surface normal (gamma = -1, slope ak Fs(z0)) '
                     'differs by Fp/Fs')
        return text
    if g == 'inertial':
        return ('inertial (shear law): the axis is turned by the orbital shear where the platform is, '
                'tilt = gamma_p ak Fs(z0) cos(phi) (the material line when drifting)')
    if g == -1:
        return ('gamma = -1 (material-surface law): the axis follows the normal to the material surface '
                'through the head, tilt = -ak Fs(z0) cos(phi) (the isobar law, hydrostatic, in deep water '
                'and at the surface)')
    txt = f'{g.real:g}' if g.imag == 0 else f'{g.real:g}{g.imag:+g}j'
    return (f'gamma = {txt}: a measured response relative to the material slope ak Fs(z0) cos(phi) '
            '(engineering convention, arg > 0 leads)')
