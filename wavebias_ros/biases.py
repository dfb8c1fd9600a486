"""Closed-form wave-induced biases: Table 1 and the equations behind it.

One monochromatic wave of amplitude a, radian frequency omega and wavenumber k,
propagating along the beam plane (x); platform at z0, sampling volume at
z1 = z0 + r (m, positive up; r < 0 below the head). Deep water unless a function says
otherwise. gamma is the tilt response factor (eq. 22: -1 hydrostatic, +1 inertial).
All results are velocities along the propagation direction (m/s).

`wavebias_ros.bias_kernels` computes the same biases for any wave direction, head,
depth and propulsion; the tests check that the two agree where both apply, and both
against the semi-analytical model.
"""
import numpy as np

from .response_functions import r_t, r_u, r_w, r_w_janus
from .wave_kinematics import depth_profiles


def surface_stokes(a, omega, k):
    """U_S0 = a^2 omega k (eq. 14)."""
    return a ** 2 * omega * k


def stokes(a, omega, k, z0):
    """Stokes drift U_S(z0) = a^2 omega k e^{2 k z0} (eq. 8)."""
    return surface_stokes(a, omega, k) * np.exp(2 * k * z0)


# --- section 3.1: platform motion -------------------------------------------------------

def motion_absolute(a, omega, k, z0, z1):
    """Pseudo-Stokes bias of the absolute velocity, U_w = a^2 omega k e^{k(z1+z0)} (eqs. 13-14)."""
    return surface_stokes(a, omega, k) * np.exp(k * (z1 + z0))


def motion_geometric_mean(a, omega, k, z0, z1):
    """U_w as the geometric mean (U_S(z0) U_S(z1))^{1/2} (eq. 15)."""
    return np.sqrt(stokes(a, omega, k, z0) * stokes(a, omega, k, z1))


def motion_relative(a, omega, k, z0, z1):
    """U_wr = a^2 omega k e^{kz0} (e^{kz1} - e^{kz0}) (eq. 16)."""
    return surface_stokes(a, omega, k) * np.exp(k * z0) * (np.exp(k * z1) - np.exp(k * z0))


# --- section 3.2: platform tilt ---------------------------------------------------------

def pitch_amplitude(a, k, z0, gamma):
    """Theta = -gamma a k e^{k z0} (eq. 24)."""
    return -gamma * a * k * np.exp(k * z0)


def sweep(a, omega, k, z0, z1, gamma):
    """Mean sweeping bias U_t = gamma a^2 omega k^2 r e^{k(z1+z0)} / 2 = gamma kr U_w / 2 (eq. 28)."""
    r = z1 - z0
    return 0.5 * gamma * k * r * motion_absolute(a, omega, k, z0, z1)


def frame_rotation(a, omega, k, z0, z1, gamma):
    """U_f = gamma a^2 omega k e^{kz0} (e^{kz1} - e^{kz0}) / 2 = gamma U_wr / 2 (eqs. 31-32)."""
    return 0.5 * gamma * motion_relative(a, omega, k, z0, z1)


# --- section 4: ADCP ----------------------------------------------------------------------

def motion_absolute_adcp(a, omega, k, z0, z1, beam_angle):
    """U_w,ADCP = R_u U_w (eq. 47)."""
    return r_u(k * (z1 - z0), beam_angle) * motion_absolute(a, omega, k, z0, z1)


def motion_relative_adcp(a, omega, k, z0, z1, beam_angle):
    """U_wr,ADCP = a^2 omega k e^{kz0} (R_u e^{kz1} - e^{kz0}) (eq. 48)."""
    ru = r_u(k * (z1 - z0), beam_angle)
    return surface_stokes(a, omega, k) * np.exp(k * z0) * (ru * np.exp(k * z1) - np.exp(k * z0))


def frame_rotation_adcp(a, omega, k, z0, z1, gamma, beam_angle):
    """U_f,ADCP = gamma a^2 omega k e^{kz0} (R_u e^{kz1} - e^{kz0}) / 2 (eq. 49)."""
    return 0.5 * gamma * motion_relative_adcp(a, omega, k, z0, z1, beam_angle)


def sweep_adcp(a, omega, k, z0, z1, gamma, beam_angle):
    """U_t,ADCP = R_t U_t (eqs. 54-55)."""
    return r_t(k * (z1 - z0), beam_angle) * sweep(a, omega, k, z0, z1, gamma)


def frame_rotation_residual_adcp(a, omega, k, z0, z1, gamma, beam_angle, n_beams=2):
    """What attitude correction leaves of the frame-rotation bias of an ADCP (beyond the paper).

    Rotating the ADCP's estimate back with the true attitude adds -theta w_est, and
    w_est carries the vertical response, so the frame-rotation bias becomes
    gamma U_S0 e^{k(z0+z1)} (R_u - R_w') / 2, with R_w' = R_w for a beam pair (eq. 42),
    (R_w + 1)/2 for a 4-beam head and w R_w + 1 - w with w = 2 cos^2 beta / (4 cos^2 beta + 1)
    for a 5-beam head (`response_functions.in_plane_pair_weight`, docs/derivations.md),
    for a wave along a beam pair. It vanishes for the vector sampler (R_u = R_w' = 1), as
    Table 1 has it. A 3-beam head has no closed form here (ValueError): the general kernel.
    """
    kr = k * (z1 - z0)
    rw = r_w_janus(kr, beam_angle, n_beams)
    return 0.5 * gamma * motion_absolute(a, omega, k, z0, z1) * (r_u(kr, beam_angle) - rw)


def table1(a, omega, k, z0, z1, gamma, beam_angle=None):
    """Table 1: the three relative-velocity biases and their total.

    Vector sampler if ``beam_angle`` is None, else the ADCP column.
    Returns a dict with keys motion, sweep, rotation, total.
    """
    if beam_angle is None:
        out = dict(motion=motion_relative(a, omega, k, z0, z1),
                   sweep=sweep(a, omega, k, z0, z1, gamma),
                   rotation=frame_rotation(a, omega, k, z0, z1, gamma))
    else:
        out = dict(motion=motion_relative_adcp(a, omega, k, z0, z1, beam_angle),
                   sweep=sweep_adcp(a, omega, k, z0, z1, gamma, beam_angle),
                   rotation=frame_rotation_adcp(a, omega, k, z0, z1, gamma, beam_angle))
    out['total'] = out['motion'] + out['sweep'] + out['rotation']
    return out


# --- section 5: self-propelled platforms -----------------------------------------------------

def gamma_p(omega, k, up):
    """gamma_p = c_ph / (c_ph - u_p) (eq. 62); raises at the singularity u_p = c_ph."""
    c = omega / k
    if np.any(np.isclose(up, c)):
        raise ValueError('u_p = c_ph: the platform rides the wave (eq. 62 is singular)')
    return c / (c - up)


def motion_absolute_propelled(a, omega, k, z0, z1, up):
    """U_wp = (gamma_p + 1) a^2 omega k e^{k(z1+z0)} / 2 (eq. 64)."""
    return 0.5 * (gamma_p(omega, k, up) + 1.0) * motion_absolute(a, omega, k, z0, z1)


def stokes_propelled(a, omega, k, z0, up):
    """U_Sp = (gamma_p + 1) a^2 omega k e^{2kz0} / 2 (eq. 65)."""
    return motion_absolute_propelled(a, omega, k, z0, z0, up)


def motion_relative_propelled(a, omega, k, z0, z1, up, beam_angle=None):
    """U_wp - U_Sp = (gamma_p + 1)/2 a^2 omega k e^{kz0}(R_u e^{kz1} - e^{kz0}) (eqs. 48, 64, 65)."""
    ru = 1.0 if beam_angle is None else r_u(k * (z1 - z0), beam_angle)
    return (0.5 * (gamma_p(omega, k, up) + 1.0) * surface_stokes(a, omega, k) * np.exp(k * z0)
            * (ru * np.exp(k * z1) - np.exp(k * z0)))


def tilt_factor_propelled(omega, k, up, tilt):
    """Effective gamma of a propelled platform relative to the wave slope at the platform.

    'hydrostatic' -> -1 (it follows the isobar normal it sits in); 'inertial' -> gamma_p
    (the shear it meets at the encounter frequency tilts it gamma_p times more); a number
    is returned as it is (docs/derivations.md, "Self-propelled platforms").
    """
    if tilt == 'hydrostatic':
        return -1.0
    if tilt == 'inertial':
        return gamma_p(omega, k, up)
    if tilt == 'none':
        return 0.0
    return tilt


def sweep_propelled(a, omega, k, z0, z1, up, tilt, beam_angle=None):
    """Sweeping bias of a self-propelled platform (derived): gamma_e kr U_w R_t / 2.

    The sampling volume is swept by the tilt at the encounter phase, and the velocity
    gradient it meets is at the same phase, so eq. (28) holds with the effective tilt
    factor gamma_e of `tilt_factor_propelled` and no extra factor.
    """
    ge = tilt_factor_propelled(omega, k, up, tilt)
    rt = 1.0 if beam_angle is None else r_t(k * (z1 - z0), beam_angle)
    return rt * sweep(a, omega, k, z0, z1, ge)


def frame_rotation_propelled(a, omega, k, z0, z1, up, tilt, beam_angle=None):
    """Frame-rotation bias of a self-propelled platform without attitude correction (derived).

    U_f,p = U_S0 e^{kz0} [ gamma_e (R_u e^{kz1} - e^{kz0}) / 2
                          + (u_p/c_ph) e^{kz0} (gamma_e / 2 + gamma_e^2 / 4) ]

    The first term is eq. (49) with gamma_e; the second comes from the platform's own
    through-the-water motion seen in the tilted frame: the isobaric vertical velocity
    w_p (eq. 57) in phase with the tilt, and the second-order foreshortening of u_p.
    """
    ge = tilt_factor_propelled(omega, k, up, tilt)
    ru = 1.0 if beam_angle is None else r_u(k * (z1 - z0), beam_angle)
    us0 = surface_stokes(a, omega, k)
    c = omega / k
    e0, e1 = np.exp(k * z0), np.exp(k * z1)
    return us0 * e0 * (0.5 * ge * (ru * e1 - e0) + (up / c) * e0 * (0.5 * ge + 0.25 * ge ** 2))


def paper_form_propelled(a, omega, k, z0, z1, up, gamma, beam_angle=None):
    """The paper's section 5 assertion for comparison: Table 1 times (gamma_p + 1)/2."""
    f = 0.5 * (gamma_p(omega, k, up) + 1.0)
    return {key: f * val for key, val in table1(a, omega, k, z0, z1, gamma, beam_angle).items()}


# --- section 6: finite depth ---------------------------------------------------------------

def motion_absolute_finite_depth(a, omega, k, z0, z1, depth):
    """U_w = a^2 omega k cosh k(z0+z1+2H) / (2 sinh^2 kH) (eq. 67)."""
    return a ** 2 * omega * k * np.cosh(k * (z0 + z1 + 2 * depth)) / (2 * np.sinh(k * depth) ** 2)


def motion_relative_finite_depth(a, omega, k, z0, z1, depth):
    """Eq. (67) minus the finite-depth Stokes drift at z0."""
    return (motion_absolute_finite_depth(a, omega, k, z0, z1, depth)
            - motion_absolute_finite_depth(a, omega, k, z0, z0, depth))


def tilt_amplitude_finite_depth(a, k, z0, depth, tilt):
    """Tilt amplitude T (rad per cos(phi)) in finite depth.

    hydrostatic: -ak cosh k(z0+H)/cosh kH (isobar normal); inertial: ak sinh k(z0+H)/sinh kH
    (material line, eq. 21 with eq. 66); a number gamma: gamma times the inertial value.
    """
    _, fs, fp = depth_profiles(k, z0, depth)
    if tilt == 'hydrostatic':
        return -a * k * fp
    if tilt == 'inertial':
        return a * k * fs
    if tilt == 'none':
        return 0.0 * a
    return tilt * a * k * fs


def sweep_finite_depth(a, omega, k, z0, z1, depth, tilt):
    """Sweeping bias of a vector sampler in finite depth (derived): T a omega k r Fc(z1) / 2.

    Not the section 6 substitution rule, which holds for the motion bias only
    (docs/derivations.md, "Finite depth").
    """
    fc1, _, _ = depth_profiles(k, z1, depth)
    T = tilt_amplitude_finite_depth(a, k, z0, depth, tilt)
    return 0.5 * T * a * omega * k * (z1 - z0) * fc1


def frame_rotation_finite_depth(a, omega, k, z0, z1, depth, tilt):
    """Frame-rotation bias of a vector sampler in finite depth (derived): T a omega (Fs(z1) - Fs(z0)) / 2."""
    _, fs1, _ = depth_profiles(k, z1, depth)
    _, fs0, _ = depth_profiles(k, z0, depth)
    T = tilt_amplitude_finite_depth(a, k, z0, depth, tilt)
    return 0.5 * T * a * omega * (fs1 - fs0)


# --- section 7: broadband -----------------------------------------------------------------

def motion_absolute_discrete(amplitudes, omegas, ks, z0, z1):
    """U_w = sum_n a_n^2 omega_n k_n e^{k_n(z0+z1)} (eq. 75) for a unidirectional discrete sea."""
    amplitudes, omegas, ks = (np.asarray(x, dtype=float) for x in (amplitudes, omegas, ks))
    z1 = np.asarray(z1, dtype=float)
    return (amplitudes ** 2 * omegas * ks * np.exp(ks * (z0 + z1[..., None]))).sum(-1)


def stokes_discrete(amplitudes, omegas, ks, z):
    """Discrete Stokes drift profile sum_n a_n^2 omega_n k_n e^{2 k_n z} (eqs. 72, 74)."""
    z = np.asarray(z, dtype=float)
    amplitudes, omegas, ks = (np.asarray(x, dtype=float) for x in (amplitudes, omegas, ks))
    return (amplitudes ** 2 * omegas * ks * np.exp(2 * ks * z[..., None])).sum(-1)
