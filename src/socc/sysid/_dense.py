"""Compiled dense linear algebra for the small matrices of one pulse (80 x 80 and below).

LAPACK through numpy costs more in call overhead, copies and workspace queries than in
arithmetic at these sizes (most of it OpenBLAS's blocked tridiagonalisation); these kernels run inside one compiled
loop over the batch instead, with the bare LAPACK routines of :mod:`._lapack` where those win.
Each is checked against numpy/LAPACK in ``tests/sysid/test_kernels.py``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._tridiagonal import tridiagonal_eigenvalues

_FAST = {"reassoc", "contract"}  # vectorise reductions; NaN/Inf semantics are kept


@njit(cache=True, nogil=True, fastmath=_FAST)
def _tridiagonalize(a, d, e):
    """Householder reduction of symmetric ``a`` (overwritten) to diagonal d, subdiagonal e.

    Each step reads the reflector from row ``k`` (the matrix is symmetric and updated in
    full: a contiguous row instead of a strided column), takes ``2 / v'v`` from the norm it
    already has, and forms ``p = beta A v`` as a sum of rows (no per-row reduction). The loops
    run over views indexed from 0, which the compiler vectorises (an index like ``a[i, j]``
    with ``j`` from ``k + 1`` carries a negative-index test per element).
    """
    n = a.shape[0]
    v = np.empty(n)
    p = np.empty(n)
    for k in range(n - 2):
        lo = k + 1
        m = n - lo
        row_k = a[k, lo:]
        norm2 = 0.0
        for i in range(m):
            norm2 += row_k[i] * row_k[i]
        d[k] = a[k, k]
        if norm2 == 0.0:
            e[k] = 0.0
            continue
        norm = np.sqrt(norm2)
        alpha = -norm if row_k[0] >= 0 else norm
        e[k] = alpha
        vs, ps = v[:m], p[:m]
        for i in range(m):
            vs[i] = row_k[i]
        vs[0] -= alpha
        beta = 1.0 / (norm2 + norm * abs(row_k[0]))  # 2 / v'v, as v'v = 2 norm (norm + |a_k,k+1|)
        for j in range(m):
            ps[j] = 0.0
        for i in range(m):
            row = a[lo + i, lo:]
            vi = beta * vs[i]
            for j in range(m):
                ps[j] += vi * row[j]
        vp = 0.0
        for i in range(m):
            vp += vs[i] * ps[i]
        half = 0.5 * beta * vp
        for i in range(m):
            ps[i] -= half * vs[i]
        for i in range(m):  # a <- H a H, the symmetric rank-2 update
            row = a[lo + i, lo:]
            vi, pi = vs[i], ps[i]
            for j in range(m):
                row[j] -= vi * ps[j] + pi * vs[j]
    if n >= 2:
        d[n - 2] = a[n - 2, n - 2]
        e[n - 2] = a[n - 1, n - 2]
    d[n - 1] = a[n - 1, n - 1]
    e[n - 1] = 0.0


@njit(cache=True, nogil=True)
def symmetric_eigenvalues(a):
    """Eigenvalues of symmetric ``a`` (not modified), descending; NaN if they do not converge.

    Householder tridiagonalisation, then root-free QL (:mod:`._tridiagonal`).
    """
    n = a.shape[0]
    out = np.empty(n)
    symmetric_eigenvalues_into(a, np.empty((n, n)), np.empty((2, n)), out)
    return out


@njit(cache=True, nogil=True)
def symmetric_eigenvalues_into(a, work, scratch, out):
    """:func:`symmetric_eigenvalues` into ``out (n,)`` with caller's scratch ``work (n, n)``,
    ``scratch (2, n)`` (no allocation in a pulse loop). Returns False where it failed."""
    work[:, :] = a
    d, e = scratch[0], scratch[1]
    _tridiagonalize(work, d, e)
    return tridiagonal_eigenvalues(d, e, out)


@njit(cache=True, nogil=True, fastmath=_FAST)
def small_matmul(a, b, out):
    """``out = a @ b`` by loops: for a few rows a BLAS call costs more than the product."""
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            s = 0.0
            for k in range(a.shape[1]):
                s += a[i, k] * b[k, j]
            out[i, j] = s


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def view_dot(x, y):
    """``x . y`` of two contiguous views indexed from 0 (vectorised: no negative-index test)."""
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i] * y[i]
    return acc


@njit(cache=True, nogil=True, fastmath=_FAST)
def _orthonormalize(q):
    """Modified Gram-Schmidt twice on the rows of q (n, size); False if rank-deficient."""
    n, size = q.shape
    for j in range(n):
        row = q[j]
        for _ in range(2):
            for i in range(j):
                dot = view_dot(q[i], row)
                other = q[i]
                for r in range(size):
                    row[r] -= dot * other[r]
        norm = np.sqrt(view_dot(row, row))
        if not norm > 1e-300:
            return False
        for r in range(size):
            row[r] /= norm
    return True


@njit(cache=True, nogil=True)
def _symmetric_eig_2(a, b, c):
    """Eigenvalues (descending) and orthonormal vectors (columns) of ``[[a, b], [b, c]]``."""
    values = np.empty(2)
    vectors = np.empty((2, 2))
    if b == 0.0:
        cs, sn = 1.0, 0.0
    else:
        theta = (c - a) / (2.0 * b)
        tt = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
        cs = 1.0 / np.sqrt(tt * tt + 1.0)
        sn = tt * cs
    # the rotation [[cs, sn], [-sn, cs]] diagonalises: a - tt b and c + tt b
    first, second = (a - sn / cs * b, c + sn / cs * b) if b != 0.0 else (a, c)
    if first >= second:
        values[0], values[1] = first, second
        vectors[0, 0], vectors[1, 0], vectors[0, 1], vectors[1, 1] = cs, -sn, sn, cs
    else:
        values[0], values[1] = second, first
        vectors[0, 0], vectors[1, 0], vectors[0, 1], vectors[1, 1] = sn, cs, cs, -sn
    return values, vectors


@njit(cache=True, nogil=True)
def _small_symmetric_eig(t):
    """Cyclic Jacobi on a small symmetric matrix: eigenvalues (descending) and vectors
    (for 2 x 2 the one rotation in closed form)."""
    n = t.shape[0]
    if n == 2:
        return _symmetric_eig_2(t[0, 0], t[0, 1], t[1, 1])
    a = t.copy()
    v = np.eye(n)
    for _ in range(50):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += a[i, j] * a[i, j]
        scale = 0.0
        for i in range(n):
            scale += a[i, i] * a[i, i]
        if off <= 1e-32 * scale or off == 0.0:
            break
        for p in range(n):
            for q in range(p + 1, n):
                if a[p, q] == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * a[p, q])
                tt = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(tt * tt + 1.0)
                s = tt * c
                for k in range(n):
                    akp, akq = a[k, p], a[k, q]
                    a[k, p] = c * akp - s * akq
                    a[k, q] = s * akp + c * akq
                for k in range(n):
                    apk, aqk = a[p, k], a[q, k]
                    a[p, k] = c * apk - s * aqk
                    a[q, k] = s * apk + c * aqk
                for k in range(n):
                    vkp, vkq = v[k, p], v[k, q]
                    v[k, p] = c * vkp - s * vkq
                    v[k, q] = s * vkp + c * vkq
    values = np.empty(n)
    for i in range(n):
        values[i] = a[i, i]
    order = np.argsort(-values)
    return values[order], v[:, order].copy()


@njit(cache=True, nogil=True, fastmath=_FAST)
def dominant_subspace(p, n, max_iterations=40):
    """Orthonormal eigenvectors (size, n) of the ``n`` largest eigenvalues of symmetric ``p``.

    Subspace iteration with a Rayleigh-Ritz step, started from the ``n`` columns of ``p``
    with the largest diagonal; it converges at the rate ``lambda_(n+1) / lambda_n`` per step.
    It stops when the residual ``||P Q - Q T||_F`` is below ``1e-14 theta_n`` or, at its
    rounding floor, stalls below ``1e-13 theta_1`` (``theta`` the Ritz values); the subspace
    it returns is then within ``residual / (lambda_n - lambda_(n+1))`` of the exact one
    (Davis-Kahan), which the caller adds to its error bound. A gap too small for that within ``max_iterations``
    steps is reported as not converged: the caller must then use a direct method
    (:mod:`._moesp_kernel` falls back to LAPACK's SVD), never the unconverged vectors.

    Returns the vectors, their Ritz values (descending), whether it converged and the last
    residual. The basis is kept as rows (n, size), so every product is a contiguous dot
    product.
    """
    size = p.shape[0]
    q = np.empty((n, size))
    diag = np.empty(size)
    for i in range(size):
        diag[i] = p[i, i]
    start = np.empty(n, np.int64)
    for j in range(n):  # the n largest diagonal entries, by selection (no sort, no allocation)
        best = -1
        for i in range(size):
            taken = False
            for k in range(j):
                taken = taken or start[k] == i
            if not taken and (best < 0 or diag[i] > diag[best]):
                best = i
        start[j] = best
        q[j] = p[best]  # p is symmetric: row = column
    if not _orthonormalize(q):
        for j in range(n):
            q[j] = 0.0
            q[j, start[j]] = 1.0
    z = np.empty((n, size))
    t = np.empty((n, n))
    converged = False
    residual = np.inf
    for _ in range(max_iterations):
        for j in range(n):
            for r in range(size):
                z[j, r] = view_dot(p[r], q[j])
        top = 0.0
        smallest = np.inf
        for i in range(n):
            for j in range(n):
                t[i, j] = view_dot(q[i], z[j])
            top = max(top, t[i, i])
            smallest = min(smallest, abs(t[i, i]))
        previous = residual
        residual = 0.0
        for j in range(n):
            zj = z[j]
            for r in range(size):
                s = zj[r]
                for i in range(n):
                    s -= q[i, r] * t[i, j]
                residual += s * s
        residual = np.sqrt(residual)
        # converged relative to the smallest wanted eigenvalue (a weak direction is what the
        # second pole depends on), or at the rounding floor ~ eps theta_1 where it stalls
        if residual <= 1e-14 * smallest or (residual <= 1e-13 * top and residual > 0.5 * previous):
            converged = True
            break
        q[:, :] = z
        if not _orthonormalize(q):
            break
    for i in range(n):
        for j in range(i):
            t[i, j] = t[j, i] = 0.5 * (t[i, j] + t[j, i])
    values, vectors = _small_symmetric_eig(t)
    rotated = np.zeros((size, n))
    for j in range(n):
        for i in range(n):
            c = vectors[i, j]
            qi = q[i]
            for r in range(size):
                rotated[r, j] += qi[r] * c
    return rotated, values, converged, residual


@njit(cache=True, nogil=True)
def solve_small(lhs, rhs):
    """``lhs x = rhs`` by Gaussian elimination with partial pivoting; NaN where singular."""
    n = lhs.shape[0]
    a = lhs.copy()
    x = rhs.copy()
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale = max(scale, abs(a[i, j]))
    for k in range(n):
        pivot_row = k
        for i in range(k + 1, n):
            if abs(a[i, k]) > abs(a[pivot_row, k]):
                pivot_row = i
        if not abs(a[pivot_row, k]) > 1e-14 * scale:
            x[:, :] = np.nan
            return x
        if pivot_row != k:
            for j in range(n):
                a[k, j], a[pivot_row, j] = a[pivot_row, j], a[k, j]
            for j in range(x.shape[1]):
                x[k, j], x[pivot_row, j] = x[pivot_row, j], x[k, j]
        for i in range(k + 1, n):
            f = a[i, k] / a[k, k]
            for j in range(k, n):
                a[i, j] -= f * a[k, j]
            for j in range(x.shape[1]):
                x[i, j] -= f * x[k, j]
    for k in range(n - 1, -1, -1):
        for j in range(x.shape[1]):
            s = x[k, j]
            for i in range(k + 1, n):
                s -= a[k, i] * x[i, j]
            x[k, j] = s / a[k, k]
    return x
