"""The correction node's processor: profiles from a simulated ASV, malformed input, waiting,
parameters. Messages are built here from the scenario arrays (no DDS)."""
import array
import time

import numpy as np
import pytest

pytest.importorskip('sensor_msgs.msg')
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import TwistWithCovarianceStamped  # noqa: E402
from sensor_msgs.msg import FluidPressure, Imu  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from wavebias_ros.adcp_processing import matrix_to_quaternion, rpy_to_matrix  # noqa: E402
from wavebias_ros.beam_geometry import ADCPHead  # noqa: E402
from wavebias_ros.directions import rotation_z  # noqa: E402
from wavebias_ros.ros.nodes.correction_processor import (  # noqa: E402
    ATTITUDE, GPS_VEL, OUT_ATTITUDE, OUT_BIAS, OUT_CORRECTED, PINGS, PRESSURE, SEA_STATE, SPECTRUM,
    CorrectionProcessor)
from wavebias_ros.ros.wire.messages import ns_to_stamp, stamp_to_ns  # noqa: E402
from wavebias_ros.ros.wire.pointcloud import make_cloud, read_cloud  # noqa: E402
from wavebias_ros.ros.nodes.processor import ParameterError  # noqa: E402
from wavebias_ros.scenarios import fourier_coefficients, simulate_scenario  # noqa: E402
from wavebias_ros.spectra import DirectionalSpectrum, jonswap  # noqa: E402


def Correction(params=None):
    """The processor as `wavebias process` runs it: bias predictions inline, deterministic."""
    return CorrectionProcessor({'asynchronous': False, **(params or {})})

T0 = 1_700_000_000 * 10**9
OUTPUTS = (OUT_ATTITUDE, OUT_CORRECTED, OUT_BIAS)
OUT_AVERAGED = 'wavebias/profile/averaged'


def ns(t):
    return T0 + int(round(t * 1e9))


def header(t, frame_id):
    return Header(stamp=ns_to_stamp(ns(t)), frame_id=frame_id)


def ping_msg(t, offsets, velocity, correlation=None, frame_id='adcp_link'):
    f = {'x': offsets[..., 0], 'y': offsets[..., 1], 'z': offsets[..., 2], 'velocity': velocity}
    if correlation is not None:
        f['correlation'] = correlation
    return make_cloud(header(t, frame_id), {k: np.asarray(v, np.float32) for k, v in f.items()})


def imu_msg(t, R):
    m = Imu()
    m.header = header(t, 'enu')
    q = matrix_to_quaternion(R)
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(v) for v in q)
    return m


def spectrum_msg(t, spec):
    a1, b1, a2, b2 = fourier_coefficients(spec)
    f = spec.frequency
    cols = dict(frequency=f, energy=spec.frequency_spectrum(), a1=a1, b1=b1, a2=a2, b2=b2,
                direction=np.zeros_like(f), spread=np.zeros_like(f), check=np.ones_like(f))
    return make_cloud(header(t, 'enu'), {k: np.asarray(v, np.float32) for k, v in cols.items()})


def sea_state_msg(t, gamma, source='estimated'):
    st = DiagnosticStatus(name='wavebias: sea state', level=DiagnosticStatus.OK,
                          values=[KeyValue(key='hs_m', value='2.0'), KeyValue(key='gamma', value=str(gamma)),
                                  KeyValue(key='gamma_source', value=source)])
    return DiagnosticArray(header=header(t, ''), status=[st])


def run(proc, msgs, flush=True):
    """Feed (t_s, topic, msg) in order (now = the stamp); outputs per topic, read back."""
    out = {k: [] for k in OUTPUTS + (OUT_AVERAGED,)}
    for t, topic, m in msgs:
        for tp, mm in proc.handle(topic, m, ns(t)):
            out.setdefault(tp, []).append(mm)
    if flush:
        for tp, mm in proc.flush():
            out.setdefault(tp, []).append(mm)
    return out


def rc(m):
    return read_cloud(m, required=())


def fields(msgs, name):
    return np.array([rc(m)[name][0] for m in msgs], float)


def mean_valid(msgs, name):
    a = fields(msgs, name)
    a[fields(msgs, 'valid') == 0] = np.nan
    return np.nanmean(a, axis=0)


# ------------------------------------------------------------------ the simulated ASV

@pytest.fixture(scope='module')
def asv():
    sd = simulate_scenario('asv_down', 300.0, seed=1)
    tr = sd.truth
    msgs = [(0.0, SPECTRUM, spectrum_msg(0.0, tr['spectrum']))]
    # pings first at equal stamps, so each ping waits for the attitude sample of its own time
    msgs += [(p['time'], PINGS, ping_msg(p['time'], p['offsets'], p['velocity'], p['correlation']))
             for p in sd.pings]
    msgs += [(t, ATTITUDE, imu_msg(t, R)) for t, R in zip(tr['time'], tr['attitude'])]
    msgs.sort(key=lambda m: m[0])
    params = {'platform_depth_m': 0.3, 'propulsion_mps': 0.8, 'gamma': 'hydrostatic'}
    proc = Correction(params)
    t0 = time.perf_counter()
    out = run(proc, msgs)
    elapsed = time.perf_counter() - t0
    return dict(sd=sd, msgs=msgs, params=params, proc=proc, out=out, elapsed=elapsed)


def test_every_ping_one_message_per_output_with_its_stamp(asv):
    out, sd = asv['out'], asv['sd']
    stamps = [ns(p['time']) for p in sd.pings]
    for tp in OUTPUTS:
        assert len(out[tp]) == len(sd.pings)
        assert [stamp_to_ns(m.header.stamp) for m in out[tp]] == stamps
        assert {m.header.frame_id for m in out[tp]} == {'enu'}
        assert {m.height for m in out[tp]} == {1} and {m.width for m in out[tp]} == {30}
    assert [f.name for f in out[OUT_ATTITUDE][0].fields] == ['z', 'u', 'v', 'w', 'error', 'valid', 'reference', 'flags']
    assert [f.name for f in out[OUT_BIAS][0].fields] == [
        'z', 'motion_u', 'motion_v', 'sweep_u', 'sweep_v', 'rotation_u', 'rotation_v', 'total_u', 'total_v',
        'uncertainty_u', 'uncertainty_v', 'attitude_uncertainty_u', 'attitude_uncertainty_v', 'valid']
    assert asv['proc'].counts['flagged'] == 0 and asv['proc'].counts['dropped'] == 0
    np.testing.assert_allclose(fields(out[OUT_ATTITUDE], 'z')[0], -0.3 - np.arange(2.0, 32.0), atol=1e-5)
    assert (fields(out[OUT_ATTITUDE], 'reference') == 0).all()
    assert fields(out[OUT_ATTITUDE], 'valid').mean() > 0.97  # a few dropouts


def test_attitude_corrected_profile_is_the_true_attitude_rotation(asv):
    """Every fully valid cell: v = R(t) M b, to float32 rounding."""
    sd, out = asv['sd'], asv['out']
    head = sd.scenario.heads[0].head
    M = head.beam_to_instrument
    R = sd.truth['attitude'][::10]  # truth at 10 Hz, pings at 1 Hz on the same times
    assert np.allclose(sd.truth['time'][::10], [p['time'] for p in sd.pings])
    b = np.array([p['velocity'] for p in sd.pings]).astype(np.float32).astype(float)
    expected = np.einsum('tab,bj,tjc->tca', R, M, b)
    got = np.stack([fields(out[OUT_ATTITUDE], k) for k in 'uvw'], -1)
    ok = np.isfinite(expected).all(-1)
    np.testing.assert_allclose(got[ok], expected[ok], atol=2e-6)
    # 3-beam solutions where one beam dropped out
    valid = fields(out[OUT_ATTITUDE], 'valid') > 0
    one_missing = np.isnan(b).sum(1) == 1
    assert one_missing.any() and valid[one_missing].all()


def test_bias_corrected_mean_profile_is_closer_to_the_truth(asv):
    """Relative profile truth: u(z) - u(z0) - u_p (the platform's through-the-water velocity)."""
    sd, out = asv['sd'], asv['out']
    sc = sd.scenario
    z = fields(out[OUT_ATTITUDE], 'z')[0]
    cu, cv = sc.current(z)
    cu0, cv0 = sc.current(sc.platform.z0)
    up = sc.platform.propulsion_vector
    truth = np.stack([cu - cu0 - up[0], cv - cv0 - up[1]], -1)
    errors = {}
    for tp in (OUT_ATTITUDE, OUT_CORRECTED):
        mean = np.stack([mean_valid(out[tp], 'u'), mean_valid(out[tp], 'v')], -1)
        errors[tp] = np.sqrt(np.mean(np.sum((mean - truth) ** 2, -1)))
    before, after = errors[OUT_ATTITUDE], errors[OUT_CORRECTED]
    print(f'mean-profile rms error: attitude-corrected {before * 100:.2f} cm/s, '
          f'bias-corrected {after * 100:.2f} cm/s')
    assert before > 0.015          # the wave bias is there: ~2-3 cm/s
    assert after < 0.5 * before
    assert after < 0.012
    # the predicted bias is that of the true sea (predicted from the true wave field)
    bias = np.stack([mean_valid(out[OUT_BIAS], 'total_u'), mean_valid(out[OUT_BIAS], 'total_v')], -1)
    true_bias = sd.truth['bias'][0]['total'][:, :2]
    np.testing.assert_allclose(bias, true_bias, atol=0.03 * np.abs(true_bias).max())
    # bias-corrected = attitude-corrected - bias (horizontal), w passed through
    for k in 'uv':
        d = fields(out[OUT_ATTITUDE], k) - fields(out[OUT_CORRECTED], k) - fields(out[OUT_BIAS], f'total_{k}')
        assert np.nanmax(np.abs(d)) < 1e-6
    np.testing.assert_array_equal(fields(out[OUT_ATTITUDE], 'w'), fields(out[OUT_CORRECTED], 'w'))


def test_deterministic(asv):
    again = run(Correction(asv['params']), asv['msgs'])
    for tp in OUTPUTS:
        assert [bytes(m.data) for m in again[tp]] == [bytes(m.data) for m in asv['out'][tp]]


def test_gps_referencing(asv):
    sd = asv['sd']
    pings = sd.pings[:40]
    gps = []
    for p in pings:  # GPS at the ping times and half-way: linear interpolation is exact here
        for dt in (0.0, 0.5):
            m = TwistWithCovarianceStamped()
            m.header = header(p['time'] + dt, 'enu')
            m.twist.twist.linear.x = 1.0 + 0.1 * (p['time'] + dt)
            m.twist.twist.linear.y = -0.5
            gps.append((p['time'] + dt, GPS_VEL, m))
    base = [m for m in asv['msgs'] if m[0] <= pings[-1]['time'] + 0.2]
    rel = run(Correction(asv['params']), base)
    proc = Correction({**asv['params'], 'reference': 'gps'})
    ab = run(proc, sorted(base + gps, key=lambda m: m[0]))
    stokes = proc._predictor.predict(proc._geometries[next(iter(proc._geometries))].head,
                                     _state(proc)).platform_stokes
    t = np.array([p['time'] for p in pings])
    for tp in (OUT_ATTITUDE, OUT_CORRECTED):
        assert (fields(ab[tp], 'reference') == 1).all()
        du = fields(ab[tp], 'u') - fields(rel[tp], 'u')
        dv = fields(ab[tp], 'v') - fields(rel[tp], 'v')
        np.testing.assert_allclose(np.nanmean(du, 1), 1.0 + 0.1 * t - stokes[0], atol=1e-5)
        np.testing.assert_allclose(np.nanmean(dv, 1), -0.5 - stokes[1], atol=1e-5)
    assert stokes[0] > 0.01  # the ASV's own drift, downwind
    # without a GPS message near the pings: relative, flagged
    proc = Correction({**asv['params'], 'reference': 'gps'})
    out = run(proc, base)
    assert (fields(out[OUT_ATTITUDE], 'reference') == 0).all()
    assert proc.counts['flagged'] == len(pings)


def test_upward_float_with_pressure():
    """float_up: a Lagrangian float at 20 m (pressure), upward 4-beam head, inertial tilt."""
    sd = simulate_scenario('float_up', 300.0, seed=2)
    sc, tr = sd.scenario, sd.truth
    msgs = [(0.0, SPECTRUM, spectrum_msg(0.0, tr['spectrum']))]
    msgs += [(t, PRESSURE, FluidPressure(header=header(t, 'adcp_link'), fluid_pressure=float(p)))
             for t, p in zip(sd.pressure['time'], sd.pressure['fluid_pressure'])]
    msgs += [(p['time'], PINGS, ping_msg(p['time'], p['offsets'], p['velocity'])) for p in sd.pings]
    msgs += [(t, ATTITUDE, imu_msg(t, R)) for t, R in zip(tr['time'], tr['attitude'])]
    msgs.sort(key=lambda m: m[0])
    proc = Correction({'gamma': 'inertial'})  # depth from pressure, platform_depth_m = 0
    out = run(proc, msgs)
    assert proc.counts['flagged'] == 0 and len(out[OUT_BIAS]) == len(sd.pings)
    z = fields(out[OUT_ATTITUDE], 'z')
    np.testing.assert_allclose(z, np.tile(sc.platform.z0 + sc.heads[0].head.signed_ranges, (z.shape[0], 1)),
                               atol=0.01)  # 10 Pa of pressure noise is 1 mm
    cu, cv = sc.current(z[0])
    cu0, cv0 = sc.current(sc.platform.z0)
    truth = np.stack([cu - cu0, cv - cv0], -1)
    err = {tp: np.sqrt(np.mean(np.sum((np.stack([mean_valid(out[tp], 'u'), mean_valid(out[tp], 'v')], -1)
                                       - truth) ** 2, -1))) for tp in (OUT_ATTITUDE, OUT_CORRECTED)}
    print(f'float_up mean-profile rms error: attitude-corrected {err[OUT_ATTITUDE] * 100:.2f} cm/s, '
          f'bias-corrected {err[OUT_CORRECTED] * 100:.2f} cm/s')
    assert err[OUT_CORRECTED] < 0.75 * err[OUT_ATTITUDE]
    bias = np.stack([mean_valid(out[OUT_BIAS], 'total_u'), mean_valid(out[OUT_BIAS], 'total_v')], -1)
    true_bias = tr['bias'][0]['total'][:, :2]  # of the jittered frequencies of the simulated sea
    np.testing.assert_allclose(bias, true_bias, atol=0.05 * np.abs(true_bias).max())


def test_scenario_bag_messages_gps_referenced_to_the_eulerian_current(asv):
    """The lead's scenario messages (truth attitude and spectrum remapped onto the inputs), GPS
    referencing: the absolute bias-corrected profile estimates the Eulerian current itself."""
    from wavebias_ros.ros.bag.scenario import scenario_messages
    sd = asv['sd']
    remap = {'truth/attitude': ATTITUDE, 'truth/spectrum': SPECTRUM, 'adcp/pings': PINGS, 'gps/vel': GPS_VEL}
    msgs = [(remap[topic], m, t) for topic, m, t in scenario_messages(sd) if topic in remap]
    # scenario_messages is not in stamp order at the time of writing (its slow truth stream
    # yields every truth/current before the first truth/spectrum): order by stamp here
    msgs.sort(key=lambda m: m[2])
    proc = Correction({**asv['params'], 'reference': 'gps'})
    out = {k: [] for k in OUTPUTS}
    for topic, m, t in msgs:
        for tp, mm in proc.handle(topic, m, t):
            out.setdefault(tp, []).append(mm)
    for tp, mm in proc.tick(msgs[-1][2] + 10**9):
        out[tp].append(mm)
    assert len(out[OUT_CORRECTED]) == len(sd.pings)
    assert proc.counts['flagged'] == 1 and proc.ping_counts['no_spectrum'] == 1  # the first ping: t = 0
    assert (fields(out[OUT_CORRECTED], 'reference') == 1).all()
    z = fields(out[OUT_ATTITUDE], 'z')[0]
    truth = np.stack(sd.scenario.current(z), -1)
    err = {tp: np.sqrt(np.mean(np.sum((np.stack([mean_valid(out[tp], 'u'), mean_valid(out[tp], 'v')], -1)
                                       - truth) ** 2, -1))) for tp in (OUT_ATTITUDE, OUT_CORRECTED)}
    print(f'GPS-referenced mean-profile rms error against the Eulerian current: attitude-corrected '
          f'{err[OUT_ATTITUDE] * 100:.2f} cm/s, bias-corrected {err[OUT_CORRECTED] * 100:.2f} cm/s')
    assert err[OUT_CORRECTED] < 0.5 * err[OUT_ATTITUDE] and err[OUT_CORRECTED] < 0.012


def _state(proc):
    from wavebias_ros.bias_correction import PlatformState
    return PlatformState(depth=0.3, tilt='hydrostatic', propulsion=0.8, heading=60.0)


# ------------------------------------------------------------------ small synthetic pings

HEAD = ADCPHead(4, 20.0, 'down', np.arange(1.0, 51.0))
U = np.array([0.3, -0.1, 0.0])


def _ping(t, velocity=None, head=HEAD, R=None, correlation=None, frame_id='adcp_link'):
    """A ping of a uniform flow U (ENU) seen from attitude R (ENU <- head; default `_level`'s)."""
    e = head.beam_vectors
    R = rotation_z(np.deg2rad(30.0)) if R is None else R
    if velocity is None:
        velocity = np.tile(((R @ e.T).T @ U)[:, None], (1, head.ranges.size))
    return ping_msg(t, head.cell_offsets(), velocity, correlation, frame_id)


def _spectrum():
    f = np.linspace(0.05, 0.4, 24)
    return DirectionalSpectrum.from_frequency_spectrum(f, jonswap(f, 1.5, 8.0), 270.0, 30.0, 24)


def _level(t):
    return imu_msg(t, rotation_z(np.deg2rad(30.0)))  # heading 60


def _levels(t0, t1, rate=10.0):
    """Attitude messages (heading 60, level) from t0 to t1 at ``rate``."""
    return [(t0, ATTITUDE, _level(t)) for t in np.arange(t0, t1 + 1e-9, 1.0 / rate)]


def test_malformed_pings_still_give_one_message_per_output():
    proc = Correction({'platform_depth_m': 1.0})
    good = _ping(1.0)
    no_velocity = make_cloud(header(2.0, 'adcp_link'), {k: HEAD.cell_offsets()[..., i].astype(np.float32)
                                                         for i, k in enumerate('xyz')})
    short = _ping(3.0)
    short.data = array.array('B', bytes(short.data)[:-7])
    nans = _ping(4.0, velocity=np.full((4, 50), np.nan))
    bad_geometry = _ping(5.0, head=ADCPHead(4, 20.0, 'down', np.arange(1.0, 51.0)))
    p = HEAD.cell_offsets().copy()
    p[1] *= -1.0  # one beam looking up
    bad_geometry = ping_msg(5.0, p, np.zeros((4, 50)))
    empty = make_cloud(header(6.0, 'adcp_link'), {k: np.zeros((0, 0), np.float32) for k in ('x', 'y', 'z', 'velocity')})
    two_beams = ping_msg(7.0, HEAD.cell_offsets()[:2], np.zeros((2, 50)))
    not_a_cloud = Imu()
    not_a_cloud.header = header(8.0, 'adcp_link')
    msgs = _levels(0.0, 10.0) + [(0.5, SPECTRUM, spectrum_msg(0.5, _spectrum()))]
    msgs += [(t, PINGS, m) for t, m in [(1.0, good), (2.0, no_velocity), (3.0, short), (4.0, nans),
                                        (5.0, bad_geometry), (6.0, empty), (7.0, two_beams), (8.0, not_a_cloud)]]
    out = run(proc, msgs)
    for tp in OUTPUTS:
        assert len(out[tp]) == 8
        assert [stamp_to_ns(m.header.stamp) for m in out[tp]] == [ns(t) for t in range(1, 9)]
    widths = [m.width for m in out[OUT_ATTITUDE]]
    assert widths == [50, 50, 0, 50, 50, 0, 50, 0]
    valid = [read_cloud(m, required=())['valid'] for m in out[OUT_CORRECTED]]
    assert valid[0].all() and not any(v.any() for v in valid[1:])
    # where cells are known, z is still given
    np.testing.assert_allclose(rc(out[OUT_ATTITUDE][1])['z'][0], -1.0 - HEAD.ranges, atol=1e-5)
    assert proc.counts['flagged'] == 7 and proc.counts['dropped'] == 0
    assert proc.ping_counts['malformed'] == 7 - 1  # the NaN ping is well formed, just empty
    np.testing.assert_allclose(fields(out[OUT_ATTITUDE][:1], 'u')[0], U[0], atol=1e-5)


def test_pings_wait_for_attitude_and_are_flagged_not_lost():
    proc = Correction({'attitude_timeout_s': 0.5})
    assert run(proc, [(1.0, PINGS, _ping(1.0))], flush=False)[OUT_ATTITUDE] == []  # held
    # attitude covering the ping arrives: processed, not flagged
    out = run(proc, [(1.1, ATTITUDE, _level(0.9)), (1.1, ATTITUDE, _level(1.05))], flush=False)
    assert len(out[OUT_ATTITUDE]) == 1 and proc.ping_counts['nearest_attitude'] == 0
    assert rc(out[OUT_ATTITUDE][0])['valid'].all()
    np.testing.assert_allclose(rc(out[OUT_ATTITUDE][0])['u'], U[0], atol=1e-5)
    assert not rc(out[OUT_CORRECTED][0])['valid'].any()  # but no spectrum yet:
    assert not rc(out[OUT_BIAS][0])['valid'].any()
    assert proc.ping_counts['no_spectrum'] == 1 and proc.counts['flagged'] == 1  # flagged
    # a ping after the newest attitude, and attitude stops: the data clock releases it
    out = run(proc, [(1.2, PINGS, _ping(1.2))], flush=False)
    assert out[OUT_ATTITUDE] == [] and len(proc._pending) == 1
    out = run(proc, [(1.8, PRESSURE, FluidPressure(header=header(1.8, 'adcp_link'),
                                                   fluid_pressure=101325.0 + 1025 * 9.81 * 2.0))],
              flush=False)
    assert len(out[OUT_ATTITUDE]) == 1
    a = rc(out[OUT_ATTITUDE][0])
    assert a['valid'].all()  # the nearest sample, 0.15 s away, within attitude_max_offset_s
    assert proc.ping_counts['nearest_attitude'] == 1
    # ... or the node's clock (tick), measured from the ping's arrival, when no data comes
    proc.handle(PINGS, _ping(3.0), ns(3.0))
    assert proc.tick(ns(3.3)) == []
    out = proc.tick(ns(3.6))
    assert len(out) == 3 and not rc(out[0][1])['valid'].any()  # 1.95 s from any attitude
    assert proc.ping_counts['no_attitude'] == 1
    # pressure set the depth of the later pings
    np.testing.assert_allclose(rc(out[0][1])['z'][0], -2.0 - HEAD.ranges, atol=1e-4)
    # pings before any attitude at all: held, then published invalid -- not lost
    proc = Correction({})
    out = run(proc, [(t, PINGS, _ping(t)) for t in (1.0, 2.0, 3.0)])
    assert len(out[OUT_ATTITUDE]) == 3 and proc.counts['flagged'] == 3
    assert not any(rc(m)['valid'].any() for m in out[OUT_ATTITUDE])


def test_pings_before_spectrum_keep_attitude_corrected_values():
    proc = Correction({'platform_depth_m': 0.5})
    msgs = _levels(0.0, 9.0) + [
            (1.0, PINGS, _ping(1.0)), (2.0, SPECTRUM, spectrum_msg(2.0, _spectrum())), (3.0, PINGS, _ping(3.0))]
    out = run(proc, msgs)
    a = [rc(m) for m in out[OUT_ATTITUDE]]
    c = [rc(m) for m in out[OUT_CORRECTED]]
    b = [rc(m) for m in out[OUT_BIAS]]
    assert proc.counts['flagged'] == 1 and proc.ping_counts['no_spectrum'] == 1
    np.testing.assert_array_equal(c[0]['u'], a[0]['u'])
    assert not c[0]['valid'].any() and not b[0]['valid'].any() and np.isnan(b[0]['total_u']).all()
    assert c[1]['valid'].all() and b[1]['valid'].all()
    np.testing.assert_allclose(c[1]['u'], a[1]['u'] - b[1]['total_u'], atol=1e-6)
    assert np.abs(b[1]['total_u']).max() > 0.005


def test_heads_parameters_and_sea_state_gamma():
    def bias_of(params, extra=(), head=HEAD, R_head=np.eye(3)):
        proc = Correction({'platform_depth_m': 1.0, **params})
        R_att = rotation_z(np.deg2rad(30.0))
        msgs = [(0.0, ATTITUDE, imu_msg(t, R_att)) for t in (0.8, 1.0, 1.2)] + [
                (0.0, SPECTRUM, spectrum_msg(0.0, _spectrum())), *extra,
                (1.0, PINGS, ping_msg(1.0, head.cell_offsets() @ R_head,
                                      np.tile(((R_att @ head.beam_vectors.T).T @ U)[:, None], (1, head.ranges.size))))]
        out = run(proc, msgs)
        assert proc.counts['flagged'] == 0, proc.warnings
        return rc(out[OUT_BIAS][0]), rc(out[OUT_ATTITUDE][0])

    hydro, att = bias_of({})
    np.testing.assert_allclose(np.c_[att['u'][0], att['v'][0]], np.tile(U[:2], (50, 1)), atol=1e-5)
    assert np.abs(hydro['sweep_u']).max() > 1e-3
    # gamma 0 estimated on the sea state: no tilt, no sweep; ignored when asked to, or when the
    # spectrum node only reports its own configured gamma
    gamma0 = [(0.5, SEA_STATE, sea_state_msg(0.5, 0.0))]
    np.testing.assert_array_equal(bias_of({'use_estimated_gamma': False}, gamma0)[0]['sweep_u'], hydro['sweep_u'])
    configured0 = [(0.5, SEA_STATE, sea_state_msg(0.5, 0.0, 'configured'))]
    np.testing.assert_array_equal(bias_of({}, configured0)[0]['sweep_u'], hydro['sweep_u'])
    est = bias_of({}, gamma0)[0]
    np.testing.assert_allclose(est['sweep_u'], 0.0, atol=1e-9)
    np.testing.assert_array_equal(bias_of({'gamma': 'none'})[0]['sweep_u'], est['sweep_u'])
    assert not np.allclose(bias_of({'gamma': 'inertial'})[0]['total_u'], hydro['total_u'])
    assert not np.allclose(bias_of({'gamma': '-0.5+0.2j'})[0]['total_u'], hydro['total_u'])
    # a head frame yawed by 90 deg with the mounting rotation that undoes it: the same result
    mount = rpy_to_matrix(0.0, 0.0, np.pi / 2)
    rotated, att2 = bias_of({'mounting_rpy_deg': [0.0, 0.0, 90.0]}, R_head=mount)
    for k in ('total_u', 'total_v', 'sweep_u', 'rotation_v'):
        np.testing.assert_allclose(rotated[k], hydro[k], atol=1e-7)
    np.testing.assert_allclose(att2['u'], att['u'], atol=1e-6)
    # bin mapping with a level head changes nothing; propulsion changes the bias
    for method in ('nearest', 'linear'):
        np.testing.assert_allclose(bias_of({'bin_mapping': method})[1]['u'], att['u'], atol=1e-6)
    assert not np.allclose(bias_of({'propulsion_mps': 1.0})[0]['total_u'], hydro['total_u'])
    # an upward 5-beam head at 20 m: cells above the mean surface have no bias
    up = ADCPHead(5, 25.0, 'up', np.arange(2.0, 26.0, 2.0))
    b_up, a_up = bias_of({'platform_depth_m': 20.0}, head=up)
    np.testing.assert_allclose(b_up['z'][0], -20.0 + up.ranges, atol=1e-5)
    assert b_up['valid'][0].tolist() == list(-20.0 + up.ranges < 0)


def test_vertical_path_parameter():
    """A depth-holding vehicle at 10 m in 30 m of water: vertical_path 'isobar' gives the isobar
    prediction (`bias_kernels.predict` with ``Platform.vertical_path``, test_vertical_path.py), whose
    motion bias differs from the material path's (measured 5.7 % of its peak for this 8 s JONSWAP sea);
    in deep water the two are one."""
    head = ADCPHead(4, 20.0, 'down', np.arange(1.0, 18.0))

    def bias_of(params):
        proc = Correction({'platform_depth_m': 10.0, 'propulsion_mps': 1.5, 'propulsion_source': 'configured',
                           **params})
        R_att = rotation_z(np.deg2rad(30.0))
        msgs = [(0.0, ATTITUDE, imu_msg(t, R_att)) for t in (0.8, 1.0, 1.2)] + [
                (0.0, SPECTRUM, spectrum_msg(0.0, _spectrum())),
                (1.0, PINGS, ping_msg(1.0, head.cell_offsets(),
                                      np.tile(((R_att @ head.beam_vectors.T).T @ U)[:, None], (1, head.ranges.size))))]
        out = run(proc, msgs)
        assert proc.counts['flagged'] == 0, proc.warnings
        return rc(out[OUT_BIAS][0])

    mat = bias_of({'water_depth_m': 30.0})
    iso = bias_of({'water_depth_m': 30.0, 'vertical_path': 'isobar'})
    np.testing.assert_array_equal(bias_of({'water_depth_m': 30.0, 'vertical_path': 'material'})['motion_u'],
                                  mat['motion_u'])
    d = np.abs(np.asarray(iso['motion_u']) - np.asarray(mat['motion_u'])).max()
    assert 0.03 < d / np.abs(mat['motion_u']).max() < 0.2
    np.testing.assert_allclose(bias_of({'vertical_path': 'isobar'})['total_u'], bias_of({})['total_u'],
                               rtol=1e-6, atol=1e-9)


def test_correlation_threshold_parameter():
    proc = Correction({'correlation_threshold': 64.0})
    corr = np.full((4, 50), 100.0)
    corr[:, 10:] = 30.0
    corr[0, :5] = 30.0  # one weak beam: 3-beam solution
    out = run(proc, _levels(0.5, 1.5) + [
                     (1.0, PINGS, _ping(1.0, correlation=corr))])
    valid = rc(out[OUT_ATTITUDE][0])['valid'][0]
    assert valid.tolist() == [1] * 10 + [0] * 40


@pytest.mark.parametrize('name,value', [
    ('gamma', 'steep'), ('gamma', True), ('bin_mapping', 'cubic'), ('mounting_rpy_deg', [1.0, 2.0]),
    ('mounting_rpy_deg', 'level'), ('reference', 'absolute'), ('attitude_timeout_s', -1.0),
    ('attitude_timeout_s', 0.0), ('use_estimated_gamma', 'yes'), ('n_directions', 3),
    ('correlation_threshold', -5.0), ('platform_depth_m', float('nan')), ('propulsion_mps', 'fast'),
    ('water_density', 0.0), ('no_such_parameter', 1.0), ('vertical_path', 'pressure'), ('vertical_path', 1),
])
def test_bad_parameters_name_themselves(name, value):
    with pytest.raises(ParameterError, match=name) as info:
        Correction({name: value})
    assert info.value.parameter == name


def test_parameters_have_descriptions_and_good_values_pass():
    for name, spec in CorrectionProcessor.PARAMETERS.items():
        assert spec.description, name
        assert spec.check is None or spec.check(spec.default) is None, name
    Correction({'gamma': -0.5, 'propulsion_mps': 1, 'reference': 'gps', 'bin_mapping': 'linear',
                         'mounting_rpy_deg': [0, 180, 45], 'use_estimated_gamma': True})


def test_bad_inputs_of_other_topics_never_raise():
    proc = Correction({})
    bad_imu = Imu()
    bad_imu.header = header(1.0, 'enu')
    bad_imu.orientation.w = 0.0  # zero quaternion
    no_orientation = Imu()
    no_orientation.orientation_covariance[0] = -1.0
    bad_spec = make_cloud(header(1.0, 'enu'), {'frequency': np.ones(3, np.float32)})
    nan_pressure = FluidPressure(header=header(1.0, 'head'), fluid_pressure=float('nan'))
    garbage = DiagnosticArray(status=[DiagnosticStatus(name='wavebias: sea state',
                                                       values=[KeyValue(key='gamma', value='lots')])])
    for topic, m in [(ATTITUDE, bad_imu), (ATTITUDE, no_orientation), (SPECTRUM, bad_spec),
                     (PRESSURE, nan_pressure), (SEA_STATE, garbage), (GPS_VEL, 'not a message'),
                     ('elsewhere', None)]:
        assert proc.handle(topic, m, 0) == []
    assert proc.counts['dropped'] == 4
    assert proc._predictor.spectrum is None and len(proc._attitude) == 0
    st = proc.status(0)
    assert st.level == DiagnosticStatus.WARN


def test_per_ping_processing_time_4_beams_50_cells():
    # a fixed platform state (the measured speed through the water -- here -U along x -- would be a
    # second, equally cached prediction once 30 pings are in: test_speed_through_water.py)
    proc = Correction({'platform_depth_m': 0.5, 'propulsion_source': 'configured'})
    run(proc, [(0.0, ATTITUDE, _level(0.0)), (0.0, SPECTRUM, spectrum_msg(0.0, _spectrum()))], flush=False)
    rng = np.random.default_rng(0)
    pings = []
    for i in range(200):
        t = 0.01 * (i + 1)
        v = np.tile((HEAD.beam_vectors @ rotation_z(np.deg2rad(30.0)).T @ U)[:, None], (1, 50))
        v = v + rng.normal(0, 0.03, v.shape)
        v[rng.uniform(size=v.shape) < 0.01] = np.nan
        pings.append((t, _ping(t, velocity=v)))
    for i, (t, m) in enumerate(pings):   # its cost per ping: bench/correction_accuracy.py
        proc.handle(ATTITUDE, _level(t), ns(t))
        out = proc.handle(PINGS, m, ns(t))
        # one message on each profile output (plus, every 10 s of pings, the measured speed through the water)
        assert len([o for o in out if o[0] != 'wavebias/speed_through_water']) == 3
    assert proc._predictor.n_predictions == 1   # one bias prediction, cached for every other ping


def test_runs_in_the_rclpy_shell(ros_context):
    """One ping and its attitude over DDS: three profiles back, parameters declared."""
    pytest.importorskip('rclpy')
    from rclpy.parameter import Parameter as RosParameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from wavebias_ros.ros.nodes import graph
    from wavebias_ros.ros.nodes.node import ProcessorNode

    node = ros_context.track(ProcessorNode(
        CorrectionProcessor, context=ros_context,
        parameter_overrides=[RosParameter('input_reliability', value='reliable'),
                             RosParameter('platform_depth_m', value=2.0)]))
    assert node.get_parameter('gamma').value == 'hydrostatic'
    assert node.describe_parameter('attitude_timeout_s').description
    assert node.processor.params['platform_depth_m'] == 2.0
    probe = ros_context.create_node('probe')
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    got = {k: [] for k in OUTPUTS}
    subs = [probe.create_subscription(PointCloud2, k, got[k].append, qos) for k in OUTPUTS]
    pub_ping = probe.create_publisher(PointCloud2, PINGS, qos)
    pub_att = probe.create_publisher(Imu, ATTITUDE, qos)
    ex = ros_context.create_executor(nodes=[node, probe])
    assert graph.wait_for_matched([pub_ping, pub_att], subs, executor=ex)
    pub_ping.publish(_ping(1.0))
    for t in (0.9, 1.0, 1.1):
        pub_att.publish(_level(t))
    assert graph.spin_until(ex, lambda: all(got[k] for k in OUTPUTS), timeout=5.0)
    a = rc(got[OUT_ATTITUDE][0])
    assert stamp_to_ns(got[OUT_ATTITUDE][0].header.stamp) == ns(1.0)
    np.testing.assert_allclose(a['u'], U[0], atol=1e-5)
    np.testing.assert_allclose(a['z'][0], -2.0 - HEAD.ranges, atol=1e-5)


# ------------------------------------------------------------------ averages, section 8, uncertainty

def test_ensemble_averages_and_the_section8_estimate(asv):
    """wavebias/profile/averaged: the window means of the per-ping outputs, and the paper's
    section-8 estimate: the frame-rotation bias measured from the data (attitude-corrected
    minus not), the motion bias from it through Table 1, the sweeping scaled by it."""
    params = dict(asv['params'], average_s=60.0)
    out = run(Correction(params), asv['msgs'])
    avgs = out[OUT_AVERAGED]
    stamps = np.array([stamp_to_ns(m.header.stamp) for m in out[OUT_ATTITUDE]])
    windows = sorted(set(stamps // (60 * 10**9)))
    assert [stamp_to_ns(m.header.stamp) // (60 * 10**9) - 1 for m in avgs] == windows  # stamped at the end
    for m, w in zip(avgs, windows):
        a = rc(m)
        assert [f.name for f in m.fields] == [
            'z', 'u_attitude', 'v_attitude', 'u_corrected', 'v_corrected', 'bias_u', 'bias_v',
            'uncertainty_u', 'uncertainty_v', 'rotation_measured_u', 'rotation_measured_v', 'bias2_u',
            'bias2_v', 'u_corrected2', 'v_corrected2', 'n']
        sel = [i for i, s in enumerate(stamps) if s // (60 * 10**9) == w]
        u = fields([out[OUT_ATTITUDE][i] for i in sel], 'u')
        ok = fields([out[OUT_ATTITUDE][i] for i in sel], 'valid') == 1
        np.testing.assert_allclose(a['u_attitude'].ravel(), np.nanmean(np.where(ok, u, np.nan), 0), atol=2e-6)
        np.testing.assert_array_equal(a['n'].ravel(), ok.sum(0))
        bu = fields([out[OUT_BIAS][i] for i in sel], 'total_u')
        np.testing.assert_allclose(a['bias_u'].ravel(), np.nanmean(np.where(ok, bu, np.nan), 0), atol=2e-6)
        np.testing.assert_allclose(a['u_corrected2'].ravel(), (a['u_attitude'] - a['bias2_u']).ravel(), atol=2e-6)
    # one window over the whole record: the section-8 estimate against the true sea's bias
    whole = run(Correction(dict(asv['params'], average_s=1e6)), asv['msgs'])[OUT_AVERAGED]
    assert len(whole) == 1
    a = rc(whole[0])
    true_bias = asv['sd'].truth['bias'][0]['total'][:, :2]
    b2 = np.c_[a['bias2_u'].ravel(), a['bias2_v'].ravel()]
    b1 = np.c_[a['bias_u'].ravel(), a['bias_v'].ravel()]
    rms = lambda x: float(np.sqrt(np.mean(np.sum(x ** 2, 1))))  # noqa: E731
    print(f'\nsection 8 (300 s): bias2 - truth {100 * rms(b2 - true_bias):.2f} cm/s, spectral bias - truth '
          f'{100 * rms(b1 - true_bias):.2f} cm/s, on {100 * rms(true_bias):.2f} cm/s')
    assert rms(b2 - true_bias) < 0.35 * rms(true_bias)
    assert rms(b1 - true_bias) < 0.05 * rms(true_bias)
    # measured frame rotation: the sign and size of the hydrostatic prediction (gamma < 0: along -motion)
    rot = np.c_[a['rotation_measured_u'].ravel(), a['rotation_measured_v'].ravel()]
    motion = asv['sd'].truth['bias'][0]['motion'][:, :2]
    ratio = np.sum(rot * motion) / np.sum(motion * motion)
    assert -0.6 < ratio < -0.3  # Table 1: U_f = (gamma / 2) U_wr = -U_wr / 2


def test_section8_estimator_alone():
    from wavebias_ros.profile_averaging import section8_bias
    z = np.linspace(1, 20, 20)
    motion = np.c_[-0.02 * (1 - np.exp(-0.1 * z)), 0.01 * (1 - np.exp(-0.1 * z))]
    sweep = 0.3 * motion[::-1]
    rotation = np.zeros_like(motion)
    for g in (-1.0, 1.0, -0.5):
        uf = 0.5 * g * motion  # a drifting platform, Table 1
        b2, s = section8_bias(uf, motion, sweep, rotation, g)
        np.testing.assert_allclose(b2, motion + sweep, atol=1e-12)
        assert s == pytest.approx(1.0)
        b2, s = section8_bias(1.3 * uf, motion, sweep, rotation, g)  # the data feel 30% more forcing
        np.testing.assert_allclose(b2, 1.3 * (motion + sweep), atol=1e-12)
    b2, s = section8_bias(0 * motion, motion, sweep, rotation, 0.0)  # no tilt: nothing to measure
    assert np.isnan(b2).all() and np.isnan(s)


def test_bias_uncertainty_from_the_spectrum(asv):
    from wavebias_ros.bias_correction import prediction_uncertainty
    sd = asv['sd']
    msg = spectrum_msg(0.0, sd.truth['spectrum'])
    cols = rc(msg)
    n = cols['frequency'].size
    f = {k: cols[k].ravel().astype(np.float32) for k in cols}
    f.update(energy_std=0.1 * f['energy'], a1_std=np.full(n, 0.02, np.float32),
             b1_std=np.full(n, 0.02, np.float32))
    with_std = make_cloud(msg.header, f)
    msgs = [(0.0, SPECTRUM, with_std)] + [m for m in asv['msgs'] if m[1] != SPECTRUM]
    out = run(Correction(asv['params']), msgs[:2000])
    unc = fields(out[OUT_BIAS], 'uncertainty_u')
    tot = np.hypot(fields(out[OUT_BIAS], 'total_u'), fields(out[OUT_BIAS], 'total_v'))
    ok = fields(out[OUT_BIAS], 'valid') == 1
    assert ok.any() and np.all(np.isfinite(unc[ok]))
    rel = unc[ok] / tot[ok]
    assert 0.015 < np.median(rel) < 0.1  # ~3-5% from 10% per-bin errors and a ~1.3 deg direction error
    np.testing.assert_array_equal(unc, fields(out[OUT_BIAS], 'uncertainty_v'))
    # none without the spectrum's errors
    assert np.isnan(fields(asv['out'][OUT_BIAS], 'uncertainty_u')).all()
    # a gamma error adds to the tilt terms
    b = type('B', (), {})()
    b.total = np.array([[0.02, 0.0, 0.0]])
    b.sweep = np.array([[0.01, 0.0, 0.0]])
    b.rotation = np.zeros((1, 3))
    s0 = prediction_uncertainty(b, (0.05, 0.0))[0, 0]
    s1 = prediction_uncertainty(b, (0.05, 0.0), gamma_std=0.2, tilt=-1.0)[0, 0]
    assert s0 == pytest.approx(0.001) and s1 == pytest.approx(np.hypot(0.001, 0.002))


def test_propulsion_from_the_platform_velocity_topic(asv):
    """'platform/velocity' (TwistStamped, body x = through-the-water speed) overrides
    propulsion_mps while it is fresh, for the bias prediction."""
    from geometry_msgs.msg import TwistStamped

    def vel(t, u):
        m = TwistStamped()
        m.header = header(t, 'base_link')
        m.twist.linear.x = u
        return m

    base = [m for m in asv['msgs'] if m[1] != PINGS or m[0] < asv['msgs'][0][0] + 60.0]
    t0 = base[0][0]
    total = lambda out: mean_valid(out[OUT_BIAS], 'total_u')  # noqa: E731
    # the parameter as it is (the measured speed through the water, which would replace it after 30 pings,
    # off: test_speed_through_water.py)
    params = dict(asv['params'], propulsion_source='configured')
    param08 = total(run(Correction(params), base))
    param0 = total(run(Correction(dict(params, propulsion_mps=0.0)), base))
    assert np.nanmax(np.abs(param08 - param0)) > 1e-4  # the propulsion matters here
    # a topic saying 0 m/s, every 2 s: as the parameter 0
    with0 = sorted(base + [(t0 + k * 2.0, 'platform/velocity', vel(t0 + k * 2.0, 0.0)) for k in range(40)],
                   key=lambda m: m[0])
    d = np.nanmax(np.abs(param08 - param0))
    assert np.nanmax(np.abs(total(run(Correction(params), with0)) - param0)) < 0.1 * d
    # the topic wins over the measured speed too
    assert np.nanmax(np.abs(total(run(Correction(asv['params']), with0)) - param0)) < 0.1 * d
    # stale (one sample at the start, max age 1 s): back to the parameter
    stale = sorted(base + [(t0, 'platform/velocity', vel(t0, 0.0))], key=lambda m: m[0])
    assert np.nanmax(np.abs(total(run(Correction(dict(params, propulsion_max_age_s=1.0)), stale))
                            - param08)) < 0.1 * d


def test_gps_referencing_with_the_ahrs_wave_velocity(asv):
    """reference 'gps_motion': a 1 Hz GPS carrying the drift and the wave velocity, averaged over
    gps_lowpass_s, plus the AHRS's wave velocity of the head at the ping (wavebias/motion)."""
    from nav_msgs.msg import Odometry
    sd = asv['sd']
    pings = sd.pings[20:60]
    t0, t1 = pings[0]['time'] - 20.0, pings[-1]['time'] + 20.0
    wave = lambda t: np.array([0.3 * np.sin(2 * np.pi * t / 9.0), 0.2 * np.cos(2 * np.pi * t / 7.0)])  # noqa: E731
    drift = np.array([0.6, -0.2])
    extra = []
    for t in np.arange(t0, t1, 1.0):  # GPS: over ground = drift + the platform's wave velocity
        m = TwistWithCovarianceStamped()
        m.header = header(t, 'enu')
        m.twist.twist.linear.x, m.twist.twist.linear.y = (drift + wave(t)).tolist()
        extra.append((t, GPS_VEL, m))
    for t in np.arange(t0, t1, 0.1):  # the AHRS's wave velocity of the head at 10 Hz
        o = Odometry()
        o.header = header(t, 'enu')
        o.twist.twist.linear.x, o.twist.twist.linear.y = wave(t).tolist()
        extra.append((t, 'wavebias/motion', o))
    base = [m for m in asv['msgs'] if m[0] <= pings[-1]['time'] + 0.2 and
            (m[1] != PINGS or m[0] >= pings[0]['time'])]
    rel = run(Correction(asv['params']), base)
    proc = Correction({**asv['params'], 'reference': 'gps_motion', 'gps_lowpass_s': 36.0})
    ab = run(proc, sorted(base + extra, key=lambda m: m[0]))
    stokes = proc._predictor.predict(proc._geometries[next(iter(proc._geometries))].head,
                                     _state(proc)).platform_stokes
    t = np.array([p['time'] for p in pings])
    want = drift[None] + np.array([wave(x) for x in t]) - stokes[None, :2]
    rows = [i for i, m in enumerate(ab[OUT_ATTITUDE]) if stamp_to_ns(m.header.stamp) in {ns(x) for x in t}]
    got = np.stack([np.nanmean(fields(ab[OUT_ATTITUDE], k)[rows] - fields(rel[OUT_ATTITUDE], k)[rows], 1)
                    for k in 'uv'], 1)
    assert (fields(ab[OUT_ATTITUDE], 'reference')[rows] == 1).all()
    # the 36 s average of the GPS's own waves (periods 9 and 7 s: 4 and ~5 periods) is ~0.01 m/s
    np.testing.assert_allclose(got, want, atol=0.02)
    # the plain GPS reference would carry the GPS's wave velocity sampled at 1 Hz instead
