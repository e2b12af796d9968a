"""Compiled ``B``, ``D`` and noise covariances of one pulse, from MOESP's Cholesky factor.

The state-sequence method of :mod:`.subspace` (Van Overschee & De Moor 1996, alg. 2), written
on the upper-triangular factor ``R`` (``R'R = G``) of the Gram matrix in SLICOT's order
``[Uf Up Yp Yf]`` that :mod:`._moesp_kernel` has factored up to the ``Yf`` rows:

* the regression of ``Yf`` on ``[Uf Up Yp]`` is ``theta' = R11^-1 R12`` and that of ``Yf``
  without its first block on ``[Uf Up Yp y_s]`` is ``R_a^-1 R_b`` with ``R_a``, ``R_b`` the
  leading 62 rows of ``R`` (for m = l = 2, s = 10): two triangular solves (BLAS ``dtrsm``),
  no normal equations;
* ``X_i = Gamma^+ theta_w W_p`` and ``X_(i+1) = Gamma_up^+ theta_next,w W_p+`` as coefficient
  rows ``M1``, ``M2`` over the Gram indices; ``B``, ``D`` solve
  ``[X_(i+1) - A X_i; Y_i - C X_i] = [B; D] U_i`` through ``G[:, u_s] = R' R[:, u_s]``;
* the residual rows ``F`` give ``Sigma = F G F' / N = (F R')(F R')' / N`` (``Q``, ``S``, ``Ry``).

``Gamma`` is the kernel's orthonormal basis, so ``Gamma^+ = Gamma'``. Returns False (outputs
left NaN) where the ``Yf`` block does not factor.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._dense import solve_small, view_dot

_FAST = {"reassoc", "contract"}  # vectorise reductions; NaN/Inf semantics are kept


@njit(cache=True, nogil=True, fastmath=_FAST)
def inputs_and_noise(work, u_rows, q, a, c, m, l, s, n, n_columns, dsyrk, dpotrf, dtrsm, B, D, sigma):
    """Fill ``B (n, m)``, ``D (l, m)``, ``sigma (n + l, n + l)`` of one pulse. ``work`` is the
    kernel's factor (upper triangle, C order) up to row ``2ms + ls`` with ``R12`` beside it,
    in the order of :func:`._gram.moesp_gram_into` (``u_s`` the last ``m`` of ``Uf``);
    ``u_rows (m, size)`` the Gram matrix's rows of ``u_s`` (saved before the factorisation)."""
    size = work.shape[0]
    ms, ls = m * s, l * s
    n_factor = 2 * ms + ls
    now = ms - m            # u_s
    n_next = n_factor + l   # regressors of the next state sequence: [Uf Up Yp y_s]
    chars = np.array([ord("L"), ord("N"), ord("R")], np.int8)
    lower, notrans, right = chars[0:1], chars[1:2], chars[2:3]
    ints = np.array([ls, n_factor, size, ls - l, n_next - now, n_factor - ms, 0], np.int32)
    one, minus_one = np.ones(1), -np.ones(1)
    # the Yf block: R22' R22 = G22 - R12' R12, factored in place
    dsyrk(lower.ctypes, notrans.ctypes, ints[0:1].ctypes, ints[1:2].ctypes, minus_one.ctypes,
          work[0, n_factor:].ctypes, ints[2:3].ctypes, one.ctypes, work[n_factor, n_factor:].ctypes,
          ints[2:3].ctypes)
    dpotrf(lower.ctypes, ints[0:1].ctypes, work[n_factor, n_factor:].ctypes, ints[2:3].ctypes,
           ints[6:7].ctypes)
    if ints[6] != 0:
        return False
    # regression coefficients on the trailing regressors only (the bottom of a back
    # substitution does not need the top): theta_w' = R[Wp, Wp]^-1 R[Wp, Yf] and
    # theta_next' = R[W+, W+]^-1 R[W+, Yf_next], W+ = [u_s Up Yp y_s]. A C array is its
    # Fortran transpose, so X := X L^-1 with L = R' in Fortran's view.
    theta = work[ms:n_factor, n_factor:].copy()
    theta_next = work[now:n_next, n_next:].copy()
    dtrsm(right.ctypes, lower.ctypes, notrans.ctypes, notrans.ctypes, ints[0:1].ctypes, ints[5:6].ctypes,
          one.ctypes, work[ms, ms:].ctypes, ints[2:3].ctypes, theta.ctypes, ints[0:1].ctypes)
    dtrsm(right.ctypes, lower.ctypes, notrans.ctypes, notrans.ctypes, ints[3:4].ctypes, ints[4:5].ctypes,
          one.ctypes, work[now, now:].ctypes, ints[2:3].ctypes, theta_next.ctypes, ints[3:4].ctypes)
    # Gamma_up^+ = (Gamma_up' Gamma_up)^-1 Gamma_up'
    up = q[:ls - l]
    up_pinv = solve_small(up.T @ up, up.T.copy())
    # X_i = Gamma' theta_w W_p as coefficient rows m1 over the Gram indices; the residual rows
    # f = [X_(i+1) - A X_i; Y_i - C X_i], X_(i+1) = Gamma_up^+ theta_next W+
    q_t = q.T.copy()
    m1 = np.zeros((n, size))
    f = np.zeros((n + l, size))
    for i in range(ms, n_factor):
        for k in range(n):
            m1[k, i] = view_dot(q_t[k], theta[i - ms])
    for i in range(now, n_next):
        for k in range(n):
            f[k, i] = view_dot(up_pinv[k], theta_next[i - now])
    for i in range(ms, n_factor):
        for k in range(n):
            acc = 0.0
            for j in range(n):
                acc += a[k, j] * m1[j, i]
            f[k, i] -= acc
        for k in range(l):
            acc = 0.0
            for j in range(n):
                acc += c[k, j] * m1[j, i]
            f[n + k, i] -= acc
    for k in range(l):
        f[n + k, n_factor + k] += 1.0
    gu = u_rows[:, :n_next]  # G[u_s, :]; f is zero before u_s and after y_s
    fg = np.empty((m, n + l))
    for k in range(n + l):
        for j in range(m):
            fg[j, k] = view_dot(f[k, now:n_next], gu[j, now:n_next])
    coefficients = solve_small(gu[:, now:ms].copy(), fg)  # [B; D]' = G[u_s, u_s]^-1 (F G[:, u_s])'
    for k in range(n + l):
        for j in range(m):
            f[k, now + j] -= coefficients[j, k]
    for j in range(m):
        for k in range(n):
            B[k, j] = coefficients[j, k]
        for k in range(l):
            D[k, j] = coefficients[j, n + k]
    z = np.empty((n + l, n_next))  # F R'
    for r in range(n_next):
        lo = max(r, now)
        for k in range(n + l):
            z[k, r] = view_dot(f[k, lo:n_next], work[r, lo:n_next])
    for i in range(n + l):
        for j in range(i + 1):
            sigma[i, j] = view_dot(z[i], z[j]) / n_columns
            sigma[j, i] = sigma[i, j]
    return True
