"""Least-squares B, D and initial state for given A and C (SLICOT IB01CD/IB01QD's problem).

With ``A`` and ``C`` fixed, the output of ``x[k+1] = A x + B u, y = C x + D u`` is linear in
``x0``, ``B`` and ``D``::

    y[k] = C A^k x0 + sum_{j<k} C A^(k-1-j) B u[j] + D u[k],

so they follow from one linear least-squares problem over the whole record. The normal
equations are accumulated sample by sample (numba), with column scaling before solving.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..errors import IdentificationError

__all__ = ["regress_input_matrices", "estimate_initial_state"]


@njit(cache=True, nogil=True)
def _normal_equations(A, C, u, y, with_bd):
    batch, n = A.shape[0], A.shape[1]
    l, m, n_samples = C.shape[1], u.shape[1], u.shape[2]
    p = n + (n * m + l * m if with_bd else 0)
    lhs = np.zeros((batch, p, p))
    rhs = np.zeros((batch, p))
    for b in range(batch):
        sx = np.eye(n)                   # d x / d x0      (n, n)
        sb = np.zeros((n, n * m))        # d x / d vec(B)  (n, n m), vec row-major (a, c)
        phi = np.zeros((l, p))
        for k in range(n_samples):
            for i in range(l):
                for q in range(p):
                    phi[i, q] = 0.0
                for j in range(n):
                    cij = C[b, i, j]
                    for q in range(n):
                        phi[i, q] += cij * sx[j, q]
                    if with_bd:
                        for q in range(n * m):
                            phi[i, n + q] += cij * sb[j, q]
                if with_bd:
                    for c in range(m):
                        phi[i, n + n * m + i * m + c] = u[b, c, k]
            for i in range(l):
                for q in range(p):
                    rhs[b, q] += phi[i, q] * y[b, i, k]
                    for r in range(q, p):
                        lhs[b, q, r] += phi[i, q] * phi[i, r]
            # propagate the sensitivities
            new_sx = A[b] @ sx
            if with_bd:
                new_sb = A[b] @ sb
                for a in range(n):
                    for c in range(m):
                        new_sb[a, a * m + c] += u[b, c, k]
                sb = new_sb
            sx = new_sx
        for q in range(p):
            for r in range(q):
                lhs[b, q, r] = lhs[b, r, q]
    return lhs, rhs


def _solve(lhs, rhs):
    scale = np.sqrt(np.maximum(np.einsum("bii->bi", lhs), np.finfo(float).tiny))
    scaled = lhs / scale[:, :, None] / scale[:, None, :]
    out = np.full(rhs.shape, np.nan)
    for b in range(lhs.shape[0]):
        if np.all(np.isfinite(scaled[b])) and np.all(np.isfinite(rhs[b])):
            out[b] = np.linalg.lstsq(scaled[b], rhs[b] / scale[b], rcond=1e-12)[0] / scale[b]
    return out


def _flatten(A, C, u, y):
    A = np.asarray(A, float)
    shape = A.shape[:-2]
    A = A.reshape((-1,) + A.shape[-2:])
    C = np.asarray(C, float).reshape((-1,) + np.shape(C)[-2:])
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    if u.ndim == 1:
        u = u[None]
    if y.ndim == 1:
        y = y[None]
    u = np.broadcast_to(u, shape + u.shape[-2:]).reshape((-1,) + u.shape[-2:])
    y = np.broadcast_to(y, shape + y.shape[-2:]).reshape((-1,) + y.shape[-2:])
    if u.shape[-1] != y.shape[-1] or y.shape[-2] != C.shape[-2]:
        raise IdentificationError(f"u {u.shape}, y {y.shape} and C {C.shape} do not fit together")
    return shape, A, C, np.ascontiguousarray(u), np.ascontiguousarray(y)


def regress_input_matrices(A, C, u, y):
    """Initial state, B and D by least squares for given A, C (batched).

    Parameters
    ----------
    A : (..., n, n); C : (..., l, n); u : (..., m, n_samples); y : (..., l, n_samples)

    Returns
    -------
    x0 (..., n), B (..., n, m), D (..., l, m)
    """
    shape, A, C, u, y = _flatten(A, C, u, y)
    n, l, m = A.shape[-1], C.shape[-2], u.shape[-2]
    lhs, rhs = _normal_equations(A, C, u, y, True)
    theta = _solve(lhs, rhs)
    x0 = theta[:, :n]
    B = theta[:, n:n + n * m].reshape(-1, n, m)
    D = theta[:, n + n * m:].reshape(-1, l, m)
    return x0.reshape(shape + (n,)), B.reshape(shape + (n, m)), D.reshape(shape + (l, m))


def estimate_initial_state(model, u, y):
    """Initial state that best explains ``y - simulate(u, x0=0)`` (batched), shape (..., n)."""
    free = np.asarray(y, float) - model.simulate(u)
    shape, A, C, u_flat, residual = _flatten(model.A, model.C, u, free)
    lhs, rhs = _normal_equations(A, C, u_flat, residual, False)
    return _solve(lhs, rhs).reshape(shape + (A.shape[-1],))
