"""The error budget of `wavebias evaluate` (issue 16): batch-means standard errors, the split of
the total error into the wave-bias residual, the attitude part, the sampling and the prediction
errors, and the truth of a heaving platform (the mean current it actually samples)."""
import numpy as np
import pytest

from wavebias_ros.evaluation import (batch_block_s, batch_means_se, error_budget, platform_current,
                                     relative_truth)


def _ar1(phi, n, rng, sigma=1.0):
    e = rng.normal(0.0, sigma, n)
    x = np.empty(n)
    x[0] = e[0] / np.sqrt(1 - phi ** 2)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x


def test_batch_means_se_of_an_ar1_series_is_the_theory():
    # AR(1), phi = 0.9, unit innovations: the SE of the mean of n samples is 1 / ((1 - phi) sqrt(n))
    rng = np.random.default_rng(7)
    phi, n = 0.9, 200_000
    x = _ar1(phi, n, rng)
    t = np.arange(n, dtype=float)
    se, nb = batch_means_se(t, x, 1000.0)
    theory = 1.0 / ((1 - phi) * np.sqrt(n))
    assert nb == 200
    assert se == pytest.approx(theory, rel=0.15)
    # the independent-sample formula is short by sqrt((1 + phi) / (1 - phi)) = 4.4
    iid = np.std(x) / np.sqrt(n)
    assert theory / iid == pytest.approx(np.sqrt((1 + phi) / (1 - phi)), rel=0.15)
    # per element of a (n, cells, 2) series, NaN-tolerant, and NaN with too few blocks
    y = np.stack([x, 2 * x], 1)[:, None, :]
    y[::7] = np.nan
    se2, _ = batch_means_se(t, y, 1000.0)
    assert se2.shape == (1, 2)
    assert se2[0, 1] == pytest.approx(2 * se2[0, 0], rel=1e-9)
    assert np.isnan(batch_means_se(t[:3000], x[:3000], 1000.0)[0])
    assert batch_block_s(3600.0) == 120.0 and batch_block_s(700.0) == 60.0


def test_the_parts_add_up_per_cell():
    rng = np.random.default_rng(3)
    n, nc = 1200, 5
    t = np.arange(n, dtype=float)
    truth = rng.normal(0, 0.1, (nc, 2))
    true_bias = rng.normal(0, 0.03, (nc, 2))
    wave = np.stack([_ar1(0.8, n, rng, 0.05) for _ in range(2 * nc)], 1).reshape(n, nc, 2)
    a_true = truth + true_bias + wave                        # the true-attitude profiles
    a = a_true + 0.01 + 0.002 * rng.normal(size=a_true.shape)  # an attitude error
    pred = true_bias * 1.05 + 0.001 * rng.normal(size=a.shape)
    c = a - pred
    a[10, 2, 0] = np.nan                                     # a missing cell is left out of every part
    b = error_budget(t, a, c, a_true, pred, truth, true_bias, block_s=60.0)
    m = {k: np.array(b[k]['mean']) for k in ('total', 'attitude', 'wave_residual', 'prediction',
                                             'realised_minus_theory', 'raw_bias', 'raw_wave_bias')}
    np.testing.assert_allclose(m['total'], m['wave_residual'] + m['attitude'], atol=1e-12)
    np.testing.assert_allclose(m['wave_residual'], m['realised_minus_theory'] - m['prediction'], atol=1e-12)
    np.testing.assert_allclose(m['raw_bias'], m['raw_wave_bias'] + m['attitude'], atol=1e-12)
    # the parts are what was put in
    assert b['attitude']['rms'] == pytest.approx(0.01 * np.sqrt(2), rel=0.02)
    assert b['prediction_ratio'] == pytest.approx(0.05, rel=0.1)
    assert b['blocks'] == 20
    # (c): the SE of the mean wave residual; the pings-as-independent figure is smaller (AR(1) 0.8)
    assert b['sampling']['rms'] == pytest.approx(b['wave_residual']['se'])
    assert b['sampling']['iid'] < 0.6 * b['sampling']['rms']
    assert b['wave_ratio'] == pytest.approx(b['wave_residual']['rms'] / b['raw_wave_bias']['rms'])


def test_the_prediction_error_takes_its_uncertainty_over_the_spectrum_window():
    """The prediction is a step function of the latest spectrum, correlated over the spectrum's
    window: its batch-means SE over 120 s blocks is far too small; over the window it is the
    scatter of the independent windows' predictions, and n/a when fewer than three fit."""
    rng = np.random.default_rng(11)
    window, n_windows = 1200.0, 30
    t = np.arange(0.0, window * n_windows, 1.0)
    nc = 4
    true_bias = np.full((nc, 2), 0.02)
    # each window's prediction is off by a random 5% of the bias, the same over the window
    err = 0.05 * 0.02 * rng.normal(size=(n_windows, nc, 2))
    pred = true_bias + err[(t // window).astype(int)]
    truth = np.zeros((nc, 2))
    a_true = true_bias + 0.003 * rng.normal(size=pred.shape)
    short = error_budget(t, a_true, a_true - pred, a_true, pred, truth, true_bias, block_s=120.0)
    long = error_budget(t, a_true, a_true - pred, a_true, pred, truth, true_bias, block_s=120.0,
                        prediction_block_s=window)
    # the theory: the SE of the mean of n_windows independent window errors, RMS over cells
    theory = 0.05 * 0.02 * np.sqrt(2) / np.sqrt(n_windows)
    assert long['prediction']['se'] == pytest.approx(theory, rel=0.3)
    assert short['prediction']['se'] < 0.5 * theory        # 120 s blocks: sqrt(10) too small
    assert long['prediction']['block_s'] == window
    # the other parts keep their blocks
    assert long['sampling']['rms'] == pytest.approx(short['sampling']['rms'])
    assert long['blocks'] == short['blocks'] == 300
    # a record of two windows: no figure, rather than one too small
    two = t < 2 * window
    b = error_budget(t[two], a_true[two], (a_true - pred)[two], a_true[two], pred[two], truth, true_bias,
                     block_s=120.0, prediction_block_s=window)
    assert np.isnan(b['prediction']['se']) and np.isfinite(b['prediction']['rms'])
    # and `wavebias evaluate` says what the figure is: the windows' scatter, a lower bound for
    # the record as a whole (waves beating more slowly than the record offset every window)
    from wavebias_ros.cli.evaluate import budget_lines
    assert 'a lower bound' in '\n'.join(budget_lines(long))
    assert 'shorter than three windows' in '\n'.join(budget_lines(b))


def test_relative_truth_uses_the_current_the_platform_samples():
    z = np.array([-2.0, -5.0])
    cur = (np.array([-5.0, -2.0, -0.3]), np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.05, 0.1]))
    old = {'platform_depth_m': 0.3, 'propulsion_east_mps': 1.0, 'propulsion_north_mps': 0.0}
    np.testing.assert_allclose(platform_current(cur, old), [0.3, 0.1])
    new = dict(old, platform_current_east_mps=0.29, platform_current_north_mps=0.095)
    np.testing.assert_allclose(relative_truth(z, cur, new), [[0.2 - 0.29 - 1.0, 0.05 - 0.095],
                                                             [0.1 - 0.29 - 1.0, -0.095]])


def test_truth_current_is_the_mean_current_the_platform_samples():
    """A heaving surface platform takes the current at its instantaneous height (the profile is
    clipped at z >= 0): the truth's platform current is that mean, not current(z0)."""
    import dataclasses

    from wavebias_ros.beam_geometry import ADCPHead
    from wavebias_ros.scenarios import SCENARIOS, Head, simulate_scenario
    from wavebias_ros.semi_analytical_model import sample_beams

    base = SCENARIOS['asv_down']  # Hs 2 m, the head 0.3 m down
    head = ADCPHead(4, 20.0, 'down', np.array([2.0]))
    sc = dataclasses.replace(base, heads=[Head('adcp_link', head)],
                             sensors=dataclasses.replace(base.sensors, gps_noise=0.0))
    data = simulate_scenario(sc, 150.0, seed=2)
    pc = data.truth['platform_current']
    # independent of the simulator's own sum: the platform velocity the beams are sampled
    # relative to, with and without the current, at the ping times
    t = np.arange(0.0, 150.0, 0.25)
    with_c = sample_beams(data.wavefield, sc.platform, head, t, current=sc.current).platform_velocity
    without = sample_beams(data.wavefield, sc.platform, head, t).platform_velocity
    sampled = (with_c - without)[:, :2].mean(0)
    np.testing.assert_allclose(pc, sampled, atol=3e-4)
    at_z0 = np.array(sc.current(sc.platform.z0))
    assert np.hypot(*(pc - at_z0)) > 8e-4   # ~0.1 cm/s: the clipping, ~5% of this bias
    # a GPS sees the same mean velocity over the ground (kinematics + the sampled current)
    gps = data.gps['velocity'][:, :2].mean(0)
    from wavebias_ros.semi_analytical_model import platform_kinematics
    kin = platform_kinematics(data.wavefield, sc.platform, data.gps['time'],
                              stokes_drift=data.truth['platform_stokes'])
    np.testing.assert_allclose(gps - kin.velocity[:, :2].mean(0), pc, atol=3e-4)
    # and the truth topic carries it
    from wavebias_ros.ros.bag.scenario import scenario_messages
    for topic, msg, _ in scenario_messages(data):
        if topic == 'truth/sea_state':
            kv = {v.key: float(v.value) for v in msg.status[0].values}
            assert kv['platform_current_east_mps'] == pytest.approx(pc[0], rel=1e-5)
            assert kv['platform_current_north_mps'] == pytest.approx(pc[1], rel=1e-5)
            break
    else:
        pytest.fail('no truth/sea_state')


# ---------------------------------------------------------------- on a processed bag

PARAMS = """
ahrs_node:
  ros__parameters:
    publish_decimation: 5
spectrum_node:
  ros__parameters:
    window_s: 120.0
    update_s: 60.0
    platform_depth_m: 0.3
    gamma: hydrostatic
correction_node:
  ros__parameters:
    platform_depth_m: 0.3
    propulsion_mps: 0.8
    gamma: hydrostatic
"""


@pytest.fixture(scope='module')
def processed(asv_down_600, tmp_path_factory):
    """conftest's 10 minutes of asv_down (simulated once for the session; test_report processes
    it too) through `wavebias process` with PARAMS."""
    from wavebias_ros.cli import main as wavebias
    d = tmp_path_factory.mktemp('budget')
    out, params = d / 'out.mcap', d / 'params.yaml'
    params.write_text(PARAMS)
    assert wavebias(['process', str(asv_down_600), '-o', str(out), '--params-file', str(params), '--quiet']) == 0
    return out


def test_evaluate_prints_the_four_parts_and_they_add_up(processed):
    from wavebias_ros.cli.evaluate import evaluate, format_summary
    r = evaluate(processed, skip_s=200.0)
    text = format_summary(r)
    for part in ('total error of the bias-corrected mean', '(a) wave-bias residual', '(b) attitude-induced',
                 '(c) sampling: SE of the mean, batch means', '(d) prediction error'):
        assert part in text, (part, text)
    (h,) = r['profiles']
    b = h['budget']
    assert 'error' not in b, b
    m = {k: np.array(b[k]['mean']) for k in ('total', 'attitude', 'wave_residual', 'prediction',
                                             'realised_minus_theory')}
    np.testing.assert_allclose(m['total'], m['wave_residual'] + m['attitude'], atol=1e-6)
    np.testing.assert_allclose(m['wave_residual'], m['realised_minus_theory'] - m['prediction'], atol=1e-6)
    # the headline is the profile the user gets: the total is evaluate's residual
    assert b['total']['rms'] == pytest.approx(h['rms_residual'], rel=1e-6)
    assert b['raw_bias']['rms'] == pytest.approx(h['rms_bias'], rel=1e-6)
    assert b['prediction']['rms'] == pytest.approx(h['prediction_error_rms'], rel=1e-3)
    # every part finite with its uncertainty; the attitude part is real (a 0.8 m/s vehicle with an
    # uncorrected accelerometer bias: a heading error of tenths of a degree)
    for part in ('total', 'attitude', 'wave_residual', 'sampling'):
        assert np.isfinite(b[part]['rms']) and np.isfinite(b[part]['se']), part
    # the prediction's uncertainty needs three spectrum windows (it is correlated over one):
    # this record's scored span holds fewer, so it is n/a, and said so
    assert b['prediction']['block_s'] == 120.0
    assert np.isfinite(b['prediction']['rms']) and np.isnan(b['prediction']['se'])
    assert 'the record is shorter than three windows' in text
    assert b['attitude']['rms'] > 1e-3
    assert r['budget']['total']['rms'] == pytest.approx(b['total']['rms'])


def test_the_true_attitude_twin_is_the_ping_processed_with_the_true_attitude(processed):
    """v* = R_true R_ahrs^T v equals the correction node's attitude-corrected profile when the node
    is fed truth/attitude instead of wavebias/attitude (bin_mapping 'none')."""
    import logging

    from rclpy.serialization import deserialize_message

    from wavebias_ros.cli.evaluate import _attitude_lookups, collect, true_attitude_twin
    from wavebias_ros.ros.bag.bagfile import BagReader
    from wavebias_ros.ros.nodes.correction_processor import OUT_ATTITUDE, CorrectionProcessor
    from wavebias_ros.ros.wire.messages import get_message, stamp_to_ns
    from wavebias_ros.ros.wire.pointcloud import read_cloud

    d = collect(processed)
    R_ahrs, R_true = _attitude_lookups(d)
    att = d['profiles']['wavebias/profile/attitude_corrected']
    stamps = np.array(sorted(att))[200:260]
    a = np.array([att[s][1] for s in stamps])
    twin = true_attitude_twin(d, stamps, a, R_ahrs, R_true)
    assert np.isfinite(twin).mean() > 0.9

    proc = CorrectionProcessor({'platform_depth_m': 0.3, 'propulsion_mps': 0.8, 'gamma': 'hydrostatic',
                                'asynchronous': False, 'average_s': 0.0}, logger=logging.getLogger('test'))
    reader = BagReader(str(processed))
    types = reader.topics()
    got = {}
    for topic, type_name, t_ns, raw in reader.messages(['adcp/pings', 'truth/attitude']):
        msg = deserialize_message(raw, get_message(type_name))
        for out_topic, out in proc.handle('wavebias/attitude' if topic == 'truth/attitude' else topic, msg, t_ns):
            if out_topic == OUT_ATTITUDE:
                c = read_cloud(out, required=('u', 'v', 'valid'))
                uv = np.stack([c['u'].ravel(), c['v'].ravel()], 1).astype(float)
                uv[c['valid'].ravel() == 0] = np.nan
                got[stamp_to_ns(out.header.stamp)] = uv
        if stamps[-1] in got:         # the pings compared are done: the rest of the bag is not needed
            break
    assert 'truth/attitude' in types
    ref = np.array([got[s] for s in stamps])
    ok = np.isfinite(ref) & np.isfinite(twin)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(twin[ok], ref[ok], atol=2e-5)   # float32 profiles
    # and it is not the AHRS's profile: the attitude error is visible at this precision
    assert np.nanmax(np.abs(a - twin)) > 1e-3
