"""``wavebias process BAG... -o OUTDIR``: a fleet's bags in parallel (a local process pool, a
dask.distributed cluster of worker processes), the manifest and --resume, the fleet summary
(Parquet and CSV), the per-bag errors of bad inputs, and ``wavebias report OUTDIR``.

The bags are short (200 s of the asv_down and float_up scenarios, a 60 s spectrum window),
simulated once for the session. Outputs are compared message by message (topic, log time,
bytes) against the single-bag form run one bag at a time.
"""
import json
import os
import shutil
from pathlib import Path

import pytest

from wavebias_ros.cli import main as wavebias

DURATION = 200.0
ASV = """
ahrs_node:
  ros__parameters:
    publish_decimation: 5
    motion_before_settled: true    # a 200 s bag: the plumbing, not the accuracy
spectrum_node:
  ros__parameters:
    window_s: 60.0
    update_s: 30.0
    platform_depth_m: 0.3
    gamma: hydrostatic
correction_node:
  ros__parameters:
    platform_depth_m: 0.3
    propulsion_mps: 0.8
    gamma: hydrostatic
"""
FLOAT = """
ahrs_node:
  ros__parameters:
    publish_decimation: 5
    motion_before_settled: true
spectrum_node:
  ros__parameters:
    window_s: 60.0
    update_s: 30.0
    platform_depth_m: 20.0
    gamma: inertial
correction_node:
  ros__parameters:
    platform_depth_m: 20.0
    gamma: inertial
"""
FLEET = (('asv_a', 'asv_down', 1), ('asv_b', 'asv_down', 2), ('float_a', 'float_up', 3))


@pytest.fixture(scope='session')
def fleet(tmp_path_factory):
    """An archive of three bags on two kinds of platform: ARCHIVE/<vehicle>/d1.mcap."""
    from wavebias_ros.ros.bag.scenario import write_scenario_bag
    from wavebias_ros.scenarios import simulate_scenario
    root = tmp_path_factory.mktemp('fleet')
    archive = root / 'archive'
    bags = []
    for vehicle, scenario, seed in FLEET:
        path = archive / vehicle / 'd1.mcap'
        path.parent.mkdir(parents=True)
        write_scenario_bag(simulate_scenario(scenario, duration=DURATION, seed=seed), path)
        bags.append(path)
    (root / 'asv.yaml').write_text(ASV)
    (root / 'float.yaml').write_text(FLOAT)
    return {'root': root, 'archive': archive, 'bags': bags, 'asv': root / 'asv.yaml', 'float': root / 'float.yaml'}


def _args(fleet):
    return ['--params-file', str(fleet['asv']), '--params-for', f'*float_*={fleet["float"]}', '--quiet']


def _messages(path):
    from wavebias_ros.ros.bag.bagfile import BagReader
    return [(m.topic, m.log_time_ns, bytes(m.data)) for m in BagReader(path).messages()]


@pytest.fixture(scope='session')
def serial(fleet):
    """Each bag by the single-bag form, one at a time: the reference outputs."""
    out = {}
    for (vehicle, _, _), bag in zip(FLEET, fleet['bags']):
        params = fleet['float'] if vehicle.startswith('float') else fleet['asv']
        o = fleet['root'] / 'serial' / f'{vehicle}.mcap'
        assert wavebias(['process', str(bag), '-o', str(o), '--params-file', str(params), '--quiet']) == 0
        out[vehicle] = o
    return out


@pytest.fixture(scope='session')
def pooled(fleet):
    outdir = fleet['root'] / 'pool'
    rc, out, _ = _run(['process', str(fleet['archive']), '-o', str(outdir), '--jobs', '2', *_args(fleet)])
    return outdir, rc, out


def _run(argv):
    import contextlib
    import io
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = wavebias(argv)
    return rc, out.getvalue(), err.getvalue()


def _read(outdir, stem='summary'):
    from wavebias_ros import fleet_summary
    return fleet_summary.read_table(str(outdir), stem)


def test_pool_outputs_are_the_bytes_of_one_bag_at_a_time(fleet, serial, pooled):
    outdir, rc, stdout = pooled
    assert rc == 0, stdout
    # one line per finished bag, and the summary line
    assert sum(1 for line in stdout.splitlines() if line.startswith('[')) == 3, stdout
    assert '3 ok, 0 truncated, 0 failed' in stdout
    for vehicle, _, _ in FLEET:
        got = outdir / f'{vehicle}__d1.mcap'          # three bags named d1: prefixed by their folder
        ref = _messages(serial[vehicle])
        assert len(ref) > 10_000
        assert _messages(got) == ref, vehicle
        assert not list(outdir.glob('*.partial*'))


def test_summary_tables(fleet, pooled):
    outdir, rc, _ = pooled
    assert rc == 0
    for name in ('summary.parquet', 'summary.csv', 'sea_state.parquet', 'sea_state.csv', 'manifest.json'):
        assert (outdir / name).is_file(), name
    s = _read(outdir)
    bags = sorted(set(s['bag']))
    assert bags == ['asv_a__d1', 'asv_b__d1', 'float_a__d1']
    # one row per (bag, head, cell): 30 cells for the surface vehicle, 16 for the float
    assert len(s['bag']) == 30 + 30 + 16
    assert set(s['status']) == {'ok'}
    assert {p for p in s['platform']} == {'asv_a', 'asv_b', 'float_a'}
    for i, b in enumerate(s['bag']):
        assert s['pings'][i] == 200 and s['duration_s'][i] > 190
        assert s['hs_m'][i] > 0.5 and s['tp_s'][i] > 4
        assert s['z_m'][i] < 0 and s['bias_mps'][i] is not None
        assert s['bias_corrected_u_mps'][i] is not None and s['rms_bias_mps'][i] > 0   # truth: an error budget
        assert s['correction_received'][i] > 0 and s['ahrs_dropped'][i] == 0
    # the CSV holds the same table as the Parquet file
    import csv
    with open(outdir / 'summary.csv', newline='') as fh:
        rows = list(csv.DictReader(fh))
    assert [r['bag'] for r in rows] == s['bag']
    assert [float(r['z_m']) for r in rows] == s['z_m']
    assert [float(r['bias_u_mps']) for r in rows] == s['bias_u_mps']
    # the sea state over time: every estimate of every bag
    sea = _read(outdir, 'sea_state')
    assert set(sea['bag']) == set(bags)
    assert all(x > 0 for x in sea['hs_m']) and len(sea['bag']) >= 3 * 4


def test_error_budget_is_what_evaluate_computes(fleet, pooled):
    from wavebias_ros.cli.evaluate import evaluate
    outdir, _, _ = pooled
    s = _read(outdir)
    i = s['bag'].index('asv_a__d1')
    r = evaluate(str(outdir / 'asv_a__d1.mcap'))
    assert s['overall_rms_bias_mps'][i] == pytest.approx(r['rms_bias'], rel=1e-9)
    assert s['overall_rms_residual_mps'][i] == pytest.approx(r['rms_residual'], rel=1e-9)
    assert s['prediction_error_rms_mps'][i] == pytest.approx(r['profiles'][0]['prediction_error_rms'], rel=1e-9)


def test_dask_cluster_of_worker_processes_gives_the_same_outputs(fleet, pooled, tmp_path):
    distributed = pytest.importorskip('distributed')
    pool_dir = pooled[0]
    out = tmp_path / 'dask'
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        pids = set(client.run(os.getpid).values())
        assert len(pids) == 2 and os.getpid() not in pids       # two worker processes, not this one
        # one bag by a file:// URL: the workers read it through fsspec
        bags = [str(fleet['bags'][0]), str(fleet['bags'][1]), fleet['bags'][2].as_uri()]
        rc = wavebias(['process', *bags, '-o', str(out), '--scheduler', cluster.scheduler_address, *_args(fleet)])
    assert rc == 0
    for vehicle, _, _ in FLEET[:2]:
        assert _messages(out / f'{vehicle}__d1.mcap') == _messages(pool_dir / f'{vehicle}__d1.mcap')
    assert _messages(out / 'float_a__d1.mcap') == _messages(pool_dir / 'float_a__d1.mcap')   # the URL's bag
    assert set(_read(out)['status']) == {'ok'}


def test_resume_skips_finished_bags_and_redoes_changed_ones(fleet, pooled, tmp_path, capsys):
    src = pooled[0]
    out = tmp_path / 'pool'
    shutil.copytree(src, out)
    before = {p.name: p.stat().st_mtime_ns for p in out.glob('*.mcap')}
    args = ['process', str(fleet['archive']), '-o', str(out), *_args(fleet)]
    # without --resume or --overwrite, existing outputs are not touched
    assert wavebias(args) == 2
    assert 'already holds the outputs' in capsys.readouterr().err
    assert wavebias(args + ['--resume']) == 0
    text = capsys.readouterr().out
    assert '0 to process' in text and '3 already done (--resume)' in text
    assert {p.name: p.stat().st_mtime_ns for p in out.glob('*.mcap')} == before
    assert len(_read(out)['bag']) == 76                       # the summary still covers every bag
    # other parameters for one vehicle: only that bag is processed again
    other = fleet['root'] / 'asv_other.yaml'
    other.write_text(ASV.replace('update_s: 30.0', 'update_s: 40.0'))
    assert wavebias(args[:-1] + ['--params-for', f'*asv_b*={other}', '--quiet', '--resume']) == 0
    text = capsys.readouterr().out
    assert '1 to process' in text and '2 already done' in text
    after = {p.name: p.stat().st_mtime_ns for p in out.glob('*.mcap')}
    assert [n for n in before if after[n] != before[n]] == ['asv_b__d1.mcap']
    m = json.loads((out / 'manifest.json').read_text())
    e = m['bags']['asv_b__d1']
    assert e['params_file'] == str(other) and e['status'] == 'ok' and e['code_sha256'] and 'git' in e
    assert e['input'] == str(fleet['bags'][1]) and e['input_fingerprint']['size'] == fleet['bags'][1].stat().st_size
    assert e['output'] == 'asv_b__d1.mcap' and e['output_size'] == (out / 'asv_b__d1.mcap').stat().st_size


@pytest.fixture(scope='session')
def bad_fleet(fleet):
    """A good bag, a truncated one, one without ADCP topic, one whose parameters file cannot be
    read (a folder), one with a malformed parameters file, and a path that does not exist."""
    from wavebias_ros.ros.bag.bagfile import BagReader, BagWriter
    d = fleet['root'] / 'bad'
    d.mkdir()
    good = fleet['bags'][0]
    shutil.copy(good, d / 'good.mcap')
    shutil.copy(good, d / 'unreadable_params.mcap')
    shutil.copy(good, d / 'malformed_params.mcap')
    data = good.read_bytes()
    (d / 'truncated.mcap').write_bytes(data[:len(data) // 2])
    r = BagReader(good)
    with BagWriter(d / 'no_adcp.mcap') as w:
        for topic, type_name in r.topics().items():
            if topic != 'adcp/pings':
                w.add_topic(topic, type_name)
        for m in r.messages():
            if m.topic != 'adcp/pings':
                w.write(m.topic, m.data, m.log_time_ns)
    (d / 'params_dir').mkdir()
    (d / 'malformed.yaml').write_text('correction_node: [unclosed\n')
    out = fleet['root'] / 'bad_out'
    return (d, out, *_run(['process', str(d), str(d / 'missing.mcap'), '-o', str(out), '--jobs', '2',
            '--params-file', str(fleet['asv']), '--quiet',
            '--params-for', f'unreadable*={d / "params_dir"}', '--params-for', f'malformed*={d / "malformed.yaml"}']))


def test_bad_inputs_are_per_bag_errors_and_nothing_else_is_lost(fleet, serial, bad_fleet):
    d, out, rc, stdout, stderr = bad_fleet
    assert rc == 1, stderr                                    # bags were skipped: not a success
    s = _read(out)
    first = {b: i for i, b in reversed(list(enumerate(s['bag'])))}
    status = {b: s['status'][i] for b, i in first.items()}
    error = {b: s['error'][i] for b, i in first.items()}
    assert status == {'good': 'ok', 'truncated': 'truncated', 'no_adcp': 'error', 'unreadable_params': 'error',
                      'malformed_params': 'error', 'missing': 'error'}
    assert 'no ADCP topic (adcp/pings)' in error['no_adcp']
    assert 'params_dir cannot be read' in error['unreadable_params']
    assert 'malformed.yaml' in error['malformed_params'] and 'cannot be read' in error['malformed_params']
    assert 'no such bag file' in error['missing']
    assert 'truncated' in error['truncated'] and s['pings'][first['truncated']] < 200
    for b in ('no_adcp', 'unreadable_params', 'malformed_params', 'missing'):
        assert s['bag'].count(b) == 1 and s['cell'][first[b]] is None      # one row, no cells
        assert not (out / f'{b}.mcap').exists()
        assert f'FAILED: {b}:' in stdout and b in stderr
    # the good bag is exactly what it is alone; the truncated one kept its rows
    assert _messages(out / 'good.mcap') == _messages(serial['asv_a'])
    assert s['bag'].count('good') == 30 and s['bag'].count('truncated') == 30
    m = json.loads((out / 'manifest.json').read_text())
    assert m['bags']['no_adcp']['status'] == 'error' and m['bags']['no_adcp']['output'] is None


def test_fleet_report(fleet, pooled, bad_fleet, tmp_path):
    from PIL import Image
    from wavebias_ros import fleet_report
    outdir = pooled[0]
    rep = tmp_path / 'rep'
    assert wavebias(['report', str(outdir), '-o', str(rep)]) == 0
    for name in fleet_report.FIGURES:
        with Image.open(rep / name) as im:
            assert im.format == 'PNG' and im.size[0] > 600
    page = (rep / 'fleet.html').read_text()
    assert page.count('<tr') == 1 + 3 and 'data:image/png;base64' in page
    # a fleet with failures: the failures are in the page; default folder OUTDIR/report
    bad_out = bad_fleet[1]
    assert wavebias(['report', str(bad_out)]) == 0
    page = (bad_out / 'report' / 'fleet.html').read_text()
    assert 'no ADCP topic' in page and page.count('class="bad"') == 5


def test_single_bag_form_is_kept(fleet, tmp_path):
    import argparse

    from wavebias_ros.cli.process import is_fleet
    bag = str(fleet['bags'][0])

    def ns(bags, out, **kw):
        return argparse.Namespace(bag=bags, output=out, jobs=None, resume=False, dask=False, scheduler=None,
                                  params_for=[], platform_from=None, **kw)
    assert not is_fleet(ns([bag], str(tmp_path / 'out.mcap')))
    assert not is_fleet(ns([bag], str(tmp_path / 'rosbag2_folder')))      # a new path: a rosbag2 folder, as before
    assert is_fleet(ns([bag, bag], str(tmp_path / 'o')))
    assert is_fleet(ns([str(fleet['archive'])], str(tmp_path / 'o')))
    assert is_fleet(ns([bag], str(tmp_path) + '/'))
    j = ns([bag], str(tmp_path / 'x'))
    j.jobs = 2
    assert is_fleet(j)
    assert wavebias(['process', bag, bag, '-o', str(tmp_path / 'f.mcap'), '--quiet']) == 2   # OUTDIR, not a bag


def test_docs_list_every_column():
    from wavebias_ros import fleet_summary
    doc = (Path(__file__).resolve().parent.parent / 'docs' / 'fleet.md').read_text()
    for name, _, _ in fleet_summary.SUMMARY_COLUMNS + fleet_summary.SEA_STATE_COLUMNS:
        assert f'| `{name}` |' in doc, name
