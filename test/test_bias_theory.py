"""Analytic relations of the paper (Table 1, eqs. 13-16, 28-32, 47-49, 54, 62-65) and the
general phase-averaged theory (`bias_kernels`) reducing to them."""
import numpy as np
import pytest

from wavebias_ros import biases as B
from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.bias_kernels import predict
from wavebias_ros.dispersion import GRAVITY
from wavebias_ros.platform import Platform
from wavebias_ros.wave_kinematics import WaveField

K = 0.1
OMEGA = np.sqrt(GRAVITY * K)
A = 0.3
C = OMEGA / K
RANGES = np.arange(1, 21) * 1.0


def field(direction=270.0, depth=None):
    return WaveField([A], [OMEGA], [direction], [0.0], depth=depth)


def test_geometric_mean_form_eq15():
    z0, z1 = -3.0, np.linspace(-25, 5, 13)
    assert np.allclose(B.motion_absolute(A, OMEGA, K, z0, z1), B.motion_geometric_mean(A, OMEGA, K, z0, z1))


def test_motion_bias_reduces_to_stokes_drift_at_the_platform_eq13_eq8():
    for z0 in (0.0, -4.0, -12.0):
        assert B.motion_absolute(A, OMEGA, K, z0, z0) == pytest.approx(B.stokes(A, OMEGA, K, z0))
        assert B.motion_relative(A, OMEGA, K, z0, z0) == pytest.approx(0.0)


def test_frame_rotation_is_half_gamma_times_relative_motion_bias_eq32():
    z0, z1 = -2.0, np.linspace(-22, 0, 12)
    for gamma in (-1.0, -0.4, 1.0):
        assert np.allclose(B.frame_rotation(A, OMEGA, K, z0, z1, gamma),
                           0.5 * gamma * B.motion_relative(A, OMEGA, K, z0, z1))
        assert np.allclose(B.frame_rotation_adcp(A, OMEGA, K, z0, z1, gamma, 25.0),
                           0.5 * gamma * B.motion_relative_adcp(A, OMEGA, K, z0, z1, 25.0))


def test_hydrostatic_tilt_biases_oppose_the_motion_bias():
    """Section 3.2: gamma = -1 makes U_f and U_t partly cancel U_wr; gamma = +1 adds to it."""
    z0, z1 = 0.0, -RANGES
    uwr = B.motion_relative(A, OMEGA, K, z0, z1)
    for gamma, sign in ((-1.0, -1), (1.0, 1)):
        assert np.all(np.sign(B.frame_rotation(A, OMEGA, K, z0, z1, gamma)) == sign * np.sign(uwr))
        assert np.all(np.sign(B.sweep(A, OMEGA, K, z0, z1, gamma)) == sign * np.sign(uwr))
    tot_h = B.table1(A, OMEGA, K, z0, z1, -1.0)['total']
    tot_i = B.table1(A, OMEGA, K, z0, z1, 1.0)['total']
    assert np.all(np.abs(tot_h) < np.abs(uwr)) and np.all(np.abs(tot_i) > np.abs(uwr))


def test_self_propelled_stokes_drift_reduces_to_eq8_at_rest_eq65():
    for z0 in (0.0, -5.0):
        assert B.stokes_propelled(A, OMEGA, K, z0, 0.0) == pytest.approx(B.stokes(A, OMEGA, K, z0))
    assert B.gamma_p(OMEGA, K, 0.5 * C) == pytest.approx(2.0)  # eq. (62)
    assert B.gamma_p(OMEGA, K, 2.0 * C) == pytest.approx(-1.0)
    with pytest.raises(ValueError):
        B.gamma_p(OMEGA, K, C)


@pytest.mark.parametrize('orientation,depth', [('down', 0.0), ('up', 10.0), ('down', 10.0)])
@pytest.mark.parametrize('tilt,gamma', [('none', 0.0), ('hydrostatic', -1.0), ('inertial', 1.0), (0.3, 0.3)])
@pytest.mark.parametrize('vector', [True, False])
def test_general_theory_reduces_exactly_to_table1(orientation, depth, tilt, gamma, vector):
    """The monochromatic wave in the beam plane: bias_kernels == Table 1 to rounding."""
    beta = 25.0
    head = ADCPHead(5, beta, orientation, RANGES[:10])
    p = predict(field(), Platform(depth=depth, tilt=tilt), head, vector=vector)
    t1 = B.table1(A, OMEGA, K, -depth, p.z, gamma, None if vector else beta)
    scale = np.abs(B.motion_relative(A, OMEGA, K, -depth, p.z)).max()
    for key, got in (('motion', p.motion), ('sweep', p.sweep), ('rotation', p.rotation), ('total', p.total)):
        assert np.allclose(got[:, 0], t1[key], rtol=0, atol=1e-12 * scale), key
        assert np.allclose(got[:, 1], 0.0, atol=1e-12 * scale)
    # the absolute motion bias is eq. (13) / eq. (47) and the platform drifts at eq. (8)
    expect_abs = B.motion_absolute(A, OMEGA, K, -depth, p.z) if vector else \
        B.motion_absolute_adcp(A, OMEGA, K, -depth, p.z, beta)
    assert np.allclose(p.motion_absolute[:, 0], expect_abs)
    assert p.platform_stokes[0] == pytest.approx(B.stokes(A, OMEGA, K, -depth))


def test_direction_and_heading_rotate_the_bias_vector():
    """A wave from North (0 deg) biases towards the South; heading does not change a vector sampler."""
    head = ADCPHead(4, 20.0, 'down', RANGES[:5])
    east = predict(field(270.0), Platform(tilt='hydrostatic'), head, vector=True).total
    south = predict(field(0.0), Platform(tilt='hydrostatic', heading=37.0), head, vector=True).total
    assert np.allclose(south[:, 1], -east[:, 0]) and np.allclose(south[:, 0], 0.0, atol=1e-15)


def test_oblique_closed_form_matches_general_theory():
    """docs/derivations.md: (R_x, R_y) of a 4-beam Janus head for waves at any angle."""
    from wavebias_ros.response_functions import oblique_janus, oblique_janus_sweep
    beta, z0 = 20.0, 0.0
    head = ADCPHead(4, beta, 'down', RANGES)
    for heading in (0.0, 30.0):
        for alpha in np.arange(0, 360, 15.0):
            # body x points along `heading`; a wave propagating at alpha from body x comes from:
            towards = heading - alpha  # compass bearing of propagation
            d = (towards + 180.0) % 360.0
            motion = predict(field(d), Platform(depth=-z0, heading=heading), head).motion_absolute
            sweep = predict(field(d), Platform(depth=-z0, tilt="inertial", heading=heading), head).sweep
            kr = K * head.signed_ranges
            rx, ry = oblique_janus(kr, beta, alpha)
            rtx, rty = oblique_janus_sweep(kr, beta, alpha)
            uw = B.motion_absolute(A, OMEGA, K, z0, z0 + head.signed_ranges)
            ut = B.sweep(A, OMEGA, K, z0, z0 + head.signed_ranges, 1.0)
            yaw = np.deg2rad(90.0 - heading)
            Rb = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])  # ENU -> body
            mb = motion[:, :2] @ Rb.T
            sb = sweep[:, :2] @ Rb.T
            assert np.allclose(mb[:, 0], uw * rx, atol=1e-12) and np.allclose(mb[:, 1], uw * ry, atol=1e-12)
            assert np.allclose(sb[:, 0], ut * rtx, atol=1e-12) and np.allclose(sb[:, 1], ut * rty, atol=1e-12)


def test_attitude_correction_residual_closed_form():
    """Beyond the paper: attitude correction leaves gamma U_S0 e^{k(z0+z1)} (R_u - R_w')/2 for an ADCP."""
    for n_beams in (4, 5, 3):
        for beta in (20.0, 25.0, 30.0):
            head = ADCPHead(n_beams, beta, 'down', RANGES)
            for tilt, gamma in (('hydrostatic', -1.0), ('inertial', 1.0)):
                p = predict(field(), Platform(depth=3.0, tilt=tilt), head, attitude_corrected=True)
                v = predict(field(), Platform(depth=3.0, tilt=tilt), head, vector=True, attitude_corrected=True)
                assert np.allclose(v.rotation, 0.0, atol=1e-15)  # Table 1: the vector sampler is fully corrected
                if n_beams in (4, 5):   # the wave runs along a beam pair: the closed form holds
                    expect = B.frame_rotation_residual_adcp(A, OMEGA, K, -3.0, p.z, gamma, beta, n_beams=n_beams)
                    assert np.allclose(p.rotation[:, 0], expect, rtol=1e-10, atol=1e-14), (n_beams, beta)
                else:                   # no pair: no closed form, only the kernel
                    with pytest.raises(ValueError, match='beam pair'):
                        B.frame_rotation_residual_adcp(A, OMEGA, K, -3.0, p.z, gamma, beta, n_beams=3)
                assert np.abs(p.rotation[:, 0]).max() > 0.05 * np.abs(p.total[:, 0]).max()


def test_five_beam_pair_weight_is_the_least_squares_one():
    """The in-plane pair's weight in a 4- or 5-beam head's vertical estimate is that of the
    least-squares inverse of its beam matrix (for 5 beams 2 cos^2 b / (4 cos^2 b + 1), 0.383
    at 25 deg, not 1/2)."""
    from wavebias_ros.response_functions import in_plane_pair_weight
    for beta in (20.0, 25.0, 30.0):
        for n in (4, 5):
            Bm = ADCPHead(n, beta, 'down', RANGES).beam_vectors
            share = np.linalg.pinv(Bm)[2] * Bm[:, 2]      # each beam's share of a uniform w
            assert np.isclose(share.sum(), 1.0)
            slanted = np.abs(np.abs(Bm[:, 2]) - 1.0) > 1e-9
            assert np.allclose(share[slanted], share[slanted][0])   # a symmetric head
            assert in_plane_pair_weight(beta, n) == pytest.approx(2 * share[slanted][0], rel=1e-12)
    assert in_plane_pair_weight(25.0, 5) == pytest.approx(0.383, abs=5e-4)


@pytest.mark.parametrize('upc', [-1.0, -0.4, 0.5, 1.6, 2.0])
@pytest.mark.parametrize('tilt', ['none', 'hydrostatic', 'inertial'])
def test_self_propelled_closed_forms_match_general_theory(upc, tilt):
    """docs/derivations.md, self-propelled: motion (eq. 64-65), and the derived sweep and frame rotation."""
    head = ADCPHead(4, 20.0, 'down', RANGES)
    up = upc * C
    plat = Platform(depth=4.0, tilt=tilt, propulsion=up, heading=90.0)  # along the wave
    z0 = plat.z0
    for beam in (None, 20.0):
        p = predict(field(), plat, head, vector=beam is None)
        z1 = p.z
        assert np.allclose(p.motion[:, 0], B.motion_relative_propelled(A, OMEGA, K, z0, z1, up, beam))
        assert np.allclose(p.sweep[:, 0], B.sweep_propelled(A, OMEGA, K, z0, z1, up, tilt, beam))
        assert np.allclose(p.rotation[:, 0], B.frame_rotation_propelled(A, OMEGA, K, z0, z1, up, tilt, beam))
        assert p.platform_stokes[0] == pytest.approx(B.stokes_propelled(A, OMEGA, K, z0, up))


def test_paper_form_of_propelled_biases_differs_from_the_derivation():
    """Section 5 asserts a factor (gamma_p + 1)/2 on every bias; the derivation disagrees for tilt."""
    z0, z1, up = -4.0, -4.0 - RANGES, 0.5 * C
    paper = B.paper_form_propelled(A, OMEGA, K, z0, z1, up, 1.0)
    assert np.allclose(paper['motion'], B.motion_relative_propelled(A, OMEGA, K, z0, z1, up))
    derived = B.sweep_propelled(A, OMEGA, K, z0, z1, up, 'inertial')
    assert not np.allclose(paper['sweep'], derived, rtol=0.05)
    # inertial: gamma_e = gamma_p = 2 vs the paper's (gamma_p + 1)/2 = 1.5
    assert np.allclose(derived / paper['sweep'], 2.0 / 1.5)


def test_unconstrained_propulsion_scales_the_whole_orbit():
    """Without the isobaric constraint both excursions scale with gamma_p (Amador et al.)."""
    head = ADCPHead(4, 20.0, 'down', RANGES)
    up = 0.5 * C
    p = predict(field(), Platform(depth=4.0, propulsion=up, heading=90.0, isobaric=False), head, vector=True)
    gp = B.gamma_p(OMEGA, K, up)
    assert np.allclose(p.motion_absolute[:, 0], gp * B.motion_absolute(A, OMEGA, K, -4.0, p.z))


def test_finite_depth_closed_forms_match_general_theory():
    head = ADCPHead(4, 20.0, 'down', RANGES[:12])
    for H in (15.0, 30.0, 80.0):
        from wavebias_ros.dispersion import wavenumber
        f = WaveField([A], [OMEGA], [270.0], [0.0], depth=H)
        kk = wavenumber(OMEGA, H)
        for tilt in ('hydrostatic', 'inertial'):
            p = predict(f, Platform(depth=2.0, tilt=tilt), head, vector=True)
            z0, z1 = -2.0, p.z
            assert np.allclose(p.motion[:, 0], B.motion_relative_finite_depth(A, OMEGA, kk, z0, z1, H))
            assert np.allclose(p.sweep[:, 0], B.sweep_finite_depth(A, OMEGA, kk, z0, z1, H, tilt))
            assert np.allclose(p.rotation[:, 0], B.frame_rotation_finite_depth(A, OMEGA, kk, z0, z1, H, tilt))


def test_broadband_sum_eq75_and_fixed_platform():
    from wavebias_ros.spectra import power_law_modes
    amps, oms = power_law_modes(0.5, OMEGA)
    f = WaveField(amps, oms, 270.0, 0.0)
    head = ADCPHead(4, 20.0, 'down', RANGES)
    p = predict(f, Platform(depth=0.0), head, vector=True)
    assert np.allclose(p.motion_absolute[:, 0], B.motion_absolute_discrete(amps, oms, f.k, 0.0, p.z))
    assert np.allclose(predict(f, Platform(motion='fixed'), head).total, 0.0)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match='beam_angle'):
        ADCPHead(4, 95.0)
    with pytest.raises(ValueError, match='n_beams'):
        ADCPHead(6)
    with pytest.raises(ValueError, match='depth'):
        Platform(depth=-1.0)
    with pytest.raises(ValueError, match='tilt'):
        Platform(tilt='wobbly')
    with pytest.raises(ValueError, match='phase speed'):
        predict(field(), Platform(propulsion=C, heading=90.0), ADCPHead())
