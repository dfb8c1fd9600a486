"""Correct a dolfyn-style xarray Dataset of ADCP pings without ROS (`correct_dataset`).

The input is what ``dolfyn.read`` gives for a Nortek Signature (or any Dataset laid out the
same way): ``vel`` (``dir`` or ``beam``, ``range``, ``time``) in beam coordinates
(``attrs['coord_sys'] == 'beam'``; radial, positive away from the transducer), the
beam-to-instrument matrix ``beam2inst_orientmat``, the ``range`` of the cells along the
head's axis (m), the instrument's own attitude ``orientmat`` (``earth``, ``inst``, ``time``:
dolfyn's matrix, whose transpose is ENU <- instrument) -- or an external IMU's attitude given
as ``attitude`` -- and ``pressure`` (dbar, gauge) for the depth.

Each ping goes through exactly what the correction node runs (`pipeline.attitude_correct`,
`bias_correction.BiasPredictor`, `pipeline.subtract_bias`), with the node's own helpers for
the head's geometry (`adcp_processing.head_geometry_from_cells` of the cell centres, rounded
to float32 as the ``adcp/pings`` messages carry them), the attitude at the ping
(`adcp_processing.AttitudeBuffer`) and the depth (`motion_aiding.depth_from_pressure`), so
the results equal the node's outputs on the same data bit for bit (test/test_dataset.py).
By default it screens nothing and uses ``propulsion_mps`` as given: the node with
``propulsion_source: configured`` and ``qc_instrument: none`` where that rule set has nothing to
cut (a downward head in deep water; ``qc_instrument='none'`` adds the node's side lobes). With ``qc_instrument`` ('none', 'generic', 'rdi', 'nortek') and the
node's threshold overrides it screens as the node does (`quality_control`: correlation and
amplitude from ``corr`` and ``amp`` where the Dataset has them, fish, outliers, the surface's
or the bottom's side lobe, error velocity; `quality_control.thresholds_from_parameters` and
`quality_control.screen_cells`, which the node calls too): rejected cells are NaN and invalid,
``qc_flags`` has the node's per-cell bits and the attrs the counts of each rule. ``vertical_path``
('material', 'isobar') is the node's parameter of that name, and ``propulsion_source='measured'``
measures the speed through the water as the node does (`speed_through_water`) and predicts
with it once it has an estimate. Not taken from a Dataset: a bottom-track range (the bottom's
side lobe is cut at ``water_depth_m`` minus the depth), ``platform/velocity`` (a DVL's water
track), GPS referencing and the ensemble averages. The node's ``spectrum_tail`` (an f^-5 tail
above a subsurface spectrum's last valid bin) is ``spectrum_tail``, on by default as in the node.
The bias needs a directional wave spectrum (``spectrum``: frequency, energy, a1, b1 and
optionally a2, b2, e.g. the spectrum node's ``wavebias/spectrum`` or a wave buoy's); without
one the output has the attitude-corrected profiles only.

Examples
--------
>>> import numpy as np
>>> from wavebias_ros.dataset import correct_dataset, example_dataset
>>> ds = example_dataset()                       # 3 pings of a level, down-looking Signature
>>> out = correct_dataset(ds)
>>> out['vel_attitude_corrected'].dims
('earth', 'range', 'time')
>>> np.round(out['vel_attitude_corrected'].sel(earth='E').values[:, 0], 6).tolist()[:3]
[0.3, 0.3, 0.3]
>>> out['vel_attitude_corrected'].attrs['units']
'm s-1'
>>> screened = correct_dataset(ds, qc_instrument='none', water_depth_m=4.0)   # the bottom 2 m below
>>> screened['qc_flags'].values[:, 0].tolist()   # beyond 2 m cos 25 deg - 1 cell = 1.31 m: bottom side lobe
[0, 0, 2, 2, 2]
>>> screened.attrs['qc_bottom_side_lobe'], screened.attrs['qc_rejected']    # 3 cells x 3 pings
(9, 9)
"""
import numbers

import numpy as np

from . import quality_control as qc
from .adcp_processing import BIN_MAPPINGS, COVERED, AttitudeBuffer, head_geometry_from_cells, matrix_to_quaternion, rpy_to_matrix
from .bias_correction import BiasPredictor, PlatformState, prediction_uncertainty
from .directions import yaw_to_heading
from .dispersion import GRAVITY
from .motion_aiding import depth_from_pressure
from .pipeline import attitude_correct, spectrum_error, subtract_bias
from .platform import check_vertical_path, parse_tilt
from .speed_through_water import SpeedThroughWater

__all__ = ['beam_vectors_from_transformation', 'correct_dataset', 'example_dataset', 'screening_fields']

DBAR = 1e4                  # Pa
ATMOSPHERE = 101325.0       # Pa
COMPONENTS = ('motion', 'sweep', 'rotation', 'total')
_CF = {
    'E': ('eastward_sea_water_velocity', 'eastward'),
    'N': ('northward_sea_water_velocity', 'northward'),
    'U': ('upward_sea_water_velocity', 'upward'),
}


def beam_vectors_from_transformation(T):
    """Beam unit vectors (n_beams, 3) in the instrument frame from the beam-to-instrument
    matrix ``T`` (dolfyn's ``beam2inst_orientmat``: 3 x 3, or 4 x 4 with the rows x, y, z1,
    z2 of a 4-beam Janus head): the pseudo-inverse of its (x, y, z) rows, z the mean of z1 and
    z2, normalised.

    Examples
    --------
    >>> import numpy as np
    >>> s, c = np.sin(np.radians(25)), np.cos(np.radians(25))
    >>> T = np.array([[1 / (2 * s), 0, -1 / (2 * s), 0], [0, -1 / (2 * s), 0, 1 / (2 * s)],
    ...               [1 / (2 * c), 0, 1 / (2 * c), 0], [0, 1 / (2 * c), 0, 1 / (2 * c)]])
    >>> np.round(beam_vectors_from_transformation(T), 4).tolist()[0]
    [0.4226, 0.0, 0.9063]
    """
    T = np.asarray(T, dtype=float)
    if T.shape == (4, 4):
        T = np.vstack([T[0], T[1], 0.5 * (T[2] + T[3])])
    E = np.linalg.pinv(T)
    return E / np.linalg.norm(E, axis=1, keepdims=True)


def _time_ns(ds):
    return ds['time'].values.astype('datetime64[ns]').astype(np.int64)


def correct_dataset(ds, *, spectrum=None, attitude=None, mounting_rpy_deg=None, platform_depth_m=None,
                    tilt='hydrostatic', propulsion_mps=0.0, water_depth_m=None, correlation_threshold=None,
                    bin_mapping='none', n_directions=36, atmospheric_pressure=ATMOSPHERE,
                    water_density=1025.0, vertical_path='material', qc_instrument=None,
                    amplitude_threshold_db=None, error_velocity_max_mps=None, fish_threshold_db=None,
                    outlier_k=None, outlier_window=121, side_lobe_margin_cells=1.0, correlation_scale=None,
                    amplitude_scale_db=None, propulsion_source='configured', speed_window_s=300.0,
                    speed_reference_cells=4, spectrum_tail=True):
    """Attitude- and bias-corrected profiles of a dolfyn-style Dataset of beam velocities.

    Parameters
    ----------
    ds : xarray.Dataset
        ``vel`` (beam, range, time) in beam coordinates, ``beam2inst_orientmat``, ``range``,
        and ``orientmat`` unless ``attitude`` is given; ``pressure`` (dbar) unless
        ``platform_depth_m`` is.
    spectrum : mapping, optional
        ``frequency`` (Hz), ``energy`` (m^2/Hz), ``a1``, ``b1`` and optionally ``a2``, ``b2``
        (and ``energy_std``, ``a1_std``, ``b1_std`` for the prediction's uncertainty): the
        directional spectrum of the sea, for the bias prediction. None: no bias correction.
    spectrum_tail : bool
        The node's ``spectrum_tail`` (its default: true): fill the bins above the spectrum's last
        valid one, up to its highest frequency, with an f^-5 tail (`spectra.extend_tail`; for a
        subsurface platform's spectrum). A spectrum valid up to its last bin is not changed
        either way.
    attitude : ndarray, shape (n_time, 3, 3), optional
        The platform's attitude ENU <- body at each ping, from an external IMU; default: the
        instrument's own (``orientmat``, transposed), with the body frame the instrument's.
    mounting_rpy_deg : sequence of 3 floats, optional
        body <- instrument rotation (roll, pitch, yaw, deg), the correction node's
        ``mounting_rpy_deg``. Default with the instrument's own attitude: [180, 0, 0] for a
        head whose z axis points down (the body frame then has z up), else [0, 0, 0].
    platform_depth_m : float or ndarray (n_time,), optional
        The head's depth (m, positive down); default from ``pressure``.
    tilt, propulsion_mps, water_depth_m, vertical_path, n_directions
        The platform's tilt response ('hydrostatic', 'inertial', 'none' or gamma), its speed
        through the water (m/s), the water depth (None: deep) and the surface through its depth
        the platform follows ('material' or 'isobar': a vehicle holding its depth), as the
        correction node's parameters of the same names (``gamma`` for ``tilt``).
    qc_instrument : None, 'none', 'generic', 'rdi' or 'nortek'
        None (default): no screening, as before. Else the node's data-quality screening
        (`quality_control`) with that instrument's thresholds, ``correlation_threshold``,
        ``amplitude_threshold_db``, ``error_velocity_max_mps``, ``fish_threshold_db``,
        ``outlier_k`` (None or -1: the instrument's default, 0: off), ``outlier_window`` and
        ``side_lobe_margin_cells`` overriding them as the node's parameters of the same names
        ('none': the side lobes only). ``ds['corr']`` and ``ds['amp']``, where present, feed the
        beam rules, scaled to the ping messages' units (correlation 0..1, amplitude dB) by
        ``correlation_scale`` and ``amplitude_scale_db``: default 1/255 and 0.45 dB per count for
        a Teledyne RDI file (``attrs['inst_make'] == 'TRDI'``), 1/100 for a correlation in
        ``'%'`` (Nortek), else 1; then rounded to float32 as the messages carry them. The
        surface side lobe of an upward head is cut at its depth (> 0); the bottom's of a downward
        head at ``water_depth_m`` minus its depth (no bottom track is read from the Dataset).
    correlation_threshold
        With ``qc_instrument``: the screening's (above). Without: as `pipeline.attitude_correct`
        (None: 0, off), in the units of ``ds['corr']`` (as before).
    bin_mapping
        'none', 'nearest' or 'linear' (`pipeline.attitude_correct`).
    propulsion_source : 'configured' or 'measured'
        'measured': the node's speed through the water (`speed_through_water`, the bias-corrected
        relative velocity of the ``speed_reference_cells`` valid cells nearest the platform over
        ``speed_window_s``), used for the prediction from the ping after it first has an
        estimate (30 pings), ``propulsion_mps`` until then.

    Returns
    -------
    xarray.Dataset
        ``vel_attitude_corrected`` and ``vel_bias_corrected`` (earth: E, N, U; range; time; m/s),
        ``bias_motion``, ``bias_sweep``, ``bias_rotation``, ``bias_total`` and
        ``bias_uncertainty`` (horizontal: E, N; range; time), ``valid_attitude``, ``valid_bias``
        (range, time), ``z`` (range, time; m, up from the mean surface) and ``error_velocity``,
        with CF-style attributes; with ``qc_instrument`` also ``qc_flags`` (range, time; uint8,
        the node's per-cell ``flags``: one bit per rule, `quality_control.FLAGS`) and the counts of
        each rule in ``attrs`` (``qc_cells``, ``qc_<rule>``, ``qc_rejected``, as the node's
        diagnostics); with ``propulsion_source='measured'`` ``propulsion_used`` (time; m/s).
    """
    import xarray as xr
    tilt = parse_tilt(tilt)
    check_vertical_path(vertical_path)
    if bin_mapping not in BIN_MAPPINGS:
        raise ValueError(f'bin_mapping must be one of {tuple(BIN_MAPPINGS)}, not {bin_mapping!r}')
    if propulsion_source not in ('configured', 'measured'):
        raise ValueError(f"propulsion_source must be 'configured' or 'measured', not {propulsion_source!r}")
    thresholds = None
    if qc_instrument is not None:
        if isinstance(correlation_threshold, numbers.Real) and correlation_threshold > 1:
            raise ValueError(f'correlation_threshold is 0..1 with qc_instrument (the ping messages\' units: '
                             f'{correlation_threshold!r} would reject every beam; 0.5 for 50 %)')
        thresholds = qc.thresholds_from_parameters(
            qc_instrument, side_lobe_margin_cells=side_lobe_margin_cells, outlier_window=outlier_window,
            correlation_threshold=correlation_threshold, amplitude_threshold_db=amplitude_threshold_db,
            error_velocity_max_mps=error_velocity_max_mps, fish_threshold_db=fish_threshold_db, outlier_k=outlier_k)
    elif correlation_threshold is None:
        correlation_threshold = 0.0
    speed = None
    if propulsion_source == 'measured':
        if not (isinstance(speed_window_s, numbers.Real) and speed_window_s > 0):
            raise ValueError(f'speed_window_s must be a number > 0, not {speed_window_s!r}')
        if isinstance(speed_reference_cells, bool) or not isinstance(speed_reference_cells, numbers.Integral) \
                or not 1 <= speed_reference_cells <= 50:
            raise ValueError(f'speed_reference_cells must be an integer in 1..50, not {speed_reference_cells!r}')
        speed = SpeedThroughWater(window_s=speed_window_s, n_cells=speed_reference_cells)
    if ds.attrs.get('coord_sys', 'beam') != 'beam':
        raise ValueError(f"vel must be in beam coordinates, not {ds.attrs.get('coord_sys')!r} "
                         "(dolfyn.rotate2(ds, 'beam'))")
    vel = ds['vel'].values.astype(float)                    # (beam, range, time)
    nb, nc, nt = vel.shape
    E = beam_vectors_from_transformation(ds['beam2inst_orientmat'].values)[:nb]
    ranges = ds['range'].values.astype(float)
    cells = E[:, None, :] * (ranges[None, :, None] / np.abs(E[:, None, 2:3]))
    cells = cells.astype(np.float32)                        # as the ping messages carry them
    geom = head_geometry_from_cells(cells[..., 0], cells[..., 1], cells[..., 2])
    if attitude is None:
        R_inst = np.moveaxis(ds['orientmat'].values.astype(float), -1, 0).transpose(0, 2, 1)
        if mounting_rpy_deg is None:
            down = np.nanmedian(R_inst[:, 2, 2]) < 0
            mounting_rpy_deg = (180.0, 0.0, 0.0) if down else (0.0, 0.0, 0.0)
        mount = rpy_to_matrix(*np.deg2rad(np.asarray(mounting_rpy_deg, float)))
        R_body = R_inst @ mount.T
    else:
        R_body = np.asarray(attitude, dtype=float)
        mount = rpy_to_matrix(*np.deg2rad(np.asarray(mounting_rpy_deg or (0.0, 0.0, 0.0), float)))
    p = np.stack([cells[..., 0], cells[..., 1], cells[..., 2]], axis=-1).astype(float) @ mount.T
    z_offset = np.nanmean(p[..., 2], axis=0)
    head = head_error = None
    try:
        head, _ = geom.adcp_head(rotation=mount)
    except ValueError as exc:
        head_error = str(exc)
    t_ns = _time_ns(ds)
    buffer = AttitudeBuffer(keep_s=1e12, max_gap_s=1e12)
    for k in range(nt):
        buffer.add(int(t_ns[k]), matrix_to_quaternion(R_body[k]))
    if platform_depth_m is None:
        gauge = ds['pressure'].values.astype(float) * DBAR
        depths = np.array([max(0.0, float(depth_from_pressure(g + atmospheric_pressure, atmospheric_pressure,
                                                                water_density, GRAVITY))) for g in gauge])
    else:
        depths = np.broadcast_to(np.asarray(platform_depth_m, float), (nt,)).copy()
    corr = amp = None
    if thresholds is not None:
        corr, amp = screening_fields(ds, correlation_scale, amplitude_scale_db)
        outliers = qc.head_outlier_detector(thresholds) if thresholds.outlier_k > 0 else None
        counts = qc.new_counts()
        flags_out = np.zeros((nc, nt), np.uint8)
    elif correlation_threshold > 0 and 'corr' in ds:
        corr = ds['corr'].values.astype(float)
    predictor = s_err = None
    if spectrum is not None:
        if head is None:
            raise ValueError(f'no bias prediction for this head: {head_error}')
        predictor = BiasPredictor(n_directions=n_directions)
        f = np.asarray(spectrum['frequency']).ravel()
        top = np.nanmax(f) if spectrum_tail and np.isfinite(f).any() else None      # as the node
        predictor.set_spectrum(f, *(np.asarray(spectrum[k]).ravel() for k in ('energy', 'a1', 'b1')),
                               *(None if spectrum.get(k) is None else np.asarray(spectrum[k]).ravel()
                                 for k in ('a2', 'b2')), tail_to_hz=top)
        if all(spectrum.get(k) is not None for k in ('energy_std', 'a1_std', 'b1_std')):
            s_err = spectrum_error(*(np.asarray(spectrum[k]).ravel() for k in
                                     ('frequency', 'energy', 'a1', 'b1', 'energy_std', 'a1_std', 'b1_std')))
    out = {name: np.full((3, nc, nt), np.nan) for name in ('att', 'corr')}
    comps = {name: np.full((2, nc, nt), np.nan) for name in COMPONENTS + ('uncertainty',)}
    err = np.full((nc, nt), np.nan)
    z = np.full((nc, nt), np.nan)
    att_ok = np.zeros((nc, nt), bool)
    bias_ok = np.zeros((nc, nt), bool)
    used = np.full(nt, np.nan)
    measured = None
    for k in range(nt):
        looked = buffer.lookup(int(t_ns[k]))
        if looked.status != COVERED:
            continue
        R_att = looked.rotation
        R_head = R_att @ mount
        if thresholds is None:
            v, _, e, ok = attitude_correct(np.ascontiguousarray(vel[:, :, k]), geom.beam_vectors, R_head,
                                           ranges=geom.ranges,
                                           correlation=None if corr is None else np.ascontiguousarray(corr[:, :, k]),
                                           correlation_threshold=correlation_threshold, bin_mapping=bin_mapping)
        else:                                           # the node's screening (quality_control)
            beams, flags, _ = qc.beam_flags(np.ascontiguousarray(vel[:, :, k]), thresholds,
                                            None if corr is None else np.ascontiguousarray(corr[:, :, k]),
                                            None if amp is None else np.ascontiguousarray(amp[:, :, k]),
                                            outliers, geom.slanted)
            v, v_head, e, ok = attitude_correct(beams, geom.beam_vectors, R_head, ranges=geom.ranges,
                                                bin_mapping=bin_mapping)
            qc.screen_cells(geom, z_offset, R_head, depths[k], e, flags, ok, thresholds, velocities=(v, v_head),
                            bin_mapping=bin_mapping, water_depth=water_depth_m or 0.0)
            qc.count_flags(counts, flags, ok)
            flags_out[:, k] = flags
        zk = -depths[k] + z_offset
        out['att'][:, :, k] = v.T
        out['corr'][:, :, k] = v.T
        err[:, k], z[:, k], att_ok[:, k] = e, zk, ok
        propulsion = propulsion_mps if measured is None else measured
        used[k] = propulsion
        bias = None
        if predictor is not None:
            heading = float(yaw_to_heading(np.arctan2(R_att[1, 0], R_att[0, 0])))
            state = PlatformState(depth=depths[k], tilt=tilt, propulsion=propulsion, heading=heading,
                                  water_depth=water_depth_m or None, vertical_path=vertical_path)
            bias = predictor.predict(head, state)
        c, bv = v, np.zeros(nc, bool)
        if bias is not None:
            c, bv = subtract_bias(v, bias.total, zk)
        if speed is not None:            # as the node: the relative profile, bias-corrected where it is valid
            forward = np.array([R_att[0, 0], R_att[1, 0]])
            speed.add(t_ns[k] * 1e-9, zk, np.where((ok & bv)[:, None], c, v), ok, forward, -depths[k])
            measured = speed.propulsion() if len(speed) >= speed.min_pings else measured
        if bias is None:
            continue
        out['corr'][:, :, k] = c.T
        bias_ok[:, k] = bv
        for name in COMPONENTS:
            comps[name][:, :, k] = np.where(bv[:, None], getattr(bias, name)[:, :2], np.nan).T
        unc = prediction_uncertainty(bias, s_err, None, tilt)
        comps['uncertainty'][:, :, k] = np.where(bv[:, None], unc, np.nan).T

    coords = {'earth': ['E', 'N', 'U'], 'horizontal': ['E', 'N'], 'range': ds['range'].values, 'time': ds['time'].values}
    res = xr.Dataset(coords=coords)
    res['range'].attrs.update(units='m', long_name='distance of the cell along the head axis')
    for name, data, what in (('vel_attitude_corrected', out['att'], 'attitude-corrected'),
                             ('vel_bias_corrected', out['corr'], 'wave-bias-corrected')):
        res[name] = (('earth', 'range', 'time'), data)
        res[name].attrs.update(units='m s-1', long_name=f'{what} sea water velocity (ENU)',
                               component_standard_names=', '.join(_CF[c][0] for c in 'ENU'))
    for name in COMPONENTS + ('uncertainty',):
        key = f'bias_{name}'
        res[key] = (('horizontal', 'range', 'time'), comps[name])
        res[key].attrs.update(units='m s-1', long_name=(f'predicted wave-induced velocity bias: {name}' if name !=
                                                        'uncertainty' else 'uncertainty (1 sigma) of the predicted bias'))
    res['valid_attitude'] = (('range', 'time'), att_ok)
    res['valid_attitude'].attrs.update(long_name='cell has an attitude-corrected velocity', flag_values='0 1')
    res['valid_bias'] = (('range', 'time'), bias_ok)
    res['valid_bias'].attrs.update(long_name='cell has a bias-corrected velocity', flag_values='0 1')
    res['z'] = (('range', 'time'), z)
    res['z'].attrs.update(units='m', positive='up', standard_name='height', long_name='cell height above the mean surface')
    res['error_velocity'] = (('range', 'time'), err)
    res['error_velocity'].attrs.update(units='m s-1', long_name='error velocity of the beam solution')
    res.attrs.update(Conventions='CF-1.8', source='wavebias_ros.dataset.correct_dataset',
                     mounting_rpy_deg=list(map(float, mounting_rpy_deg or (0.0, 0.0, 0.0))),
                     tilt=str(tilt), propulsion_mps=float(propulsion_mps), vertical_path=vertical_path,
                     spectrum_tail=int(bool(spectrum_tail)))
    if thresholds is not None:
        res['qc_flags'] = (('range', 'time'), flags_out)
        res['qc_flags'].attrs.update(long_name='data-quality screening: the rules that flagged the cell',
                                     flag_masks=np.array(list(qc.FLAGS.values()), np.uint8),
                                     flag_meanings=' '.join(qc.FLAGS))
        res.attrs['qc_instrument'] = qc_instrument
        res.attrs.update({f'qc_{k}': int(n) for k, n in counts.items()})
    if speed is not None:
        res['propulsion_used'] = (('time',), used)
        res['propulsion_used'].attrs.update(units='m s-1', long_name='propulsion of the bias prediction: the '
                                            'measured speed through the water once estimated, else propulsion_mps')
        res.attrs['propulsion_source'] = 'measured'
    return res


def screening_fields(ds, correlation_scale=None, amplitude_scale_db=None):
    """``ds['corr']`` and ``ds['amp']`` (beam, range, time) in the ping messages' units (correlation
    0..1, amplitude dB, float32), or None where absent: RDI files (``attrs['inst_make'] == 'TRDI'``)
    1/255 and 0.45 dB per count, a correlation in '%' (Nortek) 1/100, else as they are; the
    scales given override.

    >>> c, a = screening_fields(example_dataset())
    >>> c is None and a is None
    True
    """
    rdi = str(ds.attrs.get('inst_make', '')).upper() in ('TRDI', 'RDI', 'TELEDYNE RDI')
    out = []
    for name, scale, default in (('corr', correlation_scale, None), ('amp', amplitude_scale_db, 0.45 if rdi else 1.0)):
        if name not in ds:
            out.append(None)
            continue
        if scale is None:
            scale = default if default is not None else (
                1 / 255.0 if rdi else 0.01 if ds[name].attrs.get('units') == '%' else 1.0)
        elif not (isinstance(scale, numbers.Real) and np.isfinite(scale) and scale > 0):
            raise ValueError(f"{'correlation_scale' if name == 'corr' else 'amplitude_scale_db'} must be a "
                             f'number > 0, not {scale!r}')
        out.append((ds[name].values.astype(float) * float(scale)).astype(np.float32).astype(float))
    return tuple(out)


def example_dataset(n_time=3, n_cells=5, beam_angle=25.0, current=(0.3, 0.0, 0.0)):
    """A small dolfyn-style Dataset: a level, down-looking 4-beam Signature at 2 m in a
    uniform current (for examples and tests)."""
    import xarray as xr
    s, c = np.sin(np.radians(beam_angle)), np.cos(np.radians(beam_angle))
    T = np.array([[1 / (2 * s), 0, -1 / (2 * s), 0], [0, -1 / (2 * s), 0, 1 / (2 * s)],
                  [1 / (2 * c), 0, 1 / (2 * c), 0], [0, 1 / (2 * c), 0, 1 / (2 * c)]], np.float32)
    E = beam_vectors_from_transformation(T)
    R = np.diag([1.0, -1.0, -1.0])                    # ENU <- instrument: z down, heading north
    radial = E @ (R.T @ np.asarray(current, float))
    vel = np.broadcast_to(radial[:, None, None], (4, n_cells, n_time)).astype(np.float32)
    time = np.datetime64('2026-01-01T00:00:00', 'ns') + np.arange(n_time) * np.timedelta64(1, 's')
    return xr.Dataset(
        {'vel': (('dir', 'range', 'time'), vel),
         'beam2inst_orientmat': (('x1', 'x2'), T),
         'orientmat': (('earth', 'inst', 'time'), np.broadcast_to(R.T[:, :, None], (3, 3, n_time)).astype(np.float32)),
         'pressure': (('time',), np.full(n_time, 2.0, np.float32))},
        coords={'dir': [1, 2, 3, 4], 'range': 0.6 + 0.5 * np.arange(n_cells), 'time': time,
                'earth': ['E', 'N', 'U'], 'inst': ['X', 'Y', 'Z']},
        attrs={'coord_sys': 'beam', 'inst_model': 'Signature1000', 'beam_angle': beam_angle})
