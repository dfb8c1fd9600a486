"""PD0 parser (`wavebias_ros.pd0`): the real recordings in ../shared/data/instruments (every
record of every PD0 file; counts, times, geometry and velocities against the independent
reader dolfyn, the copy inside mhkit), the coordinate inversion on synthetic instrument /
ship / earth records made from real beam records with the manual's formulas, and the stream
behaviour: records split across reads, garbage, flipped bytes, dropped chunks, truncated
records, splits at every byte of a record, hypothesis fuzzing (random bytes, mutated real
records) with a deadline.
"""
import os
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest

from wavebias_ros.adcp_ensemble import Ensemble
from wavebias_ros.adcp_processing import head_geometry_from_cells
from wavebias_ros.pd0 import (HEAD_FROM_RDI, Pd0Parser, beam_to_rdi, head_beam_vectors, load_pd0, parse_pd0,
                              rdi_attitude_matrix, rdi_beam_matrix, read_pd0)

try:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st
except ImportError:  # pragma: no cover - hypothesis is a test requirement
    given = None

# ../shared/data/instruments beside the repository (WAVEBIAS_INSTRUMENT_DATA overrides it)
DATA = Path(os.environ.get('WAVEBIAS_INSTRUMENT_DATA', Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'instruments'))
PD0_FILES = ('RDI_test01.000', 'RDI_7f79.000', 'RDI_withBT.000', 'sentinelv_b5.pd0')
needs_hypothesis = pytest.mark.skipif(given is None, reason='hypothesis is not installed')


def _data(name):
    if not DATA.is_dir():
        pytest.skip(f'{DATA} is absent (the real instrument recordings)')
    path = DATA / name
    if not path.is_file():
        pytest.skip(f'{path} is absent')
    return path.read_bytes()


def _discover():
    """The known PD0 files and any other PD0 file of the data folder (by its first bytes)."""
    found = set(PD0_FILES)
    if DATA.is_dir():
        for p in DATA.iterdir():
            if p.is_file():
                with open(p, 'rb') as f:
                    if f.read(2) in (b'\x7f\x7f', b'\x7f\x79'):
                        found.add(p.name)
    return sorted(found)


ALL_PD0 = _discover()


# ---------------------------------------------------------------- an independent framer and writer

def frame(data):
    """(start, length incl. checksum) of every record with a valid checksum: plain Python, one
    byte at a time where records do not follow each other."""
    spans, i, n = [], 0, len(data)
    while i + 6 <= n:
        if data[i] == 0x7F and data[i + 1] in (0x7F, 0x79):
            L = struct.unpack_from('<H', data, i + 2)[0]
            if i + L + 2 <= n and L > 6 and sum(data[i:i + L]) & 0xFFFF == struct.unpack_from('<H', data, i + L)[0]:
                spans.append((i, L + 2))
                i += L + 2
                continue
        i += 1
    return spans


def records(data):
    return [bytes(data[s:s + n]) for s, n in frame(data)]


def sections(rec):
    """{data type ID: bytes of the data type} of one record."""
    L = struct.unpack_from('<H', rec, 2)[0]
    nt = rec[5]
    offs = list(struct.unpack_from('<%dH' % nt, rec, 6)) + [L]
    return {struct.unpack_from('<H', rec, offs[k])[0]: bytearray(rec[offs[k]:offs[k + 1]]) for k in range(nt)}


def build(secs, source=0x7F):
    """A PD0 record of the data types ``secs`` (in order), with its offsets and checksum."""
    secs = [bytes(s) for s in secs]
    nt = len(secs)
    offs, o = [], 6 + 2 * nt
    for s in secs:
        offs.append(o)
        o += len(s)
    body = bytes([0x7F, source]) + struct.pack('<HBB', o, 0, nt) + struct.pack('<%dH' % nt, *offs) + b''.join(secs)
    return body + struct.pack('<H', sum(body) & 0xFFFF)


def renumber(rec, number, n_cells=None):
    """The record with a new ensemble number (and its profiles repeated to ``n_cells``)."""
    secs = sections(rec)
    struct.pack_into('<H', secs[0x0080], 2, number & 0xFFFF)
    secs[0x0080][11] = (number >> 16) & 0xFF
    if n_cells is not None:
        nb, nc = secs[0x0000][8], secs[0x0000][9]
        secs[0x0000][9] = n_cells
        for t, w in ((0x0100, 2), (0x0200, 1), (0x0300, 1), (0x0400, 1)):
            if t in secs:
                cells = np.frombuffer(bytes(secs[t][2:2 + nc * nb * w]), np.uint8).reshape(nc, nb * w)
                secs[t] = secs[t][:2] + cells[np.arange(n_cells) % nc].tobytes()
    return build(secs.values(), rec[1])


def same(a, b):
    """Two ensembles carry the same data."""
    assert (a.number, a.n_beams, a.n_cells, a.coordinates) == (b.number, b.n_beams, b.n_cells, b.coordinates)
    assert a.time == b.time or (np.isnan(a.time) and np.isnan(b.time))
    np.testing.assert_array_equal(a.beam_velocity, b.beam_velocity)
    np.testing.assert_array_equal(a.ranges, b.ranges)


def same_list(got, expected):
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        same(a, b)


# ---------------------------------------------------------------- every record of every file

@pytest.mark.parametrize('name', ALL_PD0)
def test_every_record_of_every_file(name):
    data = _data(name)
    spans = frame(data)
    ens, stats = load_pd0(DATA / name)
    assert stats.records == len(spans) and stats.bad_checksums == 0 and stats.bad_records == 0
    assert stats.ensembles == len(ens) == len(spans) - stats.unknown_records
    assert stats.bytes == len(data)
    assert stats.skipped_bytes == len(data) - sum(n for _, n in spans)   # the files end in a cut record
    p = Pd0Parser()
    same_list(list(read_pd0(DATA / name, chunk_size=777, parser=p)), ens)   # chunks that split records
    assert p.stats.as_dict() == stats.as_dict()
    numbers = [e.number for e in ens]
    assert numbers == list(range(numbers[0], numbers[0] + len(ens)))
    t = np.array([e.time for e in ens])
    assert np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0)
    for e in ens:
        assert isinstance(e, Ensemble) and e.format == 'pd0' and e.record_type == 'pd0'
        nb, nc = e.beam_velocity.shape
        assert e.beam_vectors.shape == (nb, 3) and e.ranges.shape == (nc,)
        for a in (e.correlation, e.amplitude):
            assert a.shape == (nb, nc)
        np.testing.assert_allclose(np.linalg.norm(e.beam_vectors, axis=1), 1.0)
        assert np.all(e.cell_positions()[..., 2] > 0) and np.all(np.diff(e.ranges) > 0)
        c = e.correlation[np.isfinite(e.correlation)]
        assert np.all((c >= 0) & (c <= 1))
        assert e.serial_number and e.extra['config']['n_cells'] == nc


def test_file_facts():
    """Facts decoded by hand from the bytes of the files."""
    _data('RDI_withBT.000')
    ens, _ = load_pd0(DATA / 'RDI_withBT.000')
    e = ens[0]
    assert e.time == pytest.approx(1495626613.40)                 # Y2K RTC 20 17-05-24 11:50:13.40 UTC
    assert (e.heading_deg, e.pitch_deg, e.roll_deg) == pytest.approx((195.38, 2.92, -1.28))
    assert e.pressure_pa == pytest.approx(2550.0) and e.temperature_c == pytest.approx(7.29)
    assert e.sound_speed_mps == 1480.0 and e.serial_number == '18655'
    assert (e.n_beams, e.n_cells, e.beam_angle_deg, e.orientation) == (4, 17, 20.0, 'down')
    assert e.coordinates == 'earth' and e.converted_to_beam and 'earth -> beam' in e.conversion
    np.testing.assert_allclose(e.ranges[:2], [2.09, 3.09])
    assert e.percent_good is None and e.extra['percent_good_transformed'].shape == (4, 17)
    cfg = e.extra['config']
    assert cfg['tilts_used'] and cfg['three_beam_allowed'] and cfg['bin_mapping'] and cfg['gimbal_pitch']
    assert cfg['frequency_khz'] == 600.0 and cfg['beam_pattern'] == 'convex'
    # a negative gauge pressure (in air) is a signed 32-bit count
    _data('RDI_7f79.000')
    ens79, st79 = load_pd0(DATA / 'RDI_7f79.000')
    assert ens79[0].pressure_pa == pytest.approx(-1550.0)
    assert st79.unknown_records == 122                             # the 0x7F79 waves packets
    assert all(x.coordinates == 'beam' and not x.converted_to_beam for x in ens79)
    _data('sentinelv_b5.pd0')
    sv, _ = load_pd0(DATA / 'sentinelv_b5.pd0')
    assert (sv[0].n_beams, sv[0].beam_angle_deg) == (5, 25.0)
    np.testing.assert_allclose(sv[0].beam_vectors[4], [0, 0, 1])
    np.testing.assert_allclose(sv[0].extra['vertical_beam_ranges'][:2], [2.40, 3.40])
    np.testing.assert_allclose(sv[0].ranges[:2], [2.44, 3.44])
    # the vertical beam has the slanted beams' sign: the depth-averaged vertical velocity of the
    # four slanted beams and beam 5 go together (up-looking: z out of the face is up)
    V = np.stack([x.beam_velocity for x in sv])[:, :, 5:40]
    w4 = np.nanmean(np.nanmean(V[:, :4], axis=1), axis=1) / np.cos(np.deg2rad(25.0))
    w5 = np.nanmean(V[:, 4], axis=1)
    assert np.corrcoef(w4, w5)[0, 1] > 0.6


@pytest.mark.parametrize('name', PD0_FILES)
def test_the_correction_node_reads_the_geometry(name):
    """`adcp_processing.head_geometry_from_cells` (what the correction node does with the
    ping's x, y, z) recovers the head: Janus, the beam angle, the ranges."""
    _data(name)
    ens, _ = load_pd0(DATA / name)
    e = ens[0]
    p = e.cell_positions()
    g = head_geometry_from_cells(p[..., 0], p[..., 1], p[..., 2])
    assert g.janus and g.n_beams == e.n_beams and g.orientation == 'up'   # cells at z > 0: out of the face
    assert g.beam_angle == pytest.approx(e.beam_angle_deg, abs=1e-6)
    np.testing.assert_allclose(g.ranges, e.ranges, rtol=1e-9)


# ---------------------------------------------------------------- against dolfyn

@pytest.fixture(scope='module')
def dolfyn_sets():
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            from mhkit import dolfyn
    except Exception as exc:  # noqa: BLE001 - mhkit absent or broken: skip
        pytest.skip(f'mhkit.dolfyn is not importable ({exc.__class__.__name__}: {exc})')
    cache = {}

    def get(name):
        if name not in cache:
            _data(name)
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')
                cache[name] = dolfyn.read(str(DATA / name))
        return cache[name]
    get.dolfyn = dolfyn
    return get


def _dolfyn_times(ds):
    return ds.time.values.astype('datetime64[ns]').astype(np.int64) / 1e9


@pytest.mark.parametrize('name', PD0_FILES)
def test_against_dolfyn(name, dolfyn_sets):
    ds = dolfyn_sets(name)
    ens, _ = load_pd0(DATA / name)
    assert len(ens) == ds.sizes['time']
    np.testing.assert_allclose([e.time for e in ens], _dolfyn_times(ds), atol=1e-3)
    e = ens[0]
    assert e.beam_angle_deg == ds.attrs['beam_angle']
    assert e.n_cells == ds.sizes['range']
    assert e.extra['config']['cell_size_m'] == pytest.approx(ds.attrs['cell_size'])
    np.testing.assert_allclose(e.ranges, ds.range.values, atol=1e-5)
    assert e.ranges[0] == pytest.approx(ds.range.values[0], abs=1e-5)
    assert e.extra['config']['beam_pattern'] == ds.attrs['beam_pattern']
    assert e.coordinates == {'inst': 'instrument'}.get(ds.coord_sys, ds.coord_sys)
    # dolfyn gives the file one orientation; RDI's system configuration gives every ensemble its own
    orient = np.array([x.orientation for x in ens])
    same_orientation = orient == ds.attrs['orientation']
    assert same_orientation.mean() > 0.5
    for attr, var in (('heading_deg', 'heading'), ('pitch_deg', 'pitch'), ('roll_deg', 'roll'),
                      ('temperature_c', 'temp'), ('sound_speed_mps', 'c_sound')):
        np.testing.assert_allclose([getattr(x, attr) for x in ens], ds[var].values, atol=1e-4)
    p = np.array([x.pressure_pa for x in ens]) / 1e4
    sane = ds.pressure.values < 1e5  # dolfyn reads the signed pressure as unsigned: 4.29e6 dbar in air
    np.testing.assert_allclose(p[sane], ds.pressure.values[sane], atol=1e-4)
    corr = np.stack([x.correlation[:4] for x in ens]) * 255
    np.testing.assert_allclose(corr, ds.corr.values.transpose(2, 0, 1), atol=1e-6)
    amp = np.stack([x.amplitude[:4] for x in ens]) / 0.45
    np.testing.assert_allclose(amp, ds.amp.values.transpose(2, 0, 1), atol=1e-6)
    ours = np.stack([x.beam_velocity[:4] for x in ens])  # (n, 4, nc)
    theirs = ds.vel.values.transpose(2, 0, 1)
    if ds.coord_sys == 'beam':
        # dolfyn keeps RDI's sign (toward the transducer); ours is away from it
        np.testing.assert_array_equal(np.isnan(ours), np.isnan(theirs))
        np.testing.assert_allclose(ours, -theirs, atol=1e-6, equal_nan=True)
        if 'prcnt_gd' in ds:
            np.testing.assert_array_equal(np.stack([x.percent_good for x in ens]), ds.prcnt_gd.values.transpose(2, 0, 1))
    else:
        # our beams through the instrument's own forward transform give dolfyn's ENU
        fwd = np.stack([beam_to_rdi(x) for x in ens])  # (n, nc, 4)
        enu = theirs.transpose(0, 2, 1)
        ok = np.isfinite(enu[..., :3]).all(-1)
        got = np.isfinite(fwd[..., :3]).all(-1)
        assert not np.any(got & ~ok)
        unresolved = sum(x.extra['three_beam_unresolved'] for x in ens)
        assert (ok & ~got).sum() == unresolved < 0.01 * ok.sum()
        np.testing.assert_allclose(fwd[got][:, :3], enu[got][:, :3], atol=1e-5)
        four = np.isfinite(enu).all(-1)
        np.testing.assert_allclose(fwd[four][:, 3], enu[four][:, 3], atol=1e-5)
        assert sum(x.extra['three_beam_cells'] for x in ens) == (ok & ~four).sum() > 0
        # dolfyn's own inverse (earth -> beam, RDI sign), where it used the ensemble's orientation
        ds2 = ds.copy(deep=True)
        dolfyn_sets.dolfyn.rotate2(ds2, 'beam', inplace=True)
        inv = ds2.vel.values.transpose(2, 0, 1)
        both = np.isfinite(ours) & np.isfinite(inv) & same_orientation[:, None, None]
        assert both.sum() > 0.8 * 4 * four.sum()
        np.testing.assert_allclose(ours[both], -inv[both], atol=1e-5)
    if 'vel_b5' in ds:
        np.testing.assert_allclose(np.stack([x.beam_velocity[4] for x in ens]), -ds.vel_b5.values.T, atol=1e-6)
        np.testing.assert_allclose(e.extra['vertical_beam_ranges'], ds.range_b5.values, atol=1e-5)
        np.testing.assert_allclose(np.stack([x.correlation[4] for x in ens]) * 255, ds.corr_b5.values.T, atol=1e-6)
    if 'dist_bt' in ds:
        rng = np.stack([x.bottom_range for x in ens])
        d = ds.dist_bt.values.T
        np.testing.assert_array_equal(np.isnan(rng), d == 0)
        np.testing.assert_allclose(rng[d > 0], d[d > 0], atol=1e-5)
        # bottom-track velocity: dolfyn keeps -32.768 for bad values, ours is NaN
        bt = np.stack([beam_to_rdi(x, x.bottom_velocity[:4, None])[0] for x in ens])
        vbt = ds.vel_bt.values.T
        good = (vbt[:, :3] != -32.768).all(-1)
        assert np.isfinite(bt[:, :3]).all(-1).sum() == good.sum() > 100
        np.testing.assert_allclose(bt[good][:, :3], vbt[good][:, :3], atol=1e-5)


# ---------------------------------------------------------------- frames and the coordinate inversion

def test_head_frame_and_rdi_matrices():
    """RDI's beam matrix applied to RDI-signed (toward the transducer) beam velocities of our
    head beams gives (X, Y, Z) = (-x, y, -z) of the head-frame velocity; earth <- head is a
    rotation, the identity for a level, north-facing, upward-looking head."""
    rng = np.random.default_rng(1)
    for angle in (20.0, 25.0, 30.0):
        for convex in (True, False):
            e = head_beam_vectors(angle, convex)
            u = rng.normal(size=(10, 3))
            b_rdi = -(u @ e.T)
            xyz_err = b_rdi @ rdi_beam_matrix(angle, convex).T
            np.testing.assert_allclose(xyz_err[:, :3], u @ HEAD_FROM_RDI.T, atol=1e-12)
            np.testing.assert_allclose(xyz_err[:, 3], 0.0, atol=1e-12)
    np.testing.assert_allclose(rdi_attitude_matrix(0.0, 0.0, 0.0, True) @ HEAD_FROM_RDI, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rdi_attitude_matrix(0.0, 0.0, 0.0, False) @ HEAD_FROM_RDI, np.diag([-1, 1, -1]),
                               atol=1e-12)
    R = rdi_attitude_matrix([10.0, 200.0], [5.0, -12.0], [-3.0, 20.0], [True, False]) @ HEAD_FROM_RDI
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    # heading 90 (beam 3 east), level, up: head y -> east
    np.testing.assert_allclose(rdi_attitude_matrix(90.0, 0.0, 0.0, True) @ HEAD_FROM_RDI @ [0, 1, 0], [1, 0, 0],
                               atol=1e-12)


def _rdi_forward(b, angle, convex, coord, h, p, r, up, tilts, gimbal):
    """The instrument's transform as the manual writes it ([CT] 5.3 and 5.6), independent of
    the module: RDI beam velocities (nc, 4) -> (nc, 4) in ``coord``."""
    t = np.deg2rad(angle)
    a, bb, c = 1 / (2 * np.sin(t)), 1 / (4 * np.cos(t)), 1.0 if convex else -1.0
    d = a / np.sqrt(2)
    x = c * a * (b[:, 0] - b[:, 1])
    y = c * a * (b[:, 3] - b[:, 2])
    z = bb * (b[:, 0] + b[:, 1] + b[:, 2] + b[:, 3])
    err = d * (b[:, 0] + b[:, 1] - b[:, 2] - b[:, 3])
    if coord == 'instrument':
        return np.stack([x, y, z, err], axis=1)
    H = np.deg2rad(h if coord == 'earth' else 0.0)
    R = np.deg2rad(r) if tilts else 0.0
    P = (np.arctan(np.tan(np.deg2rad(p)) * np.cos(np.deg2rad(r))) if gimbal else np.deg2rad(p)) if tilts else 0.0
    if up:
        R += np.pi
    CH, SH, CP, SP, CR, SR = np.cos(H), np.sin(H), np.cos(P), np.sin(P), np.cos(R), np.sin(R)
    u = (CH * CR + SH * SP * SR) * x + SH * CP * y + (CH * SR - SH * SP * CR) * z
    v = (-SH * CR + CH * SP * SR) * x + CH * CP * y + (-SH * SR - CH * SP * CR) * z
    w = -CP * SR * x + SP * y + CP * CR * z
    return np.stack([u, v, w, err], axis=1)


def _as_coordinates(rec, coord, up=True, tilts=True, angle_code=None, three_beam=None):
    """A beam-coordinate record re-encoded as the instrument would send it in ``coord``, with
    the manual's forward transform (mm/s, bad -32768). ``three_beam``: cells whose beam 2
    is dropped (correlation set below WC) and solved with RDI's 3-beam solution."""
    secs = sections(rec)
    fl, vl = secs[0x0000], secs[0x0080]
    nb, nc = fl[8], fl[9]
    if not up:
        fl[4] &= 0x7F
    code = {'instrument': 1, 'ship': 2, 'earth': 3}[coord]
    fl[25] = (code << 3) | (0x04 if tilts else 0) | 0x02
    h = struct.unpack_from('<H', vl, 18)[0] * 0.01
    p = struct.unpack_from('<h', vl, 20)[0] * 0.01
    r = struct.unpack_from('<h', vl, 22)[0] * 0.01
    raw = np.frombuffer(bytes(secs[0x0100][2:2 + 2 * nb * nc]), '<i2').reshape(nc, nb)
    b = np.where(raw == -32768, np.nan, raw * 0.001)
    if three_beam is not None:
        b[three_beam, 1] = np.nan
        corr = np.frombuffer(bytes(secs[0x0200][2:2 + nb * nc]), 'u1').reshape(nc, nb).copy()
        corr[three_beam, 1] = 5
        corr[three_beam, 0] = np.maximum(corr[three_beam, 0], 200)
        corr[three_beam, 2:] = np.maximum(corr[three_beam, 2:], 200)
        secs[0x0200][2:2 + nb * nc] = corr.tobytes()
        w = np.array([1.0, 1.0, -1.0, -1.0])  # the error velocity weights: the 3-beam solution zeroes it
        rows = np.asarray(three_beam)
        b[rows, 1] = -(np.nan_to_num(b[rows]) @ w) / w[1] * 1.0
    v = _rdi_forward(b, 20.0, bool(fl[4] & 0x08), coord, h, p, r, up, tilts, bool(fl[30] & 0x08))
    if three_beam is not None:
        v[three_beam, 3] = np.nan
    out = np.where(np.isfinite(v), np.round(np.nan_to_num(v) * 1000.0), -32768).astype('<i2')
    secs[0x0100][2:2 + 2 * nb * nc] = out.tobytes()
    return build(secs.values(), rec[1]), b


@pytest.mark.parametrize('coord', ['instrument', 'ship', 'earth'])
@pytest.mark.parametrize('up,tilts', [(True, True), (False, True), (True, False)])
def test_inversion_of_the_instruments_transform(coord, up, tilts):
    """Instrument, ship and earth records made from real beam records with the manual's own
    transform (and the record's own attitude) invert to the original beam velocities."""
    recs = records(_data('RDI_test01.000'))[:6]
    for rec in recs:
        beam = parse_pd0(rec)[0][0]
        made, _ = _as_coordinates(rec, coord, up, tilts)
        out, stats = parse_pd0(made)
        assert stats.ensembles == 1 and stats.bad_records == 0
        e = out[0]
        assert e.coordinates == coord and e.converted_to_beam and e.orientation == ('up' if up else 'down')
        assert e.conversion.startswith(coord + ' -> beam')
        assert ('tilts not used' in e.conversion) == (not tilts and coord != 'instrument')
        assert e.percent_good is None
        ok = np.isfinite(beam.beam_velocity).all(axis=0)
        np.testing.assert_array_equal(np.isfinite(e.beam_velocity).all(axis=0), ok)
        np.testing.assert_allclose(e.beam_velocity[:, ok], beam.beam_velocity[:, ok], atol=2e-3)
        # and forward again with the module's own transform
        np.testing.assert_allclose(beam_to_rdi(e, rotate=coord != 'instrument')[ok, :3], _rdi_forward(
            -beam.beam_velocity.T, 20.0, True, coord, e.heading_deg if coord == 'earth' else 0.0,
            e.pitch_deg, e.roll_deg, up, tilts, True)[ok, :3], atol=3e-3)


def test_three_beam_solutions_keep_the_rejected_beam_nan():
    rec = records(_data('RDI_test01.000'))[3]
    beam = parse_pd0(rec)[0][0]
    cells = [2, 3, 4]
    made, _ = _as_coordinates(rec, 'earth', three_beam=cells)
    e = parse_pd0(made)[0][0]
    assert e.extra['three_beam_cells'] >= 3 and e.extra['three_beam_unresolved'] == 0
    assert np.all(np.isnan(e.beam_velocity[1, cells]))
    for j in (0, 2, 3):
        np.testing.assert_allclose(e.beam_velocity[j, cells], beam.beam_velocity[j, cells], atol=2e-3)
    assert '3-beam cells' in e.conversion
    # a 3-beam cell whose rejected beam cannot be told (all correlations high, no fish): all NaN
    secs = sections(made)
    nb, nc = 4, secs[0x0000][9]
    corr = np.frombuffer(bytes(secs[0x0200][2:2 + nb * nc]), 'u1').reshape(nc, nb).copy()
    corr[3, :] = 200
    secs[0x0200][2:2 + nb * nc] = corr.tobytes()
    secs[0x0000][38] = 255   # the fish filter off
    e2 = parse_pd0(build(secs.values()))[0][0]
    assert e2.extra['three_beam_unresolved'] == 1 and np.all(np.isnan(e2.beam_velocity[:, 3]))
    assert np.all(np.isnan(e2.beam_velocity[1, [2, 4]]))


def test_vertical_beam_with_other_cells_is_kept_apart():
    recs = records(_data('sentinelv_b5.pd0'))
    secs = sections(recs[1])
    struct.pack_into('<H', secs[0x0F01], 6, 50)   # vertical beam cells of 0.5 m: not the slanted beams' cells
    e = parse_pd0(build(secs.values()))[0][0]
    assert e.n_beams == 4 and e.beam_vectors.shape == (4, 3)
    vb = e.extra['vertical_beam']
    ref = parse_pd0(recs[1])[0][0]
    np.testing.assert_allclose(vb['velocity'], ref.beam_velocity[4])
    np.testing.assert_allclose(vb['ranges'][:3], [2.40, 2.90, 3.40])
    np.testing.assert_allclose(vb['correlation'], ref.correlation[4])


def test_configuration_variants():
    """Beam angle codes, concave heads, leaders without the Y2K clock, zero cells, an unknown
    beam angle: decoded from the system configuration, or counted as bad."""
    rec = records(_data('RDI_test01.000'))[0]
    ref = parse_pd0(rec)[0][0]
    for code, angle in ((0, 15.0), (2, 30.0)):
        secs = sections(rec)
        secs[0x0000][5] = (secs[0x0000][5] & 0xFC) | code
        e = parse_pd0(build(secs.values()))[0][0]
        assert e.beam_angle_deg == angle
        np.testing.assert_allclose(e.beam_vectors, head_beam_vectors(angle, True))
    secs = sections(rec)
    secs[0x0000][4] &= 0xF7                       # concave
    e = parse_pd0(build(secs.values()))[0][0]
    assert e.extra['config']['beam_pattern'] == 'concave'
    np.testing.assert_allclose(e.beam_vectors[0], [-np.sin(np.deg2rad(20)), 0, np.cos(np.deg2rad(20))])
    secs = sections(rec)
    secs[0x0080] = secs[0x0080][:42]               # an old variable leader: RTC, no pressure, no Y2K
    e = parse_pd0(build(secs.values()))[0][0]
    assert e.time == ref.time and np.isnan(e.pressure_pa)
    secs = sections(rec)
    secs[0x0000][9] = 0                            # no cells
    for t in (0x0100, 0x0200, 0x0300, 0x0400):
        secs[t] = secs[t][:2]
    e = parse_pd0(build(secs.values()))[0][0]
    assert e.beam_velocity.shape == (4, 0) and e.ranges.shape == (0,)
    secs = sections(rec)
    secs[0x0000][5] |= 0x03                        # beam angle "other" ...
    secs[0x0000] = secs[0x0000][:58]               # ... and no beam angle byte
    out, st = parse_pd0(build(secs.values()) + rec)
    assert len(out) == 1 and st.bad_records == 1


def test_unknown_and_unreadable_records_are_counted():
    recs = records(_data('RDI_withBT.000'))
    secs = sections(recs[0])
    no_leader = build([s for t, s in secs.items() if t != 0x0000])
    bad_vel = dict(secs)
    bad_vel[0x0100] = secs[0x0100][:20]   # too short for 17 cells
    waves = build([struct.pack('<H', 0x0103) + bytes(20)], 0x79)
    stream = recs[0] + no_leader + build(bad_vel.values()) + waves + recs[1]
    out, st = parse_pd0(stream)
    assert [e.number for e in out] == [1, 2]
    assert (st.records, st.ensembles, st.bad_records, st.unknown_records, st.bad_checksums) == (5, 2, 2, 1, 0)
    assert st.skipped_bytes == 0


# ---------------------------------------------------------------- the stream: corruption, splits

@pytest.fixture(scope='module')
def mixed():
    """Real records of every file, interleaved (layouts change from record to record)."""
    groups = [records(_data(n)) for n in PD0_FILES]
    recs = []
    for k in range(12):
        for g in groups:
            recs.append(g[k % len(g)])
    expected = [e for r in recs for e in parse_pd0(r)[0]]
    return recs, expected, np.concatenate([[0], np.cumsum([len(parse_pd0(r)[0]) for r in recs])])


def test_mixed_stream_in_order_any_chunking(mixed):
    recs, expected, _ = mixed
    data = b''.join(recs)
    same_list(parse_pd0(data)[0], expected)
    for size in (1, 7, 100, 1000, 4096):
        p = Pd0Parser()
        got = []
        for i in range(0, len(data), size):
            got += p.feed(data[i:i + size])
        got += p.flush()
        same_list(got, expected)
        assert p.stats.skipped_bytes == 0 and p.stats.records == len(recs)


def test_split_at_every_byte_of_a_record():
    recs = records(_data('RDI_withBT.000'))[:3]
    data = b''.join(recs)
    expected = parse_pd0(data)[0]
    n0 = len(recs[0])
    for k in range(n0, n0 + len(recs[1]) + 1):
        p = Pd0Parser()
        got = p.feed(data[:k])
        assert len(got) == (1 if k < 2 * n0 else 2)   # each record as soon as it is complete
        got += p.feed(data[k:])
        got += p.flush()
        assert len(got) == 3
        for a, b in zip(got, expected):
            same(a, b)


def test_garbage_between_records(mixed):
    recs, expected, _ = mixed
    rng = np.random.default_rng(7)
    parts, garbage = [], 0
    for k, r in enumerate(recs):
        g = rng.integers(0, 256, rng.integers(0, 300)).astype(np.uint8).tobytes()
        if k % 3 == 0:   # things that look like a header
            g += b'\x7f\x7f' + struct.pack('<HBB', 500, 0, 3) + struct.pack('<3H', 12, 40, 100) + g[:20]
        if k % 5 == 0:
            g += b'\x7f\x79\x7f\x7f\x7f'
        parts += [g, r]
        garbage += len(g)
    data = b''.join(parts)
    for size in (None, 333):
        p = Pd0Parser()
        if size is None:
            got = p.feed(data)
        else:
            got = [e for i in range(0, len(data), size) for e in p.feed(data[i:i + size])]
        got += p.flush()
        same_list(got, expected)
        assert p.stats.skipped_bytes == garbage


def test_flipped_bytes_dropped_chunks_truncated_records(mixed):
    recs, expected_all, starts = mixed   # starts: the first ensemble of each record
    rng = np.random.default_rng(3)
    broken = {4: 'flip', 9: 'drop', 15: 'truncate', 22: 'flip', 23: 'flip', 30: 'drop', len(recs) - 1: 'truncate'}
    parts = []
    for k, r in enumerate(recs):
        r = bytearray(r)
        how = broken.get(k)
        if how == 'flip':   # in the data, past the header (a broken header is not a bad checksum)
            i = int(rng.integers(len(r) // 2, len(r) - 2))
            r[i] ^= 0xFF
        elif how == 'drop':
            i = int(rng.integers(len(r) // 2, len(r) - 40))
            del r[i:i + 37]
        elif how == 'truncate':
            r = r[:int(rng.integers(1, len(r) - 1))]
        parts.append(bytes(r))
    data = b''.join(parts)
    expected = [e for k in range(len(recs)) if k not in broken for e in expected_all[starts[k]:starts[k + 1]]]
    for size in (None, 1000):
        p = Pd0Parser()
        got = p.feed(data) if size is None else [e for i in range(0, len(data), size) for e in p.feed(data[i:i + size])]
        got += p.flush()
        same_list(got, expected)
        st = p.stats
        assert st.records == len(recs) - len(broken)
        assert st.bad_checksums >= 5    # the flipped and the dropped ones at least
        assert st.skipped_bytes == sum(len(parts[k]) for k in broken)
        assert st.bytes == len(data)


def test_a_cut_record_waits_for_its_end_and_is_dropped_at_flush():
    recs = records(_data('RDI_test01.000'))[:2]
    p = Pd0Parser()
    assert len(p.feed(recs[0] + recs[1][:500])) == 1
    assert p.feed(b'') == []
    assert len(p.flush()) == 0
    assert p.stats.skipped_bytes == 500 and p.stats.records == 1
    assert len(p.feed(recs[1])) == 1   # the parser goes on after a flush


# ---------------------------------------------------------------- fuzzing

if given is not None:
    FUZZ = settings(max_examples=120, deadline=2000, suppress_health_check=[HealthCheck.too_slow,
                                                                           HealthCheck.function_scoped_fixture])

    @needs_hypothesis
    @FUZZ
    @given(data=st.binary(max_size=3000), cuts=st.lists(st.integers(0, 3000), max_size=6))
    def test_random_bytes_never_raise(data, cuts):
        junk = (b'\x7f\x7f' + data[:40]) + data + b'\x7f'   # a header or two on the way
        p = Pd0Parser()
        got = []
        for a, b in zip([0] + sorted(cuts), sorted(cuts) + [len(junk)]):
            got += p.feed(junk[a:b])
        got += p.flush()
        assert p.stats.bytes == len(junk) and 0 <= p.stats.skipped_bytes <= len(junk)
        assert len(got) == p.stats.ensembles

    @needs_hypothesis
    @FUZZ
    @given(ops=st.lists(st.tuples(st.sampled_from(['flip', 'insert', 'delete', 'cut']), st.integers(0, 10 ** 6),
                                  st.integers(0, 255), st.integers(1, 64)), min_size=1, max_size=6),
           chunk=st.integers(16, 5000))
    def test_mutated_real_records_never_raise(mixed, ops, chunk):
        recs, expected_all, starts = mixed
        recs = recs[:8]
        parts = [bytearray(r) for r in recs]
        touched = set()
        for how, where, value, size in ops:
            k = where % len(parts)
            r = parts[k]
            i = (where // len(parts)) % max(len(r), 1)
            touched.add(k)
            if not r:
                continue
            if how == 'flip':
                r[i] ^= (value or 1)
            elif how == 'insert':
                r[i:i] = bytes([value]) * size
            elif how == 'delete':
                del r[i:i + size]
            else:
                del r[i:]
        data = b''.join(bytes(r) for r in parts)
        whole, st_whole = parse_pd0(data)
        p = Pd0Parser()
        got = [e for i in range(0, len(data), chunk) for e in p.feed(data[i:i + chunk])] + p.flush()
        same_list(got, whole)
        assert p.stats.as_dict() == st_whole.as_dict()
        # every record left alone is delivered, in order
        kept = [e for k in range(len(recs)) if k not in touched for e in expected_all[starts[k]:starts[k + 1]]]
        got_keys = [(e.number, e.time, e.n_cells) for e in whole]
        it = iter(got_keys)
        assert all(key in it for key in [(e.number, e.time, e.n_cells) for e in kept])


# ---------------------------------------------------------------- a long synthetic file

def test_a_synthetic_50_cell_file_reads_whole(tmp_path):
    """Real 4-beam records repeated to 50 cells and renumbered: read_pd0 through the stream
    parser in chunks gives every ensemble, in order."""
    recs = records(_data('RDI_test01.000'))
    n = 3000
    data = b''.join(renumber(recs[k % len(recs)], k + 1, 50) for k in range(n))
    path = tmp_path / 'synthetic.pd0'
    path.write_bytes(data)
    out = list(read_pd0(path))          # its speed: bench/adcp_parse_speed.py
    assert len(out) == n and [e.number for e in out[:3]] == [1, 2, 3] and out[0].n_cells == 50
