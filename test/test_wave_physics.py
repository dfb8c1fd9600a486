"""Dispersion, directions, orbital kinematics and Stokes drift (sections 2.1, 3.2, 6, 7)."""
import numpy as np
import pytest

from wavebias_ros import biases, dispersion, stokes_drift
from wavebias_ros.directions import (direction_from_vector, heading_to_yaw, propagation_vector,
                                     yaw_to_heading)
from wavebias_ros.spectra import DirectionalSpectrum, jonswap
from wavebias_ros.wave_kinematics import WaveField, depth_profiles

G = dispersion.GRAVITY


@pytest.mark.parametrize('kh', [1e-4, 1e-2, 0.3, 1.0, 3.0, 30.0, 300.0])
def test_dispersion_solves_finite_depth_for_any_kh(kh):
    H = 10.0
    k_true = kh / H
    omega = np.sqrt(G * k_true * np.tanh(k_true * H))
    k = dispersion.wavenumber(omega, H)
    assert k == pytest.approx(k_true, rel=1e-12)
    assert dispersion.frequency(k, H) == pytest.approx(omega, rel=1e-12)


def test_dispersion_limits():
    omega = np.array([0.3, 1.0, 3.0])
    assert np.allclose(dispersion.wavenumber(omega), omega ** 2 / G)
    # deep limit of the finite-depth solution and the shallow limit c = sqrt(gH)
    assert np.allclose(dispersion.wavenumber(omega, 1e4), omega ** 2 / G, rtol=1e-12)
    H = 0.5
    w = 0.01
    assert dispersion.phase_speed(w, H) == pytest.approx(np.sqrt(G * H), rel=1e-4)
    assert dispersion.group_speed(w, H) == pytest.approx(np.sqrt(G * H), rel=1e-4)
    assert dispersion.group_speed(1.0) == pytest.approx(0.5 * dispersion.phase_speed(1.0))
    with pytest.raises(ValueError):
        dispersion.wavenumber(1.0, -3.0)


def test_ndbc_direction_convention():
    # footnote 3: coming from theta -> k_hat = (-sin theta, -cos theta)
    assert np.allclose(propagation_vector(0.0), [0, -1])  # from North, travels South
    assert np.allclose(propagation_vector(90.0), [-1, 0])  # from East, travels West
    assert np.allclose(propagation_vector(270.0), [1, 0])  # from West, travels East
    for th in np.arange(0, 360, 15.0):
        e = propagation_vector(th)
        assert direction_from_vector(*e) == pytest.approx(th % 360, abs=1e-9)
    assert heading_to_yaw(0.0) == pytest.approx(np.pi / 2)  # North-facing = yaw 90 deg ENU
    assert yaw_to_heading(0.0) == pytest.approx(90.0)  # East-facing


def test_orbital_motion_is_consistent():
    f = WaveField([0.5, 0.2], [0.8, 1.3], [270.0, 200.0], [0.1, 2.0])
    t = np.linspace(0, 20, 2001)
    x0 = np.zeros((t.size, 2))
    z0 = np.full(t.size, -3.0)
    disp = f.displacement(x0, z0, t)
    vel = f.velocity(x0, z0, t)
    acc = f.acceleration(x0, z0, t)
    dt = t[1] - t[0]
    assert np.allclose(np.gradient(disp, dt, axis=0)[5:-5], vel[5:-5], atol=1e-4)
    assert np.allclose(np.gradient(vel, dt, axis=0)[5:-5], acc[5:-5], atol=1e-4)
    # surface elevation equals the vertical displacement of a surface particle (eq. 2)
    assert np.allclose(f.surface_elevation(x0, t), f.displacement(x0, np.zeros(t.size), t)[:, 2])


def test_effective_gravity_and_material_line_are_mirror_images():
    """Eqs. (19)-(21): -G and M are symmetric about the vertical and 180 deg out of phase."""
    f = WaveField.monochromatic(1.0, 8.0)
    t = np.linspace(0, 8, 33)
    x0 = np.zeros((t.size, 2))
    z0 = np.full(t.size, -5.0)
    up = -f.effective_gravity(x0, z0, t)
    m = f.material_line(x0, z0, t)
    ak = f.steepness[0] * np.exp(f.k[0] * -5.0)
    phi = f.phase_at(x0, t)[:, 0]
    assert np.allclose(up[:, 0], -ak * np.cos(phi))  # eq. (20), horizontal part
    assert np.allclose(m[:, 0], ak * np.cos(phi))  # eq. (21), horizontal part
    assert np.allclose(up[:, 0], -m[:, 0])


def test_finite_depth_profiles_tend_to_deep_water():
    k, z = 0.2, np.linspace(-10, 0, 11)
    fc, fs, fp = depth_profiles(k, z, 500.0)
    assert np.allclose(fc, np.exp(k * z)) and np.allclose(fs, np.exp(k * z)) and np.allclose(fp, np.exp(k * z))
    fc, fs, fp = depth_profiles(k, z, 15.0)
    H = 15.0
    assert np.allclose(fc, np.cosh(k * (z + H)) / np.sinh(k * H))
    assert np.allclose(fs, np.sinh(k * (z + H)) / np.sinh(k * H))
    assert np.allclose(fp, np.cosh(k * (z + H)) / np.cosh(k * H))


def test_stokes_drift_monochromatic_deep_and_finite():
    a, omega = 1.0, 2 * np.pi / 8
    k = omega ** 2 / G
    z = np.linspace(-20, 0, 9)
    assert np.allclose(stokes_drift.monochromatic(a, omega, z), a ** 2 * omega * k * np.exp(2 * k * z))  # eq. (8)
    H = 12.0
    kk = dispersion.wavenumber(omega, H)
    expect = a ** 2 * omega * kk * np.cosh(2 * kk * (z[z > -H] + H)) / (2 * np.sinh(kk * H) ** 2)
    assert np.allclose(stokes_drift.monochromatic(a, omega, z[z > -H], H), expect)
    # (67) at z1 = z0 is the finite-depth Stokes drift, and tends to (13) as kH -> inf
    assert np.allclose(biases.motion_absolute_finite_depth(a, omega, kk, z[z > -H], z[z > -H], H), expect)


def test_motion_bias_finite_depth_tends_to_deep_water():
    """Eq. (67) -> eq. (13) as kH -> infinity."""
    a, omega = 0.7, 1.0
    k = omega ** 2 / G
    z0, z1 = -2.0, np.linspace(-30, -2, 8)
    deep = biases.motion_absolute(a, omega, k, z0, z1)
    errs = []
    for kh in (1.0, 3.0, 10.0, 30.0):
        H = kh / k
        kk = dispersion.wavenumber(omega, H)
        errs.append(np.abs(biases.motion_absolute_finite_depth(a, omega, kk, z0, z1, H) - deep).max())
    assert all(e2 < e1 for e1, e2 in zip(errs, errs[1:]))
    assert errs[-1] < 1e-10 * deep.max()


def test_spectral_stokes_drift_eq72_equals_discrete_sum():
    f = np.linspace(0.04, 0.5, 120)
    spec = DirectionalSpectrum.from_frequency_spectrum(f, jonswap(f, 2.0, 9.0), 240.0, 25.0, 36)
    assert spec.hs() == pytest.approx(2.0, rel=1e-2)
    z = np.array([0.0, -2.0, -10.0])
    continuous = spec.stokes_drift(z)
    field = spec.to_wavefield(rng=0)
    discrete = stokes_drift.profile(field, z)
    assert np.allclose(continuous, discrete, rtol=1e-10, atol=1e-15)
    # points downwind of the mean direction: waves from 240 deg travel towards 60 deg
    ang = np.rad2deg(np.arctan2(continuous[0, 0], continuous[0, 1]))
    assert ang == pytest.approx(60.0, abs=0.5)
    # a unidirectional spectrum of one narrow line reduces to eq. (8)
    line = DirectionalSpectrum([0.1], [270.0], [[0.5]])
    a = np.sqrt(2 * 0.5)
    om = 2 * np.pi * 0.1
    assert line.stokes_drift(0.0)[0] == pytest.approx(a ** 2 * om * om ** 2 / G)
