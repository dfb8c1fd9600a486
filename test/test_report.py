"""``wavebias report``: figures and a self-contained HTML page from a processed bag.

The fixture runs ``wavebias process`` over conftest's ``asv_down_600`` (10 minutes of the
asv_down scenario, simulated once for the session: test_error_budget processes it too) with a
short spectrum window (so the bag has spectra, bias predictions and the delayed heave, and
enough bias-corrected pings -- four minutes -- for a batch-means standard error of the mean),
then writes the report once for the module.
"""
import base64
import copy
import json
import re

import numpy as np
import pytest

from wavebias_ros import report
from wavebias_ros.cli import report as report_command
from wavebias_ros.ros.bag import processed as processed_bag

PARAMS = """
ahrs_node:
  ros__parameters:
    publish_decimation: 5
    delay_s: 60.0
    delayed_block_s: 20.0
spectrum_node:
  ros__parameters:
    window_s: 180.0
    update_s: 60.0
    platform_depth_m: 0.3
    gamma: hydrostatic
correction_node:
  ros__parameters:
    platform_depth_m: 0.3
    propulsion_mps: 0.8
    gamma: hydrostatic
"""
PNGS = tuple(report.FIGURES)


@pytest.fixture(scope='module')
def processed(asv_down_600, tmp_path_factory):
    from wavebias_ros.cli import main as wavebias
    d = tmp_path_factory.mktemp('report')
    out, params = d / 'out.mcap', d / 'params.yaml'
    params.write_text(PARAMS)
    assert wavebias(['process', str(asv_down_600), '-o', str(out), '--params-file', str(params), '--quiet']) == 0
    return out


@pytest.fixture(scope='module')
def data(processed):
    return processed_bag.collect(processed)


@pytest.fixture(scope='module')
def report_dir(processed, tmp_path_factory):
    out = tmp_path_factory.mktemp('report_out') / 'rep'
    assert report_command.main([str(processed), '-o', str(out)]) == 0   # with the progress line
    return out


def _png_ok(path):
    from PIL import Image
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.format == 'PNG'
        w, h = im.size
    assert 600 <= w <= 3000 and 300 <= h <= 3000, (path.name, w, h)
    import matplotlib.image as mpimg
    a = mpimg.imread(path)
    assert a.ndim == 3 and a.shape[:2] == (h, w)
    assert float(np.std(a[..., :3])) > 0.02, f'{path.name} looks blank'


def test_report_writes_valid_figures(report_dir):
    for name in PNGS:
        _png_ok(report_dir / name)
    assert (report_dir / 'report.html').stat().st_size > 50_000
    assert json.loads((report_dir / 'report.json').read_text())['heads']


def test_html_is_self_contained_and_embeds_every_figure(report_dir):
    page = (report_dir / 'report.html').read_text(encoding='utf-8')
    assert page.startswith('<!DOCTYPE html>') and page.rstrip().endswith('</html>')
    uris = re.findall(r'<img [^>]*src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(uris) == len(PNGS)
    embedded = {base64.b64decode(u) for u in uris}
    for name in PNGS:
        assert (report_dir / name).read_bytes() in embedded, name
    # nothing fetched from elsewhere: no external scripts, styles, images or links
    assert not re.search(r'(src|href)="(?!data:)', page)
    assert '<script' not in page


def test_summary_numbers_are_those_of_evaluate(processed, report_dir):
    from wavebias_ros.cli.evaluate import evaluate
    page = (report_dir / 'report.html').read_text(encoding='utf-8')
    summary = json.loads((report_dir / 'report.json').read_text())
    skip = summary['score_skip_s']
    assert skip > 0 and 'AHRS convergence' in summary['score_skip_source']
    ev = evaluate(processed, skip)
    assert len(ev['profiles']) == len(summary['heads']) == 1
    e, h = ev['profiles'][0], summary['heads'][0]
    for key in ('rms_bias', 'rms_residual', 'rms_standard_error', 'prediction_error_rms', 'true_bias_rms'):
        assert h[key] == pytest.approx(e[key], rel=1e-9), key
        assert f'{100 * e[key]:.2f}' in page, key
    assert summary['overall']['rms_bias'] == pytest.approx(ev['rms_bias'], rel=1e-9)
    for key in ('roll_rms_deg', 'pitch_rms_deg', 'heading_rms_deg'):
        assert summary['attitude'][key] == pytest.approx(ev['attitude'][key], rel=1e-6, abs=1e-9)
    assert summary['heave']['heave_rms_m'] == pytest.approx(ev['heave']['heave_rms_m'], rel=1e-6)
    assert summary['heave_delayed']['heave_rms_m'] == pytest.approx(ev['heave_delayed']['heave_rms_m'], rel=1e-6)
    assert summary['heave_adaptive']['heave_rms_m'] == pytest.approx(ev['heave_adaptive']['heave_rms_m'], rel=1e-6)
    sea = ev['sea_state']
    assert f"{sea['hs_m']:.2f}" in page and f"{sea['tp_s']:.1f}" in page
    assert f"{sea['hs_error_percent']:+.1f}%" in page
    assert f"{ev['attitude']['pitch_rms_deg']:.3f}" in page


def test_collect_reads_every_part(data):
    assert data['spectra'] and data['truth_spectrum'] and data['sea_state'] and data['truth_sea_state']
    assert data['truth_current'] is not None
    for key in ('attitude', 'truth_attitude', 'motion', 'motion_delayed', 'truth_motion'):
        assert data[key] is not None and data[key]['stamp_ns'].size > 100, key
    (h,) = data['heads']
    assert h['name'] == 'adcp_link' and h['orientation'] == 'down'
    assert h['corr_valid'].any() and h['bias_valid'].any() and h['raw'] is not None
    assert np.nanmean(h['z0']) == pytest.approx(-0.3, abs=1e-3)
    assert set(data['diagnostics']) == {'wavebias/ahrs_node', 'wavebias/spectrum_node', 'wavebias/correction_node'}
    # the raw profile (heading only) is close to the attitude-corrected one: tilts are a few degrees
    ok = h['att_valid'] & np.all(np.isfinite(h['raw']), 2)
    d = np.abs(h['raw'][ok] - h['attitude_corrected'][ok])
    assert np.median(d) < 0.1


def test_odometry_decoder_matches_rclpy(processed):
    from wavebias_ros.ros.bag.bagfile import BagReader
    reader = BagReader(processed)
    n = 0
    for topic, type_name, _t, raw in reader.messages(['wavebias/motion', 'wavebias/motion_delayed', 'truth/motion']):
        m = reader.deserialize(type_name, raw)
        stamp, p, q, v = processed_bag._decode_odometry(raw)
        assert stamp == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        pp, o, lv = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear
        assert p == (pp.x, pp.y, pp.z) and q == (o.w, o.x, o.y, o.z) and v == (lv.x, lv.y, lv.z)
        n += 1
        if n >= 300:
            break
    assert n == 300


def test_spectrum_fields_read_by_name(data, tmp_path):
    """Extra fields are listed and ignored, missing direction/spread are computed from a1, b1,
    a missing check factor leaves its panel empty, and without a2/b2 the directional
    figure says so instead of failing."""
    d = copy.deepcopy(data)
    for s in d['spectra']:
        f = s['fields']
        for k in ('direction', 'spread', 'check'):
            f.pop(k, None)
        f['future_field'] = np.ones_like(f['frequency'])
    _png_ok(report.plot_spectrum(d, str(tmp_path / 's.png')))
    last = report._spectrum_fields(d['spectra'][-1])
    assert 'future_field' in last['other'] and last['direction'] is not None and last['check'] is None
    ref = report._spectrum_fields(data['spectra'][-1])
    ok = np.isfinite(ref['direction']) & np.isfinite(last['direction'])
    assert np.allclose(np.mod(ref['direction'][ok] - last['direction'][ok] + 180, 360) - 180, 0, atol=0.01)
    _png_ok(report.plot_directional(d, str(tmp_path / 'd.png')))
    for s in d['spectra']:
        s['fields'].pop('a2')
        s['fields'].pop('b2')
    _png_ok(report.plot_directional(d, str(tmp_path / 'd2.png')))


def test_report_without_truth(data, tmp_path):
    """A field bag (no truth topics): every figure is still drawn, the HTML has no truth rows."""
    d = copy.deepcopy(data)
    for k in ('truth_spectrum', 'truth_sea_state', 'truth_current', 'truth_attitude', 'truth_motion'):
        d[k] = None
    for h in d['heads']:
        h['truth_bias'] = h['truth_bias_z'] = None
    files = report.make_report(d, str(tmp_path / 'r'))
    for f in files[:len(PNGS)]:
        _png_ok(tmp_path / 'r' / f.split('/')[-1])
    s = json.loads((tmp_path / 'r' / 'report.json').read_text())
    assert 'rms_bias' not in s['heads'][0] and 'attitude' not in s
    assert s['heads'][0]['predicted_bias_rms'] > 0


def test_the_error_budget_is_evaluates(processed, report_dir):
    """The page and report.json carry `wavebias evaluate`'s error budget: total, (a)-(d)."""
    from wavebias_ros.cli.evaluate import evaluate
    page = (report_dir / 'report.html').read_text(encoding='utf-8')
    summary = json.loads((report_dir / 'report.json').read_text())
    ev = evaluate(processed)['budget']
    got = summary['budget']['overall']
    for part in ('total', 'wave_residual', 'attitude', 'sampling', 'prediction'):
        assert got[part]['rms'] == pytest.approx(ev[part]['rms'], rel=1e-9), part
        # an uncertainty that cannot be given (the prediction's, on a record shorter than three
        # spectrum windows) is shown as a dash, never as a number
        se = f"{100 * ev[part]['se']:.2f}" if np.isfinite(ev[part]['se']) else '–'
        assert f"{100 * ev[part]['rms']:.2f} ± {se}" in page, part
    assert np.isnan(ev['prediction']['se']) and '± nan' not in page
    assert 'Error budget' in page and '(a) wave-bias residual' in page and '(b) attitude-induced' in page
