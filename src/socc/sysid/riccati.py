"""Kalman gain from noise covariances: the filter Riccati equation, batched.

Solves ``P = A P A' + Q - (A P C' + S)(C P C' + R)^-1 (A P C' + S)'`` for every model of a
batch with the structure-preserving doubling algorithm (Chu, Fan, Lin, Wang 2004), which
converges quadratically; returns ``K = (A P C' + S)(C P C' + R)^-1``. Where no stabilising
solution is found (non-detectable pair, indefinite covariances) K is NaN for that entry.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..errors import IdentificationError
from ._dense import small_matmul, solve_small

__all__ = ["kalman_gain"]


def kalman_gain(A, C, Q, R, S, max_iterations: int = 60, tolerance: float = 1e-12):
    """Batched Kalman gain of ``x+ = A x + w, y = C x + v`` with ``cov([w; v]) = [[Q, S], [S', R]]``.

    Parameters
    ----------
    A, C, Q, R, S : array_like, shapes (..., n, n), (..., l, n), (..., n, n), (..., l, l), (..., n, l)

    Returns
    -------
    K : ndarray (..., n, l)
    P : ndarray (..., n, n)
        The stabilising solution of the filter Riccati equation (the predicted state covariance).
    innovation : ndarray (..., l, l)
        ``C P C' + R``.

    Entries without a stabilising solution (``A - K C`` not stable) get NaN in ``K`` and ``P``;
    matrices of inconsistent shapes raise IdentificationError.
    """
    arrays = [np.asarray(x, float) for x in (A, C, Q, R, S)]
    if any(x.ndim < 2 for x in arrays):
        raise IdentificationError("kalman_gain needs matrices: A, C, Q, R, S with at least 2 axes")
    n, l = arrays[0].shape[-1], arrays[1].shape[-2]
    expected = {"A": (n, n), "C": (l, n), "Q": (n, n), "R": (l, l), "S": (n, l)}
    for (name, shape), x in zip(expected.items(), arrays):
        if x.shape[-2:] != shape:
            raise IdentificationError(f"{name} is {x.shape[-2:]} where A is {(n, n)} and C {(l, n)}: "
                                      f"expected {name} shaped (..., {shape[0]}, {shape[1]})")
    try:
        batch = np.broadcast_shapes(*(x.shape[:-2] for x in arrays))
    except ValueError:
        raise IdentificationError("the leading (batch) axes of A, C, Q, R, S do not broadcast: "
                                  + ", ".join(str(x.shape) for x in arrays)) from None
    flat = [np.ascontiguousarray(np.broadcast_to(x, batch + x.shape[-2:]).reshape((-1,) + x.shape[-2:]))
            for x in arrays]
    count = flat[0].shape[0]
    K = np.full((count, n, l), np.nan)
    P = np.full((count, n, n), np.nan)
    innovation = np.full((count, l, l), np.nan)
    _doubling(*flat, int(max_iterations), float(tolerance), K, P, innovation)
    with np.errstate(all="ignore"):
        radius = np.max(np.abs(_eigvals(flat[0] - K @ flat[1])), axis=-1)
    bad = ~np.isfinite(radius) | (radius >= 1.0) | ~np.all(np.isfinite(K), axis=(-2, -1))
    K[bad] = np.nan
    P[bad] = np.nan
    return (K.reshape(batch + (n, l)), P.reshape(batch + (n, n)), innovation.reshape(batch + (l, l)))


@njit(cache=True, nogil=True)
def _doubling(A, C, Q, R, S, max_iterations, tolerance, K, P, innovation):
    """The doubling iteration per entry, compiled: the matrices have a few rows, where a
    numpy or BLAS call costs more than its arithmetic."""
    n, l = A.shape[-1], C.shape[-2]
    eye_n, eye_l = np.eye(n), np.eye(l)
    t_nn = np.empty((6, n, n))
    t_nl, t_ln, t_ll = np.empty((n, l)), np.empty((l, n)), np.empty((l, l))
    for b in range(A.shape[0]):
        r_inv = solve_small(R[b], eye_l)
        small_matmul(S[b], r_inv, t_nl)
        small_matmul(t_nl, C[b], t_nn[0])
        a = (A[b] - t_nn[0]).T.copy()           # A_bar', removing the correlation of w and v
        small_matmul(t_nl, S[b].T, t_nn[0])
        h = Q[b] - t_nn[0]                       # Q_bar
        h = 0.5 * (h + h.T)
        small_matmul(C[b].T, r_inv, t_nl)
        g = np.empty((n, n))
        small_matmul(t_nl, C[b], g)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(h)) and np.all(np.isfinite(g))):
            continue
        for _ in range(max_iterations):
            small_matmul(g, h, t_nn[0])
            w = solve_small(eye_n + t_nn[0], eye_n)
            a_w = t_nn[1]
            small_matmul(a, w, a_w)
            small_matmul(a_w, g, t_nn[2])
            small_matmul(t_nn[2], a.T, t_nn[3])      # a w g a'
            small_matmul(a.T, h, t_nn[2])
            small_matmul(t_nn[2], w, t_nn[4])
            small_matmul(t_nn[4], a, t_nn[5])        # a' h w a
            small_matmul(a_w, a, t_nn[2])
            a = t_nn[2].copy()
            change, size = 0.0, 0.0
            for i in range(n):
                for j in range(n):
                    change = max(change, abs(t_nn[5, i, j]))
                    size = max(size, abs(h[i, j] + t_nn[5, i, j]))
            for i in range(n):
                for j in range(n):
                    g[i, j] += 0.5 * (t_nn[3, i, j] + t_nn[3, j, i])
            h = h + 0.5 * (t_nn[5] + t_nn[5].T)
            if not change / max(size, 1e-300) >= tolerance:  # converged, or NaN
                break
        small_matmul(C[b], h, t_ln)
        small_matmul(t_ln, C[b].T, t_ll)
        innovation[b] = t_ll + R[b]
        small_matmul(A[b], h, t_nn[0])
        small_matmul(t_nn[0], C[b].T, t_nl)
        K[b] = (t_nl + S[b]) @ solve_small(innovation[b], eye_l)
        P[b] = h


def _eigvals(x):
    out = np.full(x.shape[:-1], np.nan + 0j)
    finite = np.all(np.isfinite(x), axis=(-2, -1))
    out[finite] = np.linalg.eigvals(x[finite])
    return out
