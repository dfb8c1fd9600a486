"""What an ADCP's own records say, without ROS: the byte-stream decoder that recognises PD0 or
AD2CP (`StreamDecoder`), the instrument's attitude as the rotation ENU <- head frame
(`instrument_to_enu`) and the head's velocity over ground from bottom track
(`bottom_track_velocity`). The ADCP driver node (`wavebias_ros.ros.nodes.adcp_driver_processor`)
and `wavebias convert` use exactly these.

Examples
--------
>>> import numpy as np
>>> from wavebias_ros.adcp_instrument import bottom_track_velocity
>>> s, c = np.sin(np.radians(20)), np.cos(np.radians(20))
>>> E = np.array([[s, 0, c], [-s, 0, c], [0, s, c], [0, -s, c]])   # a Janus head, z down the axis
>>> v, cov, n = bottom_track_velocity(E, -E @ np.array([0.5, 0.0, 0.0]))
>>> (np.round(v, 6) + 0.0).tolist(), n
([0.5, 0.0, 0.0], 4)
"""
import numpy as np

from .adcp_ensemble import ParserStats

FORMATS = ('auto', 'pd0', 'ad2cp')

# ====================================================================== stream decoding

def _parser(fmt):
    """A fresh stream parser of format ``fmt`` ('pd0' or 'ad2cp')."""
    if fmt == 'pd0':
        from .pd0 import Pd0Parser
        return Pd0Parser()
    from .ad2cp import Ad2cpParser
    return Ad2cpParser()


class StreamDecoder:
    """Bytes -> ensembles with the parser of ``fmt``, or with the one that recognises the
    stream (``fmt='auto'``): until then every chunk goes to both parsers, and the first to
    deliver a valid record (the larger count if both do in the same chunk) is kept, with
    what it delivered; the other is dropped.

    Parameters
    ----------
    fmt : {'auto', 'pd0', 'ad2cp'}
        The stream's format, or 'auto' to recognise it.

    Examples
    --------
    >>> decoder = StreamDecoder('auto')
    >>> decoder.feed(b'not an instrument'), decoder.format
    ([], None)
    """

    def __init__(self, fmt='auto'):
        if fmt not in FORMATS:
            raise ValueError(f'format must be one of {list(FORMATS)}, not {fmt!r}')
        self.format = None if fmt == 'auto' else fmt
        self._trials = {f: _parser(f) for f in ('pd0', 'ad2cp')} if fmt == 'auto' else {}
        self._parser = None if fmt == 'auto' else _parser(fmt)
        self.detection_bytes = 0   # bytes read before the format was known

    @property
    def stats(self):
        """The active parser's `ParserStats` (during detection: bytes read, nothing else)."""
        if self._parser is not None:
            return self._parser.stats
        return ParserStats(bytes=self.detection_bytes, skipped_bytes=self.detection_bytes)

    def feed(self, data):
        """The ensembles completed by ``data`` (bytes)."""
        if not data:
            return []
        if self._parser is not None:
            return list(self._parser.feed(data))
        return self._detect(data)

    def _detect(self, data):
        self.detection_bytes += len(data)
        found = {f: list(p.feed(data)) for f, p in self._trials.items()}
        records = {f: p.stats.records for f, p in self._trials.items()}
        best = max(records, key=records.get)
        if records[best] == 0:
            return []
        self.format, self._parser = best, self._trials[best]
        self._trials = {}
        return found[best]

    def flush(self):
        """The ensembles still held at the end of a stream (or at a break in it)."""
        if self._parser is None:
            return []
        return list(self._parser.flush() or ())


# ====================================================================== attitude

def _rotation_matrix(m):
    """The rotation nearest to ``m`` (a stored float32 AHRS matrix is orthonormal to 1e-4
    only), or None when ``m`` is not a finite, non-degenerate 3 x 3 matrix."""
    if m is None:
        return None
    m = np.asarray(m, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        return None
    u, s, vt = np.linalg.svd(m)
    if s[-1] < 0.5 or s[0] > 1.5:
        return None
    r = u @ vt
    if np.linalg.det(r) < 0:
        return None
    return r


def instrument_to_enu(ens):
    """The rotation ENU <- head frame of an ensemble from the instrument's own attitude, or
    None when it has none (the head frame: `adcp_ensemble`, z out of the transducer face).

    AD2CP: the parser's `ad2cp.instrument_attitude` (the AHRS matrix, or Nortek's H P of
    heading, pitch and roll; the head turned 180 deg about x when down-looking). PD0
    (heading, pitch and roll only): RDI's matrix M of the coordinate transformation manual
    (`pd0.rdi_attitude_matrix`: 180 deg added to the roll of an upward-looking instrument,
    the internal sensor's pitch turned into a gimbal pitch as the instrument does) times
    `pd0.HEAD_FROM_RDI`; the measured tilts are used even when the instrument was told (EX)
    not to use them in its own transformation: this is the attitude it measured. Other
    formats: `Ensemble.attitude_matrix`. A stored matrix (float32 in the records) is
    replaced by its nearest rotation.

    Parameters
    ----------
    ens : adcp_ensemble.Ensemble
        One ensemble from `StreamDecoder` (or `pd0.Pd0Parser`, `ad2cp.Ad2cpParser`).

    Returns
    -------
    ndarray, shape (3, 3), or None
        ENU <- head frame: ``v_enu = R @ v_head``.
    """
    if ens.format == 'ad2cp':
        from .ad2cp import instrument_attitude
        return _rotation_matrix(instrument_attitude(ens))
    if ens.format != 'pd0':
        return _rotation_matrix(ens.attitude_matrix)
    angles = (ens.heading_deg, ens.pitch_deg, ens.roll_deg)
    if not all(np.isfinite(a) for a in angles):
        return None
    from .pd0 import HEAD_FROM_RDI, rdi_attitude_matrix
    cfg = (ens.extra or {}).get('config', {})
    M = rdi_attitude_matrix(*angles, ens.orientation == 'up', True, cfg.get('gimbal_pitch', True))
    return _rotation_matrix(np.asarray(M, dtype=float).reshape(3, 3) @ HEAD_FROM_RDI)


# ====================================================================== bottom track

def bottom_track_velocity(beam_vectors, bottom_velocity):
    """(velocity over ground (3,), covariance (3, 3) or None, beams used) of the head in the
    head frame from the radial bottom velocities, or (None, None, n) with < 3 valid beams.

    The bottom's radial velocity on beam i is e_i . (v_bottom - v_head) = -e_i . v_head;
    least squares over the beams with a lock. With more than 3 beams the covariance is the
    residual variance times (E^T E)^-1; with exactly 3 it is unknown (None).

    Parameters
    ----------
    beam_vectors : ndarray, shape (n_beams, 3)
        Beam unit vectors in the head frame (`adcp_ensemble.Ensemble.beam_vectors`).
    bottom_velocity : ndarray, shape (n_beams,)
        Radial bottom velocities (m/s, positive away from the transducer); NaN without a lock.

    Returns
    -------
    velocity : ndarray, shape (3,), or None
        The head's velocity over the ground in the head frame (m/s).
    covariance : ndarray, shape (3, 3), or None
        Its covariance ((m/s)^2); None with exactly 3 beams.
    n : int
        The beams used.

    Examples
    --------
    >>> import numpy as np
    >>> s, c = np.sin(np.radians(30)), np.cos(np.radians(30))
    >>> E = np.array([[s, 0, c], [-s, 0, c], [0, s, c], [0, -s, c]])
    >>> v, cov, n = bottom_track_velocity(E, np.r_[-E[:3] @ [0.0, 1.0, 0.0], np.nan])
    >>> (np.round(v, 6) + 0.0).tolist(), cov, n
    ([0.0, 1.0, 0.0], None, 3)
    """
    b = np.asarray(bottom_velocity, dtype=float).ravel()
    E = np.asarray(beam_vectors, dtype=float)[:b.size]
    ok = np.isfinite(b) & np.all(np.isfinite(E), axis=1)
    n = int(ok.sum())
    if n < 3:
        return None, None, n
    E, b = E[ok], b[ok]
    if np.linalg.matrix_rank(E, tol=1e-6) < 3:
        return None, None, n
    v_rel, *_ = np.linalg.lstsq(E, b, rcond=None)
    cov = None
    if n > 3:
        residual = b - E @ v_rel
        sigma2 = float(residual @ residual) / (n - 3)
        cov = sigma2 * np.linalg.inv(E.T @ E)
    return -v_rel, cov, n
