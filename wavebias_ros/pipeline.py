"""The correction of one ADCP ping, stage by stage, over numpy arrays (no ROS).

The correction node (`wavebias_ros.ros.nodes.correction_processor`) runs exactly these
functions on every ping; they are public so that a profile can be corrected without ROS:

1. `attitude_correct`: beam velocities -> the head frame (3-beam solutions where a beam of a
   4-beam head is missing) -> ENU with the head's attitude, after masking beams of low
   correlation and, optionally, mapping bins to the nominal depths (``bin_mapping``);
2. the wave bias of every cell: `bias_correction.BiasPredictor` (from a directional
   spectrum, the platform's depth, tilt response, propulsion and heading);
3. `subtract_bias`: the attitude-corrected profile minus the predicted horizontal bias,
   where the prediction is valid and the cell is under water;
4. `reference_to_ground`: relative profiles plus the platform's velocity over the ground
   minus its own Stokes drift (GPS referencing);
5. `spectrum_error`: the spectrum's jackknife errors condensed into the two numbers
   `bias_correction.prediction_uncertainty` takes.

Velocities are (n_cells, 3) arrays in m/s: radial beam velocities positive away from the
transducer; ENU x east, y north, z up. Rotations are 3 x 3 (ENU <- head frame).

Examples
--------
A 4-beam Janus head at 20 deg, level and pointing north, in a current of 0.3 m/s east:

>>> import numpy as np
>>> from wavebias_ros.pipeline import attitude_correct, subtract_bias
>>> s, c = np.sin(np.radians(20)), np.cos(np.radians(20))
>>> E = np.array([[s, 0, c], [-s, 0, c], [0, s, c], [0, -s, c]])   # beam unit vectors, head frame
>>> R_head = np.diag([1.0, -1.0, -1.0])                            # looking down: z into the water
>>> current = np.array([0.3, 0.0, 0.0])
>>> beams = np.tile((E @ (R_head.T @ current))[:, None], (1, 3))   # (beams, cells)
>>> v, v_head, error, valid = attitude_correct(beams, E, R_head)
>>> (np.round(v, 6) + 0.0).tolist()[0], valid.tolist()
([0.3, 0.0, 0.0], [True, True, True])
>>> bias = np.array([[0.01, 0.0, 0.0]] * 3)
>>> corrected, bias_valid = subtract_bias(v, bias, z=np.array([-2.0, -3.0, 1.0]))
>>> np.round(corrected[:, 0], 6).tolist(), bias_valid.tolist()
([0.29, 0.29, 0.3], [True, True, False])
"""
import numpy as np

from .adcp_processing import beam_to_instrument, bin_map, instrument_to_earth

__all__ = ['attitude_correct', 'reference_to_ground', 'spectrum_error', 'subtract_bias']


def attitude_correct(beam_velocity, beam_vectors, R_head, *, ranges=None, correlation=None,
                     correlation_threshold=0.0, bin_mapping='none'):
    """One ping's beam velocities -> the attitude-corrected ENU profile.

    Parameters
    ----------
    beam_velocity : ndarray, shape (n_beams, n_cells)
        Radial velocities (m/s, positive away from the transducer); NaN where missing.
    beam_vectors : ndarray, shape (n_beams, 3)
        Unit vectors of the beams in the head frame (`adcp_processing.HeadGeometry`).
    R_head : ndarray, shape (3, 3)
        The head's attitude at the ping: ENU <- head frame (the platform's attitude times the
        mounting rotation).
    ranges : ndarray, shape (n_cells,), optional
        Cell distances along the head axis (m); needed with ``bin_mapping``.
    correlation : ndarray, shape (n_beams, n_cells), optional
        Beam correlations; a beam below ``correlation_threshold`` (when > 0) is masked.
    correlation_threshold : float
    bin_mapping : {'none', 'nearest', 'linear'}
        Map each beam's bins to the cells' nominal depths with the ping's tilt
        (`adcp_processing.bin_map`).

    Returns
    -------
    velocity : ndarray, shape (n_cells, 3)
        ENU velocity of each cell (m/s).
    v_head : ndarray, shape (n_cells, 3)
        The same in the head frame.
    error : ndarray, shape (n_cells,)
        Error velocity (m/s; NaN when not over-determined).
    valid : ndarray of bool, shape (n_cells,)
        Cells with a solution and a finite ENU velocity.

    Examples
    --------
    >>> import numpy as np
    >>> s, c = np.sin(np.radians(25)), np.cos(np.radians(25))
    >>> E = np.array([[s, 0, c], [-s, 0, c], [0, s, c], [0, -s, c]])
    >>> b = np.array([[0.1], [0.1], [0.1], [np.nan]])                 # beam 4 missing
    >>> v, _, err, ok = attitude_correct(b, E, np.eye(3))
    >>> np.round(v[0], 6).tolist(), ok.tolist(), bool(np.isnan(err[0]))
    ([0.0, 0.0, 0.110338], [True], True)
    """
    b = np.array(beam_velocity, dtype=float)
    if correlation_threshold > 0 and correlation is not None:
        b[~(correlation >= correlation_threshold)] = np.nan
    if bin_mapping != 'none':
        b = bin_map(b[None], R_head[None], beam_vectors, ranges, bin_mapping)[0]
    v_head, error, ok = beam_to_instrument(b, beam_vectors)
    velocity = instrument_to_earth(v_head, R_head)
    valid = ok & np.all(np.isfinite(velocity), axis=1)
    return velocity, v_head, error, valid


def subtract_bias(velocity, bias_total, z):
    """The bias-corrected profile: ``velocity`` minus the predicted horizontal bias.

    Parameters
    ----------
    velocity : ndarray, shape (n_cells, 3)
        The attitude-corrected ENU profile (m/s).
    bias_total : ndarray, shape (n_cells, 3)
        The predicted total wave bias per cell (`bias_correction.BiasPrediction.total`).
    z : ndarray, shape (n_cells,)
        Cell heights (m, negative below the mean surface).

    Returns
    -------
    corrected : ndarray, shape (n_cells, 3)
        u and v minus the bias where it is valid (w passes through: the bias output carries no
        vertical component); unchanged elsewhere.
    bias_valid : ndarray of bool, shape (n_cells,)
        A finite prediction for a cell under water.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0.2, 0.1, 0.0], [0.2, 0.1, 0.0]])
    >>> corrected, ok = subtract_bias(v, np.array([[0.02, 0.01, 0.5], [np.nan] * 3]), np.array([-5.0, -6.0]))
    >>> np.round(corrected, 6).tolist(), ok.tolist()
    ([[0.18, 0.09, 0.0], [0.2, 0.1, 0.0]], [True, False])
    """
    bias_valid = np.all(np.isfinite(bias_total), axis=1) & (z < 0)
    corrected = velocity.copy()
    corrected[:, :2] = np.where(bias_valid[:, None], velocity[:, :2] - bias_total[:, :2], velocity[:, :2])
    return corrected, bias_valid


def reference_to_ground(velocity, ground_velocity, platform_stokes=None):
    """Relative velocities (m/s, (n_cells, 3)) referenced to the ground: plus the platform's
    velocity over the ground ``ground_velocity`` (east, north), minus the platform's own Stokes
    drift ``platform_stokes`` (east, north; `bias_correction.BiasPrediction.platform_stokes`),
    which moves the platform without being a current.

    Examples
    --------
    >>> import numpy as np
    >>> reference_to_ground(np.array([[0.1, 0.0, 0.0]]), np.array([0.5, 0.2]), np.array([0.02, 0.0])).tolist()
    [[0.58, 0.2, 0.0]]
    """
    v = velocity.copy()
    stokes = np.zeros(2) if platform_stokes is None else platform_stokes
    v[:, :2] += ground_velocity - stokes
    return v


def spectrum_error(f, energy, a1, b1, energy_std, a1_std, b1_std):
    """(relative error of the Stokes-weighted spectrum, direction error (rad)) from a
    spectrum's jackknife errors, or None without a usable bin.

    ``sqrt(sum (f^3 sigma_S)^2) / sum f^3 S`` (bins treated as independent) and the
    energy-weighted error of ``atan2(b1, a1)``: what `bias_correction.prediction_uncertainty`
    takes as ``spectrum_error``.

    Examples
    --------
    >>> import numpy as np
    >>> f = np.array([0.1, 0.2])
    >>> rel, sd = spectrum_error(f, np.array([1.0, 1.0]), np.array([1.0, 1.0]), np.zeros(2),
    ...                          np.array([0.1, 0.1]), np.zeros(2), np.array([0.1, 0.1]))
    >>> round(rel, 4), round(sd, 4)
    (0.0896, 0.1)
    """
    ok = np.isfinite(f) & np.isfinite(energy) & np.isfinite(energy_std) & (energy > 0)
    if not ok.any():
        return None
    w = f[ok] ** 3
    rel = float(np.sqrt(np.sum((w * energy_std[ok]) ** 2)) / np.sum(w * energy[ok]))
    r2 = a1[ok] ** 2 + b1[ok] ** 2
    with np.errstate(invalid='ignore', divide='ignore'):
        s_dir = np.sqrt((b1[ok] * a1_std[ok]) ** 2 + (a1[ok] * b1_std[ok]) ** 2) / r2
    e = energy[ok] * w
    good = np.isfinite(s_dir)
    sd = float(np.sum(e[good] * s_dir[good]) / np.sum(e[good])) if good.any() else 0.0
    return rel, sd
