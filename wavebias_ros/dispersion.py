"""Linear dispersion relation of surface gravity waves.

omega^2 = g k tanh(k H)  (finite depth; the paper's section 6), which tends to
omega^2 = g k            (deep water; section 2.1) as kH -> infinity.

A water depth of ``None`` or ``inf`` means deep water throughout the package.
"""
import numpy as np

GRAVITY = 9.81  # m s^-2, the value used throughout unless a caller passes another


def is_deep(depth):
    """True where ``depth`` stands for deep water (None or +inf)."""
    return depth is None or np.all(np.isinf(depth))


def wavenumber(omega, depth=None, g=GRAVITY):
    """Wavenumber k (rad/m) of a wave of radian frequency ``omega`` (rad/s).

    Solves omega^2 = g k tanh(kH) for any kH by Newton iteration on y = kH, started
    from Eckart's approximation; converges to machine precision in a few steps from
    the shallow (kH << 1) to the deep (kH >> 1) limit. ``omega`` may be an array.
    """
    omega = np.asarray(omega, dtype=float)
    if np.any(omega < 0) or not np.all(np.isfinite(omega)):
        raise ValueError('omega must be finite and non-negative')
    k_deep = omega ** 2 / g
    if is_deep(depth):
        return k_deep
    depth = float(depth)
    if depth <= 0:
        raise ValueError('water depth must be positive')
    x = k_deep * depth  # omega^2 H / g
    with np.errstate(divide='ignore', invalid='ignore'):
        # Eckart (1952): kH ~ x / sqrt(tanh(x)), within 5% everywhere
        y = np.where(x > 0, x / np.sqrt(np.tanh(np.maximum(x, 1e-300))), 0.0)
        for _ in range(30):
            t = np.tanh(y)
            f = y * t - x
            df = t + y * (1.0 - t * t)
            step = np.where(df > 0, f / np.where(df > 0, df, 1.0), 0.0)
            y = y - step
            if np.all(np.abs(step) <= 1e-14 * np.maximum(y, 1e-300)):
                break
    return y / depth


def frequency(k, depth=None, g=GRAVITY):
    """Radian frequency omega (rad/s) of wavenumber ``k`` (rad/m), the inverse of `wavenumber`."""
    k = np.asarray(k, dtype=float)
    if is_deep(depth):
        return np.sqrt(g * k)
    return np.sqrt(g * k * np.tanh(k * float(depth)))


def phase_speed(omega, depth=None, g=GRAVITY):
    """Phase speed c_ph = omega / k (m/s) (section 2.1)."""
    omega = np.asarray(omega, dtype=float)
    k = wavenumber(omega, depth, g)
    if np.any(omega <= 0):
        raise ValueError('phase speed needs a positive frequency')
    return omega / k


def group_speed(omega, depth=None, g=GRAVITY):
    """Group speed d(omega)/dk (m/s)."""
    omega = np.asarray(omega, dtype=float)
    k = wavenumber(omega, depth, g)
    c = omega / k
    if is_deep(depth):
        return 0.5 * c
    kh = k * float(depth)
    return 0.5 * c * (1.0 + 2.0 * kh / np.sinh(2.0 * kh))
