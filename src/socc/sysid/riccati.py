"""Kalman gain from noise covariances: the filter Riccati equation, batched.

Solves ``P = A P A' + Q - (A P C' + S)(C P C' + R)^-1 (A P C' + S)'`` for every model of a
batch with the structure-preserving doubling algorithm (Chu, Fan, Lin, Wang 2004), which
converges quadratically; returns ``K = (A P C' + S)(C P C' + R)^-1``. Where no stabilising
solution is found (non-detectable pair, indefinite covariances) K is NaN for that entry.
"""

from __future__ import annotations

import numpy as np

__all__ = ["kalman_gain"]


def _t(x):
    return np.swapaxes(x, -1, -2)


def kalman_gain(A, C, Q, R, S, max_iterations: int = 60, tolerance: float = 1e-12):
    """Batched Kalman gain of ``x+ = A x + w, y = C x + v`` with ``cov([w; v]) = [[Q, S], [S', R]]``.

    Returns ``K (..., n, l)``, ``P (..., n, n)`` and ``innovation covariance (..., l, l)``.
    """
    A, C, Q, R, S = (np.asarray(x, float) for x in (A, C, Q, R, S))
    n = A.shape[-1]
    eye = np.eye(n)
    with np.errstate(all="ignore"):
        R_inv = _safe_inv(R)
        A_bar = A - S @ R_inv @ C           # remove the correlation of w and v
        Q_bar = Q - S @ R_inv @ _t(S)
        Q_bar = 0.5 * (Q_bar + _t(Q_bar))
        # doubling on the dual (control-form) equation with A -> A_bar', B R^-1 B' -> C' R^-1 C
        a = _t(A_bar).copy()
        g = _t(C) @ R_inv @ C
        h = Q_bar.copy()
        for _ in range(max_iterations):
            w = _safe_inv(eye + g @ h)
            a_w = a @ w
            g_new = g + a_w @ g @ _t(a)
            h_new = h + _t(a) @ h @ w @ a
            a = a_w @ a
            change = np.max(np.abs(h_new - h), axis=(-2, -1)) / np.maximum(np.max(np.abs(h_new), axis=(-2, -1)), 1e-300)
            g, h = 0.5 * (g_new + _t(g_new)), 0.5 * (h_new + _t(h_new))
            if np.all(~np.isfinite(change) | (change < tolerance)):
                break
        P = h
        innovation = C @ P @ _t(C) + R
        K = (A @ P @ _t(C) + S) @ _safe_inv(innovation)
        closed = A - K @ C
        radius = np.max(np.abs(_eigvals(closed)), axis=-1)
    bad = ~np.isfinite(radius) | (radius >= 1.0) | ~np.all(np.isfinite(K), axis=(-2, -1))
    K[bad] = np.nan
    P[bad] = np.nan
    return K, P, innovation


def _eigvals(x):
    out = np.full(x.shape[:-1], np.nan + 0j)
    finite = np.all(np.isfinite(x), axis=(-2, -1))
    out[finite] = np.linalg.eigvals(x[finite])
    return out


def _safe_inv(x):
    """Batched inverse with NaN (not an exception) for singular or non-finite entries."""
    out = np.full(x.shape, np.nan)
    finite = np.all(np.isfinite(x), axis=(-2, -1))
    if not finite.any():
        return out
    try:
        out[finite] = np.linalg.inv(x[finite])
    except np.linalg.LinAlgError:
        idx = np.argwhere(finite)
        for i in map(tuple, idx):
            try:
                out[i] = np.linalg.inv(x[i])
            except np.linalg.LinAlgError:
                pass
    return out
