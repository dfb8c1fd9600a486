"""ADCP processing core: geometry from cell centres, beam -> instrument -> earth, attitude buffer."""
import numpy as np
import pytest

from wavebias_ros.adcp_processing import (COVERED, EMPTY, GAP, NOT_YET, TOO_OLD, AttitudeBuffer,
                                          beam_to_instrument, head_geometry_from_cells,
                                          instrument_to_earth, matrix_to_quaternion,
                                          quaternion_to_matrix, rpy_to_matrix, slerp)
from wavebias_ros.beam_geometry import ADCPHead
from wavebias_ros.directions import rotation_z

HEADS = [(n, o) for n in (3, 4, 5) for o in ('up', 'down')]


def _cells(head, dtype=np.float32):
    d = head.cell_offsets().astype(dtype)
    return d[..., 0], d[..., 1], d[..., 2]


def _rot(axis, angle):
    """Rodrigues rotation about ``axis`` by ``angle`` (rad)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


# ---------------------------------------------------------------- geometry

@pytest.mark.parametrize('n_beams,orientation', HEADS)
@pytest.mark.parametrize('angle,offset', [(20.0, 0.0), (25.0, 45.0), (30.0, 17.0)])
def test_geometry_recovered_from_cell_offsets(n_beams, orientation, angle, offset):
    head = ADCPHead(n_beams, angle, orientation, np.arange(1.5, 31.5, 1.0), azimuth_offset=offset)
    g = head_geometry_from_cells(*_cells(head))
    assert g.n_beams == n_beams and g.n_cells == 30
    assert g.orientation == orientation and g.janus
    assert g.beam_angle == pytest.approx(angle, abs=1e-4)
    np.testing.assert_allclose(g.beam_vectors, head.beam_vectors, atol=1e-6)
    np.testing.assert_allclose(g.ranges, head.ranges, rtol=1e-6)
    np.testing.assert_allclose(g.M, head.beam_to_instrument, atol=1e-5)
    rebuilt, exact = g.adcp_head()
    assert exact
    assert rebuilt.n_beams == n_beams and rebuilt.orientation == orientation
    np.testing.assert_allclose(rebuilt.beam_vectors, head.beam_vectors, atol=1e-6)
    np.testing.assert_allclose(rebuilt.cell_offsets(), head.cell_offsets(), atol=1e-4)


def test_geometry_beam_order_and_mounting_rotation():
    head = ADCPHead(4, 20.0, 'down', np.arange(2.0, 12.0))
    x, y, z = _cells(head)
    order = [2, 0, 3, 1]  # RDI-style order: the head is the same set of beams
    g = head_geometry_from_cells(x[order], y[order], z[order])
    rebuilt, exact = g.adcp_head()
    assert exact and rebuilt.azimuth_offset == pytest.approx(0.0, abs=1e-4)
    # the same head expressed in a head frame yawed by 30 deg: body <- head = Rz(30)
    R = rotation_z(np.deg2rad(30.0))
    p = np.stack([x, y, z], -1) @ R  # head-frame coordinates = R^T body
    g2 = head_geometry_from_cells(p[..., 0], p[..., 1], p[..., 2])
    in_body, exact = g2.adcp_head(rotation=R)
    assert exact and in_body.azimuth_offset == pytest.approx(0.0, abs=1e-4)
    assert g2.adcp_head()[0].azimuth_offset == pytest.approx(60.0, abs=1e-4)  # -30 mod 90
    # a downward head mounted upside down (roll 180) looks up in the body frame
    flip = rpy_to_matrix(np.pi, 0.0, 0.0)
    q = np.stack([x, y, z], -1) @ flip
    g3 = head_geometry_from_cells(q[..., 0], q[..., 1], q[..., 2])
    assert g3.orientation == 'up' and g3.adcp_head(rotation=flip)[0].orientation == 'down'


def test_non_janus_head_is_recognised():
    head = ADCPHead(4, 20.0, 'down', np.arange(2.0, 8.0))
    e = head.beam_vectors.copy()
    e[1] = [np.sin(np.deg2rad(25)) * np.cos(np.deg2rad(95)), np.sin(np.deg2rad(25)) * np.sin(np.deg2rad(95)),
            -np.cos(np.deg2rad(25))]
    p = (head.ranges[None, :, None] / np.abs(e[:, None, 2:3])) * e[:, None, :]
    g = head_geometry_from_cells(p[..., 0], p[..., 1], p[..., 2])
    assert not g.janus
    approx, exact = g.adcp_head()
    assert not exact and approx.n_beams == 4
    # its inverse is still the least-squares one: uniform flow recovered exactly
    U = np.array([0.2, -0.1, 0.03])
    v, err, ok = beam_to_instrument(np.tile((e @ U)[:, None], (1, 6)), g.beam_vectors)
    assert ok.all()
    np.testing.assert_allclose(v, np.tile(U, (6, 1)), atol=1e-12)
    np.testing.assert_allclose(err, 0.0, atol=1e-12)  # rms residual, zero for uniform flow


@pytest.mark.parametrize('make,match', [
    (lambda p: p[:2], 'at least 3 beams'),
    (lambda p: np.where(np.arange(p.shape[1])[None, :, None] == 3, np.nan, p), 'NaN'),
    (lambda p: p * np.array([1.0, 0.0, 1.0]), 'span'),  # every beam in the x-z plane
    (lambda p: p.__setitem__((0, 4), p[0, 4] + [0.5, 0.5, 0.0]) or p, 'beam 0 do not lie on a line'),
    (lambda p: p * np.array([[[1, 1, 1]], [[1, 1, -1]], [[1, 1, 1]], [[1, 1, 1]]]), 'both up and down'),
    (lambda p: p.__setitem__((1, 0), 0.0) or p, 'zero distance'),
    (lambda p: p[:, ::-1], 'increase'),
    (lambda p: p * np.array([[[1.0]], [[1.1]], [[1.0]], [[1.0]]]) ** np.arange(1, 7)[None, :, None] / 1.0,
     'line|ranges'),
])
def test_degenerate_geometry_raises(make, match):
    head = ADCPHead(4, 20.0, 'down', np.arange(2.0, 8.0))
    p = make(head.cell_offsets().copy())
    with pytest.raises(ValueError, match=match):
        head_geometry_from_cells(p[..., 0], p[..., 1], p[..., 2])


# ---------------------------------------------------------------- beam -> instrument

@pytest.mark.parametrize('n_beams,orientation', HEADS)
def test_uniform_flow_exact(n_beams, orientation):
    rng = np.random.default_rng(n_beams)
    head = ADCPHead(n_beams, 25.0, orientation, np.arange(1.0, 21.0), azimuth_offset=10.0)
    e = head_geometry_from_cells(*_cells(head, float)).beam_vectors
    U = rng.normal(size=(20, 3))  # a different uniform flow in every cell
    b = np.einsum('jm,cm->jc', e, U)
    v, err, ok = beam_to_instrument(b, e)
    assert ok.all()
    np.testing.assert_allclose(v, U, atol=1e-12)
    if n_beams == 3:
        assert np.isnan(err).all()  # no redundancy
    else:
        np.testing.assert_allclose(err, 0.0, atol=1e-12)


def test_error_velocity_is_the_rdi_pair_difference():
    beta = np.deg2rad(20.0)
    for n in (4, 5):
        head = ADCPHead(n, 20.0, 'down', [5.0])
        e = head.beam_vectors
        b = e @ np.array([0.3, 0.1, -0.02])
        d = np.array([0.04, -0.01, 0.02, 0.03] + [0.0] * (n - 4))  # not a uniform flow
        v, err, ok = beam_to_instrument((b + d)[:, None], e)
        # pairs (0, 2) and (1, 3): difference of their sums over 2 sqrt(2) sin(beta)
        expected = ((d[0] + d[2]) - (d[1] + d[3])) / (2 * np.sqrt(2) * np.sin(beta))
        assert err[0] == pytest.approx(expected, rel=1e-12)
        # the least-squares solution for the non-uniform beams
        ref = np.linalg.lstsq(e, b + d, rcond=None)[0]
        np.testing.assert_allclose(v[0], ref, atol=1e-12)


def test_three_beam_solutions_and_invalid_cells():
    head = ADCPHead(4, 20.0, 'up', np.arange(1.0, 6.0))
    e = head.beam_vectors
    U = np.array([0.5, -0.25, 0.1])
    b = np.tile((e @ U)[:, None], (1, 5))
    b[0, 1] = np.nan                      # one beam missing: 3-beam solution
    b[2, 2] = np.nan
    b[[1, 3], 3] = np.nan                 # two missing: invalid
    v, err, ok = beam_to_instrument(b, e)
    assert ok.tolist() == [True, True, True, False, True]
    np.testing.assert_allclose(v[ok], np.tile(U, (4, 1)), atol=1e-12)
    assert np.isnan(v[3]).all()
    assert np.isfinite(err[[0, 4]]).all() and np.isnan(err[[1, 2, 3]]).all()
    # a 3-beam head has no spare beam
    h3 = ADCPHead(3, 20.0, 'down', [1.0, 2.0])
    b3 = np.tile((h3.beam_vectors @ U)[:, None], (1, 2))
    b3[1, 0] = np.nan
    v3, _, ok3 = beam_to_instrument(b3, h3.beam_vectors)
    assert ok3.tolist() == [False, True]
    # a 5-beam head: the vertical beam missing keeps the error velocity, a slanted one does not
    h5 = ADCPHead(5, 25.0, 'down', [1.0, 2.0, 3.0])
    b5 = np.tile((h5.beam_vectors @ U)[:, None], (1, 3))
    b5[4, 0] = np.nan
    b5[1, 1] = np.nan
    b5[[0, 4], 2] = np.nan
    v5, err5, ok5 = beam_to_instrument(b5, h5.beam_vectors)
    assert ok5.tolist() == [True, True, False]
    np.testing.assert_allclose(v5[:2], np.tile(U, (2, 1)), atol=1e-12)
    assert np.isfinite(err5[0]) and np.isnan(err5[1])


def test_correlation_threshold():
    head = ADCPHead(4, 20.0, 'down', np.arange(1.0, 5.0))
    b = np.tile((head.beam_vectors @ [0.1, 0.2, 0.0])[:, None], (1, 4))
    corr = np.full(b.shape, 120.0)
    corr[0, 1] = 50.0                 # one weak beam: 3-beam solution
    corr[:2, 2] = 30.0                # two weak beams: invalid
    corr[3, 3] = np.nan               # unknown correlation counts as below
    _, _, ok = beam_to_instrument(b, head.beam_vectors, corr, 64.0)
    assert ok.tolist() == [True, True, False, True]
    _, _, ok = beam_to_instrument(b, head.beam_vectors, corr, None)
    assert ok.all()
    with pytest.raises(ValueError):
        beam_to_instrument(b[:3], head.beam_vectors)


def test_instrument_to_earth():
    R = rpy_to_matrix(0.1, -0.2, 1.0)
    v = np.random.default_rng(0).normal(size=(7, 3))
    np.testing.assert_allclose(instrument_to_earth(v, R), (R @ v.T).T, atol=1e-15)
    # rpy: fixed axes x, y, z = Rz Ry Rx
    np.testing.assert_allclose(R, _rot([0, 0, 1], 1.0) @ _rot([0, 1, 0], -0.2) @ _rot([1, 0, 0], 0.1), atol=1e-14)


# ---------------------------------------------------------------- attitude

def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = _rot(rng.normal(size=3), rng.uniform(-np.pi, np.pi))
        q = matrix_to_quaternion(R)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)
    # ROS order (x, y, z, w): 90 deg about z
    q = [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    np.testing.assert_allclose(quaternion_to_matrix(q), rotation_z(np.pi / 2), atol=1e-15)


def test_slerp_constant_rate_rotation():
    axis = np.array([0.3, -0.5, 0.8])
    R0 = rpy_to_matrix(0.2, 0.1, -2.0)
    q0 = matrix_to_quaternion(R0)
    q1 = matrix_to_quaternion(_rot(axis, 0.6) @ R0)
    for f in (0.0, 0.25, 0.5, 0.9, 1.0):
        np.testing.assert_allclose(quaternion_to_matrix(slerp(q0, q1, f)), _rot(axis, 0.6 * f) @ R0, atol=1e-12)
    # the shorter arc when the quaternions are in opposite hemispheres
    np.testing.assert_allclose(quaternion_to_matrix(slerp(q0, -q1, 0.5)), _rot(axis, 0.3) @ R0, atol=1e-12)


def test_attitude_buffer_statuses():
    buf = AttitudeBuffer(keep_s=10.0, max_gap_s=0.5)
    assert buf.lookup(0).status == EMPTY
    axis = np.array([0.0, 1.0, 1.0])
    rate = 0.2  # rad/s
    s = 10**9
    times = [int(i * 0.1 * s) for i in range(0, 51)]  # 0 .. 5 s at 10 Hz
    for t in reversed(times):  # out of order is fine
        buf.add(t, matrix_to_quaternion(_rot(axis, rate * t / s)))
    assert len(buf) == 51 and buf.oldest_ns == 0 and buf.newest_ns == 5 * s
    a = buf.lookup(int(2.345 * s))
    assert a.status == COVERED and a.offset_s == 0.0
    np.testing.assert_allclose(a.rotation, _rot(axis, rate * 2.345), atol=1e-12)
    a = buf.lookup(int(5.2 * s))
    assert a.status == NOT_YET and a.offset_s == pytest.approx(-0.2)
    np.testing.assert_allclose(a.rotation, _rot(axis, rate * 5.0), atol=1e-12)
    buf.add(int(15.0 * s), matrix_to_quaternion(np.eye(3)))  # forgets what is older than 5 s
    assert buf.oldest_ns == 5 * s
    assert buf.lookup(int(4.0 * s)).status == TOO_OLD
    assert buf.lookup(int(10.0 * s)).status == GAP  # 5 .. 15 s is wider than max_gap_s
    buf.add(int(15.0 * s), matrix_to_quaternion(rotation_z(0.5)))  # a repeated stamp replaces
    assert len(buf) == 2
    np.testing.assert_allclose(buf.lookup(15 * s).rotation, rotation_z(0.5), atol=1e-12)
    with pytest.raises(ValueError):
        buf.add(16 * s, [0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        buf.add(16 * s, [np.nan, 0.0, 0.0, 1.0])


def test_tilted_mounting_gives_the_nearest_symmetric_head():
    head = ADCPHead(5, 25.0, 'down', np.arange(1.0, 6.0), azimuth_offset=45.0)
    g = head_geometry_from_cells(*_cells(head))
    R = rpy_to_matrix(np.deg2rad(3.0), 0.0, np.deg2rad(10.0))  # 3 deg of roll in the mounting
    approx, exact = g.adcp_head(rotation=R)
    assert not exact and approx.n_beams == 5 and approx.orientation == 'down'
    assert approx.beam_angle == pytest.approx(25.0, abs=0.1)
    assert approx.azimuth_offset == pytest.approx(55.0, abs=0.5)
    level, exact = g.adcp_head(rotation=rpy_to_matrix(0.0, 0.0, np.deg2rad(10.0)))
    assert exact and level.azimuth_offset == pytest.approx(55.0, abs=1e-4)


def test_attitude_buffer_extrapolates_a_little_past_the_newest_sample():
    from wavebias_ros.adcp_processing import COVERED, NOT_YET, AttitudeBuffer, matrix_to_quaternion, rpy_to_matrix
    buf = AttitudeBuffer(max_gap_s=0.5, max_extrapolation_s=0.05)
    rate = 0.2  # rad/s of roll
    for i in range(3):
        buf.add(i * 25_000_000, matrix_to_quaternion(rpy_to_matrix(rate * i * 0.025, 0.0, 0.3)))
    got = buf.lookup(2 * 25_000_000 + 20_000_000)  # 20 ms past the newest
    assert got.status == COVERED
    # slerp takes the normalised-linear branch for tiny arcs: exact to ~1e-7 here
    np.testing.assert_allclose(got.rotation, rpy_to_matrix(rate * 0.07, 0.0, 0.3), atol=1e-6)
    assert buf.lookup(2 * 25_000_000 + 60_000_000).status == NOT_YET
    assert AttitudeBuffer(max_extrapolation_s=0.0).lookup(0).status != COVERED
