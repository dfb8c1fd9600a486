"""ADCP processing of beam velocities: bin mapping, beam -> instrument -> earth.

Names follow the instrument manuals (Teledyne RDI "ADCP Coordinate Transformation",
Nortek Signature principles of operation): beam coordinates are radial velocities along
each beam, positive away from the transducer; instrument coordinates are the head's (here
the body frame FLU); earth coordinates are ENU.
"""
import numpy as np

BIN_MAPPINGS = ('none', 'nearest', 'linear')


def bin_map(beams, Rs, e_body, ranges, method):
    """Map each tilted beam's cells back to the nominal vertical distances (RDI / Ott 2002).

    The cells of beam j lie on one line through the head, so their vertical distances
    scale by s_j(t) = |(R e_j)_z| / |e_j,z|; the nominal distance r_c is reached at
    along-axis range r_c / s_j(t), where the beam's profile is interpolated (or its
    nearest cell taken). Targets beyond the profile become NaN.
    """
    ez = np.einsum('tab,jb->tja', Rs, e_body)[..., 2]  # (nt, nb)
    s = np.abs(ez) / np.abs(e_body[:, 2])[None, :]
    target = ranges[None, None, :] / s[..., None]  # (nt, nb, nc) in nominal-range coordinates
    r = ranges
    if method == 'nearest':
        idx = np.clip(np.searchsorted(r, target), 1, r.size - 1) if r.size > 1 else np.zeros(target.shape, int)
        if r.size > 1:
            left = r[idx - 1]
            idx = np.where(np.abs(target - left) <= np.abs(r[idx] - target), idx - 1, idx)
        out = np.take_along_axis(beams, idx, axis=2)
        half = 0.5 * (r[1] - r[0]) if r.size > 1 else np.inf
        out = np.where((target < r[0] - half) | (target > r[-1] + half), np.nan, out)
        return out
    if r.size < 2:
        return beams
    i = np.clip(np.searchsorted(r, target) - 1, 0, r.size - 2)
    r0, r1 = r[i], r[i + 1]
    w = (target - r0) / (r1 - r0)
    b0 = np.take_along_axis(beams, i, axis=2)
    b1 = np.take_along_axis(beams, i + 1, axis=2)
    out = (1 - w) * b0 + w * b1
    return np.where((target < r[0]) | (target > r[-1]), np.nan, out)

