"""`dataset.correct_dataset` (a dolfyn-style Dataset in, corrected profiles and bias
components out, no ROS) equals the correction node on the same data, bit for bit: the
Dataset's pings, attitude, pressure and a spectrum are handed to `CorrectionProcessor` as the
messages the node takes, and its outputs are compared with the adapter's (as float32, the
messages' type). On a synthetic tilted, turning head and, where ../shared/data/instruments
has it, on the Signature1000 file read with dolfyn; there also against dolfyn's own rotation
to earth coordinates."""
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

xr = pytest.importorskip('xarray')

from wavebias_ros.adcp_processing import matrix_to_quaternion, rpy_to_matrix  # noqa: E402
from wavebias_ros.dataset import ATMOSPHERE, DBAR, correct_dataset, example_dataset  # noqa: E402

DATA = Path(os.environ.get('WAVEBIAS_INSTRUMENT_DATA', Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'instruments'))


def _spectrum():
    f = np.linspace(0.05, 0.4, 36).astype(np.float32)
    fp = 0.11
    energy = (2.0 * np.exp(-0.5 * ((f - fp) / 0.02) ** 2)).astype(np.float32)
    th = np.radians(250.0)     # waves from the west-south-west
    a1 = np.full_like(f, 0.8 * -np.sin(th) * 0 + 0.8 * np.cos(th))
    b1 = np.full_like(f, 0.8 * np.sin(th))
    return {'frequency': f, 'energy': energy, 'a1': a1.astype(np.float32), 'b1': b1.astype(np.float32),
            'a2': np.full_like(f, 0.4), 'b2': np.full_like(f, 0.1)}


def _tilted(n_time=40, seed=3):
    """A down-looking head rolling, pitching and turning, noisy beams, a beam missing at times."""
    ds = example_dataset(n_time=n_time, n_cells=12)
    rng = np.random.default_rng(seed)
    t = np.arange(n_time)
    R = np.stack([rpy_to_matrix(np.radians(180 + 6 * np.sin(0.7 * k)), np.radians(4 * np.cos(0.5 * k)),
                                np.radians(30 + 2 * k)) for k in t])           # ENU <- instrument
    ds['orientmat'] = (('earth', 'inst', 'time'), np.transpose(R, (2, 1, 0)).astype(np.float32))
    vel = ds['vel'].values + rng.normal(0, 0.05, ds['vel'].shape).astype(np.float32)
    vel[3, 5:, ::7] = np.nan
    ds['vel'] = (('dir', 'range', 'time'), vel)
    ds['pressure'] = (('time',), (3.0 + 0.3 * np.sin(0.3 * t)).astype(np.float32))
    return ds


def _node(ds, spectrum, mounting_rpy_deg, tilt='hydrostatic', params=None, fields=None):
    """The correction node's outputs for the Dataset's pings (``params``: more of the node's
    parameters; ``fields``: more per-ping fields, (beam, range, time) arrays, e.g. correlation)."""
    pytest.importorskip('rclpy')
    from diagnostic_msgs.msg import DiagnosticArray  # noqa: F401  (message packages present)
    from sensor_msgs.msg import FluidPressure, Imu
    from std_msgs.msg import Header

    from wavebias_ros.dataset import beam_vectors_from_transformation
    from wavebias_ros.ros.nodes.correction_processor import (ATTITUDE, OUT_ATTITUDE, OUT_BIAS, OUT_CORRECTED,
                                                              PINGS, PRESSURE, SPECTRUM, CorrectionProcessor)
    from wavebias_ros.ros.wire.messages import ns_to_stamp
    from wavebias_ros.ros.wire.pointcloud import make_cloud, read_cloud

    # the adapter neither screens (quality_control) nor measures the speed through the water: it is
    # the node with those two off (dataset's docstring)
    proc = CorrectionProcessor({'asynchronous': False, 'mounting_rpy_deg': list(mounting_rpy_deg), 'gamma': tilt,
                                'average_s': 0.0, 'reference': 'relative', 'qc_instrument': 'none',
                                'propulsion_source': 'configured', **(params or {})})
    t_ns = ds['time'].values.astype('datetime64[ns]').astype(np.int64)
    mount = rpy_to_matrix(*np.deg2rad(np.asarray(mounting_rpy_deg, float)))
    R_inst = np.moveaxis(ds['orientmat'].values.astype(float), -1, 0).transpose(0, 2, 1)
    E = beam_vectors_from_transformation(ds['beam2inst_orientmat'].values)
    ranges = ds['range'].values.astype(float)
    cells = (E[:, None, :] * (ranges[None, :, None] / np.abs(E[:, None, 2:3]))).astype(np.float32)
    outputs = []

    def feed(topic, msg, t):
        outputs.extend(proc.handle(topic, msg, t))

    if spectrum is not None:
        feed(SPECTRUM, make_cloud(Header(stamp=ns_to_stamp(int(t_ns[0]) - 10**9), frame_id='enu'),
                                  {k: v for k, v in spectrum.items()}), int(t_ns[0]))
    for k, t in enumerate(t_ns):
        m = Imu(header=Header(stamp=ns_to_stamp(int(t)), frame_id='enu'))
        q = matrix_to_quaternion(R_inst[k] @ mount.T)
        m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(c) for c in q)
        feed(ATTITUDE, m, int(t))
        gauge = float(ds['pressure'].values.astype(float)[k]) * DBAR
        feed(PRESSURE, FluidPressure(header=Header(stamp=ns_to_stamp(int(t)), frame_id='adcp_link'),
                                     fluid_pressure=gauge + ATMOSPHERE), int(t))
        feed(PINGS, make_cloud(Header(stamp=ns_to_stamp(int(t)), frame_id='adcp_link'),
                               {'x': cells[..., 0], 'y': cells[..., 1], 'z': cells[..., 2],
                                'velocity': ds['vel'].values[:, :, k].astype(np.float32),
                                **{name: np.ascontiguousarray(f[:, :, k]).astype(np.float32)
                                   for name, f in (fields or {}).items()}}), int(t))   # in time order
    outputs.extend(proc.flush())
    by_topic = {}
    wanted = (('att', OUT_ATTITUDE), ('corr', OUT_CORRECTED), ('bias', OUT_BIAS))
    for topic, msg in outputs:
        if topic in dict(wanted).values():      # (the node also publishes its speed through the water)
            by_topic.setdefault(topic, []).append(read_cloud(msg, required=('z',)))
    res = {name: by_topic.get(topic, []) for name, topic in wanted}
    res['qc_counts'] = dict(proc.qc_counts)
    return res


def _same(a, b):
    """Bit for bit, NaN where NaN."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert np.array_equal(a.view(np.uint32) if a.dtype == np.float32 else a,
                          b.view(np.uint32) if b.dtype == np.float32 else b) or \
        np.array_equal(a, b, equal_nan=True), np.nanmax(np.abs(a.astype(float) - b.astype(float)))


def _compare(ds, out, node):
    nt = ds.sizes['time']
    assert len(node['att']) == len(node['corr']) == len(node['bias']) == nt
    for k in range(nt):
        for key, name in (('att', 'vel_attitude_corrected'), ('corr', 'vel_bias_corrected')):
            msg = node[key][k]
            v = out[name].values[:, :, k].astype(np.float32)
            for i, c in enumerate('uvw'):
                _same(np.where(np.isnan(v[i]), np.nan, v[i]).astype(np.float32), msg[c].ravel())
        valid_att = node['att'][k]['valid'].ravel().astype(bool)
        assert np.array_equal(valid_att, out['valid_attitude'].values[:, k])
        assert np.array_equal(node['corr'][k]['valid'].ravel().astype(bool),
                              valid_att & out['valid_bias'].values[:, k])
        _same(out['z'].values[:, k].astype(np.float32), node['att'][k]['z'].ravel())
        b = node['bias'][k]
        for name in ('motion', 'sweep', 'rotation', 'total', 'uncertainty'):
            comp = out[f'bias_{name}'].values[:, :, k].astype(np.float32)
            _same(comp[0], b[f'{name}_u'].ravel())
            _same(comp[1], b[f'{name}_v'].ravel())


def test_the_adapter_is_the_node_on_a_synthetic_head():
    ds = _tilted()
    spectrum = _spectrum()
    out = correct_dataset(ds, spectrum=spectrum)
    assert out.attrs['mounting_rpy_deg'] == [180.0, 0.0, 0.0]     # down-looking: z of the head down
    assert out['valid_bias'].values.sum() > 0.8 * out['valid_bias'].size
    assert np.nanmax(np.abs(out['bias_total'].values)) > 5e-4       # a bias to remove
    _compare(ds, out, _node(ds, spectrum, (180.0, 0.0, 0.0)))


def test_cf_attributes_and_layout():
    out = correct_dataset(example_dataset(), spectrum=_spectrum())
    assert out.attrs['Conventions'].startswith('CF-')
    for name in ('vel_attitude_corrected', 'vel_bias_corrected', 'bias_total', 'bias_motion', 'bias_sweep',
                 'bias_rotation', 'bias_uncertainty'):
        assert out[name].attrs['units'] == 'm s-1', name
    assert list(out['bias_total'].horizontal.values) == ['E', 'N']
    assert out['z'].attrs['positive'] == 'up'


def test_without_a_spectrum_only_the_attitude_correction():
    out = correct_dataset(_tilted(n_time=5))
    assert not out['valid_bias'].values.any()
    np.testing.assert_array_equal(out['vel_bias_corrected'].values, out['vel_attitude_corrected'].values)


@pytest.fixture(scope='module')
def signature():
    dolfyn = pytest.importorskip('mhkit.dolfyn', reason='mhkit (dolfyn) is not importable')
    path = DATA / 'Sig1000_online.ad2cp'
    if not path.is_file():
        pytest.skip(f'{path} is not there')
    import tempfile
    d = Path(tempfile.mkdtemp())
    shutil.copy(path, d / path.name)          # dolfyn writes an .index next to the file
    return dolfyn, dolfyn.read(str(d / path.name))


def test_a_signature1000_burst_file_as_the_node_and_dolfyn_see_it(signature):
    dolfyn, ds = signature
    assert ds.attrs['coord_sys'] == 'beam' and 'orientmat' in ds and 'beam2inst_orientmat' in ds
    spectrum = _spectrum()
    out = correct_dataset(ds, spectrum=spectrum, platform_depth_m=None)
    mount = out.attrs['mounting_rpy_deg']
    assert mount == [180.0, 0.0, 0.0]                 # looking down
    _compare(ds, out, _node(ds, spectrum, mount))
    # dolfyn's own rotation to earth coordinates (E, N, U1, U2: two verticals, from the beam
    # pairs 1-3 and 2-4) against ours (one least-squares solution of the 4 beams, the geometry
    # from the float32 cell centres): the horizontal within 0.5 mm/s, the vertical as the mean
    # of dolfyn's two within 0.1 mm/s
    earth = dolfyn.rotate2(ds.copy(deep=True), 'earth', inplace=False)['vel'].values.astype(float)
    ours = out['vel_attitude_corrected'].values
    ok = out['valid_attitude'].values & np.all(np.isfinite(earth), axis=0)
    assert ok.sum() > 0.5 * ok.size
    assert np.abs(ours[:2] - earth[:2])[:, ok].max() < 5e-4
    assert np.abs(ours[2] - 0.5 * (earth[2] + earth[3]))[ok].max() < 1e-4


def test_the_tutorial_runs(signature, tmp_path, capsys):
    """docs/tutorial_signature.md, its Python blocks one after the other, on the shared file."""
    import re
    text = (Path(__file__).resolve().parents[1] / 'docs' / 'tutorial_signature.md').read_text()
    blocks = re.findall(r'```python\n(.*?)```', text, flags=re.S)
    assert len(blocks) == 5
    shutil.copy(DATA / 'Sig1000_online.ad2cp', tmp_path / 'Sig1000_online.ad2cp')
    namespace = {}
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        for block in blocks:
            exec(compile(block, 'tutorial_signature.md', 'exec'), namespace)
    finally:
        os.chdir(cwd)
    out = namespace['out']
    assert out['valid_bias'].values.any()
    assert np.all(np.isfinite(namespace['corrected']))
    screened = namespace['screened']
    assert screened.attrs['qc_low_correlation'] > 0 and int(screened['qc_flags'].max()) & 4


# ------------------------------------------------------------------ the node's screening, vertical path, speed

def _upward(n_time=40, seed=5):
    """An upward head 5 m deep (cells to 6.1 m: those beyond 5 cos 25 deg - 1.5 cells = 3.8 m within
    the surface's side lobe),
    rolling, pitching and turning, with Nortek-style correlation (%) and amplitude (dB)."""
    ds = _tilted(n_time=n_time, seed=seed)
    t = np.arange(n_time)
    R = np.stack([rpy_to_matrix(np.radians(6 * np.sin(0.7 * k)), np.radians(4 * np.cos(0.5 * k)),
                                np.radians(30 + 2 * k)) for k in t])           # ENU <- instrument, z up
    ds['orientmat'] = (('earth', 'inst', 'time'), np.transpose(R, (2, 1, 0)).astype(np.float32))
    ds['pressure'] = (('time',), (5.0 + 0.3 * np.sin(0.3 * t)).astype(np.float32))
    return _with_echo(ds, seed)


def _with_echo(ds, seed):
    rng = np.random.default_rng(seed)
    shape = ds['vel'].shape
    corr = rng.uniform(70, 100, shape).astype(np.uint8)
    corr[1, 2:4, ::3] = 30                  # low correlation: beam 2 of cells 2-3 every third ping
    corr[:, 5, 5] = 20                      # every beam of cell 5 at ping 5: the cell is left invalid
    amp = rng.uniform(40, 60, shape).astype(np.float32)
    amp[2, 4, ::4] = 20                     # below Nortek's 26 dB
    ds['corr'] = (('dir', 'range', 'time'), corr, {'units': '%'})
    ds['amp'] = (('dir', 'range', 'time'), amp, {'units': '1'})
    return ds


def _compare_flags(out, node):
    for k in range(out.sizes['time']):
        assert np.array_equal(node['att'][k]['flags'].ravel(), out['qc_flags'].values[:, k])
    for rule, n in node['qc_counts'].items():
        assert out.attrs[f'qc_{rule}'] == n, rule


QC_NODE = {'qc_instrument': 'nortek', 'correlation_threshold': 0.6, 'side_lobe_margin_cells': 1.5}


def test_the_screening_is_the_nodes_on_an_upward_head():
    from wavebias_ros.dataset import screening_fields
    ds = _upward()
    spectrum = _spectrum()
    out = correct_dataset(ds, spectrum=spectrum, qc_instrument='nortek', correlation_threshold=0.6,
                          side_lobe_margin_cells=1.5)
    assert out.attrs['mounting_rpy_deg'] == [0.0, 0.0, 0.0]
    a = out.attrs
    # every rule the case injects rejects something: the surface's side lobe (from the pressure),
    # low correlation (a beam: the cell keeps a 3-beam solution; all beams: the cell is invalid),
    # low amplitude
    assert a['qc_surface_side_lobe'] > 0 and a['qc_low_correlation'] > 0 and a['qc_low_amplitude'] > 0
    assert a['qc_rejected'] > a['qc_surface_side_lobe'] > 0     # and cell 5 at ping 5 by its correlation
    flags = out['qc_flags'].values
    lobe = (flags & 1) != 0
    assert not out['valid_attitude'].values[lobe].any()
    assert np.isnan(out['vel_attitude_corrected'].values[:, lobe]).all()
    assert not out['valid_attitude'].values[5, 5] and flags[5, 5] == 4
    assert out['valid_attitude'].values[2:4][(flags[2:4] & 4) != 0].all()     # a 3-beam solution
    plain = correct_dataset(ds, spectrum=spectrum)
    assert plain['valid_attitude'].values[lobe].all()          # unscreened, those cells had a velocity
    corr, amp = screening_fields(ds)
    node = _node(ds, spectrum, (0.0, 0.0, 0.0), params=QC_NODE, fields={'correlation': corr, 'amplitude': amp})
    _compare(ds, out, node)
    _compare_flags(out, node)


def test_the_screening_is_the_nodes_on_a_downward_head_in_shallow_water():
    """The bottom's side lobe (water_depth_m minus the depth from pressure), the error velocity
    (0.1 m/s: the noisy beams exceed it) and the generic correlation threshold, with beam 4
    missing at times (3-beam cells); qc_instrument 'none' keeps the side lobes only."""
    ds = _with_echo(_tilted(), 9)
    spectrum = _spectrum()
    kw = dict(water_depth_m=8.0, error_velocity_max_mps=0.1)
    out = correct_dataset(ds, spectrum=spectrum, qc_instrument='generic', **kw)
    assert out.attrs['qc_bottom_side_lobe'] > 0 and out.attrs['qc_error_velocity'] > 0
    assert out.attrs['qc_low_correlation'] > 0          # generic: 64/255 = 25 %: the injected 20 %, not 30 %
    from wavebias_ros.dataset import screening_fields
    corr, amp = screening_fields(ds)
    node = _node(ds, spectrum, (180.0, 0.0, 0.0), params={'qc_instrument': 'generic', 'water_depth_m': 8.0,
                                                            'error_velocity_max_mps': 0.1},
                 fields={'correlation': corr, 'amplitude': amp})
    _compare(ds, out, node)
    _compare_flags(out, node)
    side = correct_dataset(ds, qc_instrument='none', water_depth_m=8.0)
    assert side.attrs['qc_bottom_side_lobe'] == out.attrs['qc_bottom_side_lobe']
    assert side.attrs['qc_low_correlation'] == side.attrs['qc_error_velocity'] == 0


def test_the_isobar_path_is_the_nodes():
    ds = _tilted()
    spectrum = _spectrum()
    out = correct_dataset(ds, spectrum=spectrum, water_depth_m=12.0, vertical_path='isobar')
    material = correct_dataset(ds, spectrum=spectrum, water_depth_m=12.0)
    assert out.attrs['vertical_path'] == 'isobar'
    d = np.nanmax(np.abs(out['bias_motion'].values - material['bias_motion'].values))
    assert d > 1e-5                                  # the two paths differ in finite depth
    _compare(ds, out, _node(ds, spectrum, (180.0, 0.0, 0.0), params={'vertical_path': 'isobar',
                                                                    'water_depth_m': 12.0}))


def test_the_measured_speed_through_the_water_is_the_nodes():
    ds = _tilted()
    spectrum = _spectrum()
    out = correct_dataset(ds, spectrum=spectrum, propulsion_source='measured', propulsion_mps=0.5)
    used = out['propulsion_used'].values
    assert np.all(used[:30] == 0.5)                  # propulsion_mps until 30 pings give an estimate
    assert np.all(np.isfinite(used)) and np.any(used[30:] != 0.5)
    _compare(ds, out, _node(ds, spectrum, (180.0, 0.0, 0.0), params={'propulsion_source': 'measured',
                                                                    'propulsion_mps': 0.5}))


def test_the_spectrum_tail_is_the_nodes():
    """A subsurface spectrum (NaN above 0.25 Hz): the node's spectrum_tail (its default) fills it."""
    from wavebias_ros.spectra import jonswap
    ds = _tilted()
    spectrum = _spectrum()
    spectrum['energy'] = jonswap(spectrum['frequency'].astype(float), hs=1.5, tp=8.0).astype(np.float32)
    cut = spectrum['frequency'] > 0.25
    for k in ('energy', 'a1', 'b1', 'a2', 'b2'):
        spectrum[k] = np.where(cut, np.nan, spectrum[k]).astype(np.float32)
    tail = correct_dataset(ds, spectrum=spectrum)                 # the default, as the node's
    plain = correct_dataset(ds, spectrum=spectrum, spectrum_tail=False)
    assert np.nanmax(np.abs(tail['bias_total'].values - plain['bias_total'].values)) > 0
    _compare(ds, tail, _node(ds, spectrum, (180.0, 0.0, 0.0)))
    _compare(ds, plain, _node(ds, spectrum, (180.0, 0.0, 0.0), params={'spectrum_tail': False}))


@pytest.mark.parametrize('kw, name', [
    ({'qc_instrument': 'teledyne'}, 'qc_instrument'),
    ({'qc_instrument': 'rdi', 'correlation_threshold': -0.5}, 'correlation_threshold'),
    ({'qc_instrument': 'rdi', 'amplitude_threshold_db': 'loud'}, 'amplitude_threshold_db'),
    ({'qc_instrument': 'rdi', 'error_velocity_max_mps': float('nan')}, 'error_velocity_max_mps'),
    ({'qc_instrument': 'rdi', 'fish_threshold_db': -2}, 'fish_threshold_db'),
    ({'qc_instrument': 'rdi', 'outlier_k': -3}, 'outlier_k'),
    ({'qc_instrument': 'rdi', 'outlier_window': 2}, 'outlier_window'),
    ({'qc_instrument': 'rdi', 'side_lobe_margin_cells': -1}, 'side_lobe_margin_cells'),
    ({'vertical_path': 'geodesic'}, 'vertical_path'),
    ({'propulsion_source': 'gps'}, 'propulsion_source'),
    ({'propulsion_source': 'measured', 'speed_window_s': 0}, 'speed_window_s'),
    ({'propulsion_source': 'measured', 'speed_reference_cells': 0}, 'speed_reference_cells'),
    ({'bin_mapping': 'cubic'}, 'bin_mapping'),
    ({'qc_instrument': 'nortek', 'correlation_threshold': 50}, 'correlation_threshold'),
])
def test_bad_options_name_themselves(kw, name):
    with pytest.raises(ValueError, match=name):
        correct_dataset(example_dataset(), **kw)


def test_the_signature1000_file_screened_as_the_node_screens_it(signature):
    """dolfyn's ``corr`` (%) and ``amp`` (dB) of the shared burst file feed Nortek's screening."""
    from wavebias_ros.dataset import screening_fields
    _, ds = signature
    spectrum = _spectrum()
    out = correct_dataset(ds, spectrum=spectrum, qc_instrument='nortek', correlation_threshold=0.8)
    assert out.attrs['qc_low_correlation'] > 0
    corr, amp = screening_fields(ds)
    assert np.nanmax(corr) <= 1.0 and np.nanmax(amp) > 26.0
    node = _node(ds, spectrum, out.attrs['mounting_rpy_deg'],
                 params={'qc_instrument': 'nortek', 'correlation_threshold': 0.8},
                 fields={'correlation': corr, 'amplitude': amp})
    _compare(ds, out, node)
    _compare_flags(out, node)


@pytest.mark.parametrize('kw, name', [({'correlation_scale': -1}, 'correlation_scale'),
                                      ({'amplitude_scale_db': 'dB'}, 'amplitude_scale_db')])
def test_bad_scales_name_themselves(kw, name):
    with pytest.raises(ValueError, match=name):
        correct_dataset(_with_echo(_tilted(n_time=6), 1), qc_instrument='nortek', **kw)
