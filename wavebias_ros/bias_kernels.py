"""Phase-averaged wave-induced biases for any head, wave direction, depth and platform.

This is the second-order theory of sections 3-7 written once for the general case
(docs/derivations.md, section "General phase-averaged theory"): every first-order
quantity of a wave component is a complex amplitude X_hat with x(t) = Re[X_hat e^{i phi}],
phi = k . x - omega t (+ k . u_p t for a propelled platform), and every bias is a
phase average <x y> = Re[X_hat conj(Y_hat)] / 2 of a product of two of them:

- motion (eqs. 10-16, 44-48, 63-65): the platform's orbital excursion xi times the
  velocity gradient at each beam's sampling volume, minus the platform's own Stokes
  drift (relative velocity);
- sweeping (eqs. 25-28, 50-55): the tilt-driven excursion of each sampling volume,
  Delta = omega_tilt x d, times the velocity gradient there;
- frame rotation (eqs. 29-32, 49): the relative velocity seen along beams that rotate
  with the platform, processed with the nominal geometry. With attitude correction
  the estimate is rotated back with the true attitude; for a vector sampler that
  removes it exactly (Table 1), for a real ADCP the beams see different velocities and
  a residual remains (docs/derivations.md).

Beam velocities are combined with the head's own least-squares inverse, so 3-, 4- and
5-beam heads at any heading and any wave direction come out of the same lines; a
"vector" sampler is three orthogonal pseudo-beams sampling the same point on the axis.
Broadband seas are sums over components (eqs. 69-75): cross-component products average
to zero.
"""
from dataclasses import dataclass

import numpy as np

from .beam_geometry import ADCPHead
from .directions import rotation_z
from .platform import encounter_factor
from .wave_kinematics import WaveField, depth_profiles

_Z = np.array([0.0, 0.0, 1.0])


@dataclass
class BiasProfile:
    """Predicted mean biases per cell, ENU (m/s), each an (n_cells, 3) array (u, v, w).

    ``motion`` is relative to the platform (the platform's own Stokes drift
    ``platform_stokes`` removed); ``motion_absolute`` is not. ``rotation`` is the
    frame-rotation bias without attitude correction, or, when ``attitude_corrected``,
    what remains of it after correction. ``total`` = motion + sweep + rotation.
    """
    z: np.ndarray
    motion: np.ndarray
    sweep: np.ndarray
    rotation: np.ndarray
    motion_absolute: np.ndarray
    platform_stokes: np.ndarray
    attitude_corrected: bool
    # the wave-coherent frame-rotation bias without attitude correction (eqs. 29-31, 49; no
    # second-order rotation of the through-the-water velocity), also given when
    # ``attitude_corrected``: what the section-8 estimator measures (`profile_averaging`)
    rotation_uncorrected: np.ndarray = None

    @property
    def total(self):
        return self.motion + self.sweep + self.rotation


def _sampling_geometry(head, platform, vector):
    """ENU beam unit vectors (nb, 3), inverse (3, nb) and cell offsets (nb, nc, 3)."""
    R = rotation_z(platform.yaw)
    if vector:
        r = head.signed_ranges
        e = np.eye(3)
        offsets = np.zeros((3, r.size, 3))
        offsets[..., 2] = r[None, :]
        return e, np.eye(3), offsets
    e = head.beam_vectors @ R.T
    return e, np.linalg.pinv(e), head.cell_offsets() @ R.T


def tilt_amplitude(field, platform, gamma_p, fs0, fp0):
    """Complex tilt amplitude tau_hat (along k_hat) per component, in the e^{i phi} notation.

    tau(t) = Re[tau_hat e^{i phi}] is the horizontal displacement of the platform axis
    per unit height (eq. 22: V = tau + i); see `wavebias_ros.platform` for the modes.
    """
    ak = field.amplitude * field.k
    tilt = platform.tilt
    if platform.motion == 'fixed' or tilt == 'none':
        return np.zeros(len(field), complex)
    if tilt == 'hydrostatic':
        return -(ak * fp0).astype(complex)
    if tilt == 'inertial':
        return (gamma_p * ak * fs0).astype(complex)
    # engineering-convention transfer function -> conjugate in the e^{i phi} (e^{-i omega t}) notation
    return np.conj(complex(tilt)) * ak * fs0


def predict(field, platform, head, vector=False, attitude_corrected=False,
            sweep=True, rotation=True):
    """Mean wave-induced biases of ``head`` on ``platform`` in ``field`` (a `WaveField`).

    ``vector=True`` uses the ideal vector sampler on the axis instead of the beams.
    ``sweep`` / ``rotation`` switch the tilt effects as the model's switches do.
    ``platform.vertical_path`` ('material' or 'isobar') sets the platform's vertical excursion
    (a Fs(z0) or a Fp(z0)) and its through-the-water vertical velocity w_p; in finite depth it
    changes the motion bias, the platform's own Stokes drift and the frame rotation
    (docs/derivations.md, "The vertical path"). Returns a `BiasProfile`.

    >>> from wavebias_ros.beam_geometry import ADCPHead
    >>> from wavebias_ros.platform import Platform
    >>> f = WaveField([0.5], [2 * np.pi / 9.0], [270.0], depth=30.0)
    >>> head = ADCPHead(4, 20.0, 'down', np.arange(1, 18) * 1.0)
    >>> m = predict(f, Platform(depth=10.0, propulsion=1.5, heading=90.0), head).motion[0, 0]
    >>> i = predict(f, Platform(depth=10.0, propulsion=1.5, heading=90.0, vertical_path='isobar'), head).motion[0, 0]
    >>> round(float(i / m), 2)  # a depth-holding AUV at 10 m in 30 m of water, 9 s waves: 8 % more
    1.08
    """
    if not isinstance(field, WaveField):
        raise TypeError('field must be a WaveField')
    if not isinstance(head, ADCPHead):
        raise TypeError('head must be an ADCPHead')
    e, M, d = _sampling_geometry(head, platform, vector)
    z0 = platform.z0
    z1 = z0 + head.signed_ranges  # (nc,)
    nc = z1.size
    a, om, k, kh = field.amplitude, field.omega, field.k, field.k_hat
    H = field.depth

    zeros = np.zeros((nc, 3))
    if platform.motion == 'fixed':
        return BiasProfile(z1, zeros, zeros.copy(), zeros.copy(), zeros.copy(), np.zeros(3),
                           attitude_corrected)

    up = platform.propulsion_vector
    gamma_p, up_k = encounter_factor(om, k, kh, up)
    kh3 = np.concatenate([kh, np.zeros((len(field), 1))], axis=1)  # (n, 3)

    fc0, fs0, fp0 = depth_profiles(k, z0, H)
    fc1, fs1, _ = depth_profiles(k[:, None], z1[None, :], H)  # (n, nc)

    # platform excursion xi_hat (eqs. 3, 61): horizontal x gamma_p, vertical kept (isobaric) on the
    # surface through z0 it follows: the material surface a Fs(z0) (eq. 61 with eq. 66) or the isobar a Fp(z0)
    gz = np.ones_like(gamma_p) if platform.isobaric else gamma_p
    isobar_path = getattr(platform, 'vertical_path', 'material') == 'isobar'
    fz0 = fp0 if isobar_path else fs0
    xi = a[:, None] * (gamma_p * fc0)[:, None] * kh3 - 1j * (a * gz * fz0)[:, None] * _Z  # (n, 3)
    # through-the-water vertical velocity that keeps the platform on that surface (eq. 57):
    # w_p = d(xi_z)/dt - w(z0) = a (omega Fs(z0) - omega_e Fz(z0)) cos(phi); u_p . k a k Fs(z0) on the
    # material surface (omega_e = omega - k u_p . k_hat)
    if not platform.isobaric:
        w_p = np.zeros_like(a)
    elif isobar_path:
        w_p = a * (om * fs0 - (om - k * up_k) * fp0)
    else:
        w_p = up_k * a * k * fs0

    # phases of the sampling volumes relative to the platform: delta = k . d
    delta = np.einsum('nc,jmc->njm', k[:, None] * kh, d[..., :2])  # (n, nb, nc)
    ph = np.exp(1j * delta)
    amp = (a * om)[:, None, None] * ph  # (n, nb, nc)

    def field_terms(fc, fs):
        """Complex velocity u_hat and its gradient rows d/dx_l u_hat at the sampling volumes."""
        u = amp[..., None] * (-1j * fc[:, None, :, None] * kh3[:, None, None, :]
                              - fs[:, None, :, None] * _Z)  # (n, nb, nc, 3)
        dudh = 1j * (k[:, None] * kh)[:, None, None, :, None] * u[..., None, :]  # (n,nb,nc,2,3)
        dudz = (amp * k[:, None, None])[..., None] * (
            -1j * fs[:, None, :, None] * kh3[:, None, None, :] - fc[:, None, :, None] * _Z)
        grad = np.concatenate([dudh, dudz[..., None, :]], axis=-2)  # (n, nb, nc, 3[l], 3[m])
        return u, grad

    u1, grad1 = field_terms(fc1, fs1)

    def mean_along(disp, grad):
        """<disp . grad> = Re[disp_l conj(grad_lm)] / 2, summed over components."""
        return 0.5 * np.real(np.einsum('...l,...lm->...m', disp, np.conj(grad))).sum(0)

    # motion (absolute, eqs. 13, 44-47, 64) and the platform's own Stokes drift (eqs. 8, 65)
    motion_abs_beam = mean_along(xi[:, None, None, :], grad1)  # (nb, nc, 3)
    u0_hat = (a * om)[:, None] * (-1j * fc0[:, None] * kh3 - fs0[:, None] * _Z)  # (n, 3)
    grad0 = np.concatenate([
        1j * (k[:, None] * kh)[:, :, None] * u0_hat[:, None, :],
        ((a * om * k)[:, None] * (-1j * fs0[:, None] * kh3 - fc0[:, None] * _Z))[:, None, :]],
        axis=1)  # (n, 3[l], 3[m])
    stokes_p = 0.5 * np.real(np.einsum('nl,nlm->nm', xi, np.conj(grad0))).sum(0)  # (3,)

    # tilt (eq. 22) as a small rotation vector omega_hat = z x tau_hat k_hat
    tau = tilt_amplitude(field, platform, gamma_p, fs0, fp0)
    w_rot = tau[:, None] * np.cross(_Z, kh3)  # (n, 3)

    # sweeping: Delta_hat = omega_hat x d for every sampling volume (eqs. 25, 50)
    sweep_beam = np.zeros((e.shape[0], nc, 3))
    if sweep:
        Delta = np.cross(w_rot[:, None, None, :], d[None])  # (n, nb, nc, 3)
        sweep_beam = mean_along(Delta, grad1)

    # frame rotation: b = u_rel . R e_j (eqs. 29-31, 49)
    rot_est = np.zeros((nc, 3))
    rot_uncorrected = np.zeros((nc, 3))
    if rotation:
        u_platform = u0_hat + w_p[:, None] * _Z  # first-order platform velocity (n, 3)
        u_rel = u1 - u_platform[:, None, None, :]  # (n, nb, nc, 3)
        cross = np.cross(u_rel, np.conj(w_rot)[:, None, None, :])  # u_rel x conj(omega)
        b_rot = 0.5 * np.real(np.einsum('jm,njcm->njc', e, cross)).sum(0)  # (nb, nc)
        rot_est = (M @ b_rot).T  # (nc, 3)
        rot_uncorrected = rot_est.copy()
        if attitude_corrected:
            # the estimate is rotated back with the true attitude: + <omega x v_est(t)>
            b1 = np.einsum('jm,njcm->njc', e, u_rel)  # first-order beam velocities
            v_est = np.einsum('mj,njc->ncm', M, b1)  # (n, nc, 3)
            rot_est = rot_est + 0.5 * np.real(np.cross(w_rot[:, None, :], np.conj(v_est))).sum(0)
        else:
            # second-order rotation of the through-the-water velocity: 0.5 <Omega^2> (-u_p)
            up3 = np.array([up[0], up[1], 0.0])
            wr = w_rot
            ww = 0.5 * np.real(wr[:, :, None] * np.conj(wr)[:, None, :]).sum(0)  # <w_a w_b>
            omega2_up = ww @ (-up3) - np.trace(ww) * (-up3)  # <w (w.v) - v |w|^2>
            rot_est = rot_est + 0.5 * omega2_up[None, :]

    def estimate(beam_vectors_mean):
        """Project the mean vector at each beam's cell on its beam, then invert (eq. 36)."""
        b = np.einsum('jm,jcm->jc', e, beam_vectors_mean)
        return (M @ b).T  # (nc, 3)

    motion_abs = estimate(motion_abs_beam)
    motion_rel = motion_abs - stokes_p[None, :]
    return BiasProfile(z=z1, motion=motion_rel, sweep=estimate(sweep_beam), rotation=rot_est,
                       motion_absolute=motion_abs, platform_stokes=stokes_p,
                       attitude_corrected=attitude_corrected, rotation_uncorrected=rot_uncorrected)
