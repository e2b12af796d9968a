"""Batched simulation and one-step prediction of discrete state-space models (numba)."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["simulate_state_space", "predict_state_space"]


@njit(cache=True, nogil=True)
def _run(A, B, C, D, K, u, y, x0, use_k):
    batch, n = A.shape[0], A.shape[1]
    m, l = B.shape[2], C.shape[1]
    n_samples = u.shape[2]
    out = np.empty((batch, l, n_samples))
    x = np.empty(n)
    xn = np.empty(n)
    e = np.empty(l)
    for b in range(batch):
        for i in range(n):
            x[i] = x0[b, i]
        for k in range(n_samples):
            for i in range(l):
                acc = 0.0
                for j in range(n):
                    acc += C[b, i, j] * x[j]
                for j in range(m):
                    acc += D[b, i, j] * u[b, j, k]
                out[b, i, k] = acc
                e[i] = y[b, i, k] - acc if use_k else 0.0
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += A[b, i, j] * x[j]
                for j in range(m):
                    acc += B[b, i, j] * u[b, j, k]
                if use_k:
                    for j in range(l):
                        acc += K[b, i, j] * e[j]
                xn[i] = acc
            for i in range(n):
                x[i] = xn[i]
    return out


def _batch(a, shape):
    """``a`` broadcast to the leading ``shape`` and flattened to (batch, ...) float64, contiguous."""
    a = np.asarray(a, dtype=float)
    return np.ascontiguousarray(np.broadcast_to(a, shape + a.shape[-2:]).reshape((-1,) + a.shape[-2:]))


def _flat(A, B, C, D, u, initial_state):
    shape = A.shape[:-2]
    n = A.shape[-1]
    u = _batch(u, shape)
    if initial_state is None:
        x0 = np.zeros((u.shape[0], n))
    else:
        x0 = np.ascontiguousarray(np.broadcast_to(initial_state, shape + (n,)).reshape(-1, n), dtype=float)
    return shape, _batch(A, shape), _batch(B, shape), _batch(C, shape), _batch(D, shape), u, x0


def simulate_state_space(A, B, C, D, u, initial_state=None):
    shape, A, B, C, D, u, x0 = _flat(A, B, C, D, u, initial_state)
    K = np.zeros((A.shape[0], A.shape[1], C.shape[1]))
    out = _run(A, B, C, D, K, u, np.zeros((u.shape[0], C.shape[1], u.shape[2])), x0, False)
    return out.reshape(shape + out.shape[-2:])


def predict_state_space(A, B, C, D, K, u, y, initial_state=None):
    shape, A, B, C, D, u, x0 = _flat(A, B, C, D, u, initial_state)
    out = _run(A, B, C, D, _batch(K, shape), u, _batch(y, shape), x0, True)
    return out.reshape(shape + out.shape[-2:])
