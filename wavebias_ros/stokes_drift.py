"""Stokes drift: monochromatic (eq. 8), finite depth (section 6), of a wave field (eq. 72, discrete).

The spectral form of eq. (72) over S(f, theta) is `spectra.DirectionalSpectrum.stokes_drift`.

All functions return the drift along the propagation direction (monochromatic) or
the ENU vector (east, north) for a wave field or a directional spectrum.
"""
import numpy as np

from .dispersion import GRAVITY, wavenumber
from .wave_kinematics import depth_profiles


def monochromatic(amplitude, omega, z, depth=None, g=GRAVITY):
    """Stokes drift U_S(z) = a^2 omega k e^{2kz} (eq. 8) of one wave; finite depth:

    U_S = a^2 omega k cosh 2k(z+H) / (2 sinh^2 kH)  (the substitution of section 6),

    which is (Fc^2 + Fs^2) / 2 times a^2 omega k.
    """
    k = wavenumber(omega, depth, g)
    fc, fs, _ = depth_profiles(k, z, depth)
    return np.asarray(amplitude) ** 2 * omega * k * 0.5 * (fc ** 2 + fs ** 2)


def surface(amplitude, omega, depth=None, g=GRAVITY):
    """Surface Stokes drift U_S0 (eq. 14; finite depth with the section 6 substitution)."""
    return monochromatic(amplitude, omega, 0.0, depth, g)


def profile(field, z):
    """Stokes drift vector (east, north) (m/s) of a `WaveField` at heights ``z``; shape z.shape + (2,).

    The sum over components of eq. (8) (finite depth: section 6), i.e. the discrete form
    of eq. (72).
    """
    z = np.asarray(z, dtype=float)
    fc, fs, _ = field.profiles(z)
    mag = field.amplitude ** 2 * field.omega * field.k * 0.5 * (fc ** 2 + fs ** 2)
    return (mag[..., None] * field.k_hat).sum(-2)

