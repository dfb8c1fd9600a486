"""ADCP velocity response functions (section 4) and their oblique-wave generalisation.

``kr`` is the signed normalised range k (z1 - z0): positive for an upward-looking
head, negative for a downward-looking one (the paper's Fig. 8 convention), and
``beam_angle`` beta is in degrees.

Paper (a beam pair in the plane of the wave):
    R_u = sin(beta + kr tan beta) / sin beta                       (41)
    R_w = cos(beta + kr tan beta) / cos beta                       (42)
    R_t = 2 sin(2 beta + kr tan beta) / sin 2beta                  (55)

Beyond the paper (docs/derivations.md, section "Oblique waves on a Janus head"):
a 4-beam Janus head whose beam pairs lie along body x and y, and a deep-water wave
propagating at angle alpha (counter-clockwise from body x). With
kappa = kr tan beta, pair x sees the phase shift +/- kappa cos(alpha) and pair y
+/- kappa sin(alpha), and the horizontal estimate of any phase-averaged field of the
form  U (cos(delta) k_hat + sin(delta) z_hat)  (every bias of Table 1) is

    U (R_x(alpha), R_y(alpha))  with
    R_x = cos(alpha) cos(kappa cos alpha) + cot(beta) sin(kappa cos alpha),
    R_y = sin(alpha) cos(kappa sin alpha) + cot(beta) sin(kappa sin alpha),

and for the sweeping bias

    R_tx = 2 cos(alpha) cos(kappa cos alpha) + sin(kappa cos alpha)(cot beta - tan beta cos^2 alpha),
    R_ty = 2 sin(alpha) cos(kappa sin alpha) + sin(kappa sin alpha)(cot beta - tan beta sin^2 alpha).

At alpha = 0 they reduce to (R_u, 0) and (R_t, 0).
"""
import numpy as np


def _kappa(kr, beam_angle):
    return np.asarray(kr, dtype=float) * np.tan(np.deg2rad(beam_angle))


def r_u(kr, beam_angle):
    """Horizontal response R_u, eq. (41)."""
    b = np.deg2rad(beam_angle)
    return np.sin(b + _kappa(kr, beam_angle)) / np.sin(b)


def r_w(kr, beam_angle):
    """Vertical response R_w of a beam pair, eq. (42)."""
    b = np.deg2rad(beam_angle)
    return np.cos(b + _kappa(kr, beam_angle)) / np.cos(b)


def r_t(kr, beam_angle):
    """Response to the sweeping bias R_t, eq. (55)."""
    b = np.deg2rad(beam_angle)
    return 2.0 * np.sin(2 * b + _kappa(kr, beam_angle)) / np.sin(2 * b)


def in_plane_pair_weight(beam_angle, n_beams):
    """The weight of the beam pair in the plane of the wave in the vertical estimate of a
    Janus head (docs/derivations.md, section 4), from the least-squares inverse of its beams.

    A pair's vertical estimate is (v1 + v3) / (2 cos beta); the head's is the z row of
    (B^T B)^-1 B^T, with (B^T B)_zz = 4 cos^2 beta for four slanted beams and
    4 cos^2 beta + 1 with a fifth beam along the axis, so the pair enters with

        w_pair = 1/2                                   (4 beams)
        w_pair = 2 cos^2 beta / (4 cos^2 beta + 1)      (5 beams; 0.383 at 25 deg)

    and everything else (the pair across the wave, the axial beam) sees no phase shift.
    A 3-beam head has no such pair: its response depends on the wave's direction, and only
    the general kernel (`bias_kernels.predict`) gives it.
    """
    if n_beams == 2:
        return 1.0
    if n_beams == 4:
        return 0.5
    if n_beams == 5:
        c2 = np.cos(np.deg2rad(beam_angle)) ** 2
        return 2.0 * c2 / (4.0 * c2 + 1.0)
    raise ValueError(f'a closed form needs a beam pair in the plane of the wave (2, 4 or 5 beams), '
                     f'not {n_beams}: use bias_kernels.predict')


def r_w_janus(kr, beam_angle, n_beams):
    """Vertical response of a 4- or 5-beam head to a wave along one beam pair:
    w_pair R_w + (1 - w_pair), with w_pair from `in_plane_pair_weight`."""
    w = in_plane_pair_weight(beam_angle, n_beams)
    return w * r_w(kr, beam_angle) + (1.0 - w)


def oblique_janus(kr, beam_angle, alpha_deg):
    """(R_x, R_y): response of a 4-beam Janus head to a wave at ``alpha_deg`` from its x pair.

    Multiplies the scalar (along-wave) deep-water bias to give its body-frame x and y
    components; see the module docstring.
    """
    b = np.deg2rad(beam_angle)
    al = np.deg2rad(alpha_deg)
    kap = _kappa(kr, beam_angle)
    cot = 1.0 / np.tan(b)
    kx, ky = kap * np.cos(al), kap * np.sin(al)
    rx = np.cos(al) * np.cos(kx) + cot * np.sin(kx)
    ry = np.sin(al) * np.cos(ky) + cot * np.sin(ky)
    return rx, ry


def oblique_janus_sweep(kr, beam_angle, alpha_deg):
    """(R_tx, R_ty): sweeping-bias response of a 4-beam Janus head to an oblique wave."""
    b = np.deg2rad(beam_angle)
    al = np.deg2rad(alpha_deg)
    kap = _kappa(kr, beam_angle)
    cot, tan = 1.0 / np.tan(b), np.tan(b)
    kx, ky = kap * np.cos(al), kap * np.sin(al)
    rx = 2 * np.cos(al) * np.cos(kx) + np.sin(kx) * (cot - tan * np.cos(al) ** 2)
    ry = 2 * np.sin(al) * np.cos(ky) + np.sin(ky) * (cot - tan * np.sin(al) ** 2)
    return rx, ry


def first_zero_downward(beam_angle):
    """The first zero of R_u below the head: kr = -beta / tan(beta) (eq. 41), about -0.9."""
    b = np.deg2rad(beam_angle)
    return -b / np.tan(b)
