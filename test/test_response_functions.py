"""ADCP response functions (section 4, eqs. 41, 42, 55) and the oblique-wave generalisation."""
import numpy as np
import pytest

from wavebias_ros import response_functions as rf

KR = np.linspace(-3, 3, 601)


@pytest.mark.parametrize('beta', [20.0, 25.0, 30.0])
def test_rt_equals_ru_plus_rw(beta):
    """The identity noticed after eq. (55): R_t = R_u + R_w."""
    assert np.allclose(rf.r_t(KR, beta), rf.r_u(KR, beta) + rf.r_w(KR, beta))


@pytest.mark.parametrize('beta', [20.0, 25.0, 30.0])
def test_rt_tends_to_two_at_short_range(beta):
    assert rf.r_t(1e-9, beta) == pytest.approx(2.0, abs=1e-8)
    assert rf.r_u(0.0, beta) == pytest.approx(1.0) and rf.r_w(0.0, beta) == pytest.approx(1.0)


@pytest.mark.parametrize('beta', [20.0, 25.0, 30.0])
def test_first_zero_of_ru_is_near_minus_0p9_downward(beta):
    kr = np.linspace(0, -2, 200001)
    ru = rf.r_u(kr, beta)
    first = kr[np.argmax(np.sign(ru) != np.sign(ru[0]))]
    assert -1.0 < first < -0.85
    assert first == pytest.approx(rf.first_zero_downward(beta), abs=1e-4)


def test_upward_looking_overestimates_and_downward_underestimates():
    """Fig. 8/9: the asymmetry of up- and downward-looking heads."""
    for beta in (20.0, 25.0, 30.0):
        kr = np.linspace(0.05, 0.5, 10)
        assert np.all(rf.r_u(kr, beta) > 1) and np.all(rf.r_u(-kr, beta) < 1)


def test_ru_reaches_two_to_three_while_rw_stays_near_one():
    """Section 4: |R_u| reaches 2-3 (more for narrow beams); |R_w| hardly exceeds 1."""
    kr = np.linspace(-6, 6, 120001)
    peaks = [np.abs(rf.r_u(kr, b)).max() for b in (20.0, 25.0, 30.0)]
    assert 2.0 - 1e-6 <= min(peaks) and max(peaks) <= 3.0 and peaks[0] > peaks[1] > peaks[2]
    for b in (20.0, 25.0, 30.0):
        assert np.abs(rf.r_w(kr, b)).max() <= 1.0 / np.cos(np.deg2rad(b)) + 1e-9 < 1.16


def test_oblique_response_reduces_to_paper_in_the_beam_plane():
    for beta in (20.0, 25.0):
        rx, ry = rf.oblique_janus(KR, beta, 0.0)
        assert np.allclose(rx, rf.r_u(KR, beta)) and np.allclose(ry, 0.0)
        rtx, rty = rf.oblique_janus_sweep(KR, beta, 0.0)
        assert np.allclose(rtx, rf.r_t(KR, beta)) and np.allclose(rty, 0.0)
        # the y pair takes over at 90 deg
        rx, ry = rf.oblique_janus(KR, beta, 90.0)
        assert np.allclose(ry, rf.r_u(KR, beta)) and np.allclose(rx, 0.0, atol=1e-15)
