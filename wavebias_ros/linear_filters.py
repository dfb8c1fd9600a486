"""Small linear-filter helpers shared by the motion filters (no ROS; numpy only)."""
import numpy as np

__all__ = ['sos_state_space', 'StateSpaceFilter']


def sos_state_space(sos):
    """(A, B, C, D) of a cascade of biquads in transposed direct form II (single input/output)."""
    A = np.zeros((0, 0))
    B = np.zeros(0)
    C = np.zeros(0)
    D = 1.0
    for b0, b1, b2, _, a1, a2 in sos:
        As = np.array([[-a1, 1.0], [-a2, 0.0]])
        Bs = np.array([b1 - a1 * b0, b2 - a2 * b0])
        Cs = np.array([1.0, 0.0])
        k = A.shape[0]
        # the section's input is the cascade's output so far: C x + D u
        A2 = np.zeros((k + 2, k + 2))
        A2[:k, :k] = A
        A2[k:, :k] = np.outer(Bs, C)
        A2[k:, k:] = As
        A, B = A2, np.r_[B, Bs * D]
        C = np.r_[b0 * C, Cs]
        D = b0 * D
    return A, B, C, D


class StateSpaceFilter:
    """A single-input single-output SOS cascade stepped one sample at a time on floats:
    ``y = C x + D u``, ``x' = A x + B u`` as one matrix-vector product (cheaper per call than
    ``scipy.signal.sosfilt`` on one sample). `settle` sets the steady state of a constant input."""

    def __init__(self, sos):
        A, B, C, D = sos_state_space(sos)
        n = A.shape[0]
        self._A, self._B = A, B
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = A
        M[:n, n] = B
        M[n, :n] = C
        M[n, n] = D
        self._M = M
        self._n = n
        self._z = np.zeros(n + 1)
        self._y = np.zeros(n + 1)

    def settle(self, u):
        """The steady state for the constant input ``u``."""
        self._z[:self._n] = np.linalg.solve(np.eye(self._n) - self._A, self._B * float(u))

    def step(self, u):
        """One sample: the output for input ``u``."""
        z, n = self._z, self._n
        z[n] = u
        self._M.dot(z, out=self._y)
        z[:n] = self._y[:n]
        return float(self._y[n])
