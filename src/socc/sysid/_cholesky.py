"""Compiled Cholesky factor of the leading rows of one pulse's Gram matrix (80 x 80 and below).

MOESP needs the rows of the upper factor ``R`` (``R'R = G``) that belong to ``[Uf Up Yp]``,
including their ``Yf`` columns (``R12 = R11^-T G12``), and ``P = R12[Wp]' R12[Wp]``. LAPACK's
``dpotrf`` + ``dtrsm`` + ``dsyrk`` do this in three calls whose blocking and dispatch cost
more than the ~80,000 multiply-adds at these sizes. Here one right-looking pass over the C
upper triangle does both factor and solve, in panels of four pivots: the panel's 4 x 4
diagonal block is factored in scalars and its rows solved in one pass over the columns (four
separate row scalings and six row updates, each waiting for the last, cost twice as much);
then each trailing row is read and written once per panel, two rows per pass so that they
share the loads of the pivot rows, every update a contiguous run from a multiple of 4 that the
compiler vectorises. It replaces ``dpotrf`` + ``dtrsm`` + ``dsyrk`` in the MOESP kernel
because it is faster there (docs/benchmarks.md). Checked against LAPACK in ``tests/sysid/test_kernels.py``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_FAST = {"reassoc", "contract"}  # vectorise; NaN/Inf semantics are kept


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def _minus_four(target, x, y, z, w, ax, ay, az, aw):
    for j in range(target.shape[0]):
        target[j] = target[j] - ax * x[j] - ay * y[j] - az * z[j] - aw * w[j]


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def _minus_four_twice(t0, t1, x, y, z, w, a0, a1, a2, a3, b0, b1, b2, b3):
    """Two trailing rows updated by the same four pivot rows, whose loads they share."""
    for j in range(t0.shape[0]):
        xj, yj, zj, wj = x[j], y[j], z[j], w[j]
        t0[j] = t0[j] - a0 * xj - a1 * yj - a2 * zj - a3 * wj
        t1[j] = t1[j] - b0 * xj - b1 * yj - b2 * zj - b3 * wj


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def _minus_one(target, x, ax):
    for j in range(target.shape[0]):
        target[j] -= ax * x[j]


@njit(cache=True, nogil=True, inline="always")
def _pivot(a, k):
    """Row ``k`` of the factor from its updated row; False where the pivot is not positive."""
    d = a[k, k]
    if not d > 0.0:  # also NaN
        return False
    r = np.sqrt(d)
    a[k, k] = r
    inv = 1.0 / r
    row = a[k, k + 1:]
    for j in range(row.shape[0]):
        row[j] *= inv
    return True


@njit(cache=True, nogil=True, inline="always")
def _root(d):
    return np.sqrt(d) if d > 0.0 else -1.0  # -1 also for NaN


@njit(cache=True, nogil=True, fastmath=_FAST)
def _diagonal_four(a, k):
    """The 4 x 4 diagonal block of the panel at ``k`` factored in place, in scalars;
    0, or the first pivot that is not positive + 1 (``a`` then unchanged)."""
    r00 = _root(a[k, k])
    if r00 < 0:
        return k + 1
    i0 = 1.0 / r00
    r01, r02, r03 = a[k, k + 1] * i0, a[k, k + 2] * i0, a[k, k + 3] * i0
    r11 = _root(a[k + 1, k + 1] - r01 * r01)
    if r11 < 0:
        return k + 2
    i1 = 1.0 / r11
    r12 = (a[k + 1, k + 2] - r01 * r02) * i1
    r13 = (a[k + 1, k + 3] - r01 * r03) * i1
    r22 = _root(a[k + 2, k + 2] - r02 * r02 - r12 * r12)
    if r22 < 0:
        return k + 3
    i2 = 1.0 / r22
    r23 = (a[k + 2, k + 3] - r02 * r03 - r12 * r13) * i2
    r33 = _root(a[k + 3, k + 3] - r03 * r03 - r13 * r13 - r23 * r23)
    if r33 < 0:
        return k + 4
    a[k, k], a[k, k + 1], a[k, k + 2], a[k, k + 3] = r00, r01, r02, r03
    a[k + 1, k + 1], a[k + 1, k + 2], a[k + 1, k + 3] = r11, r12, r13
    a[k + 2, k + 2], a[k + 2, k + 3] = r22, r23
    a[k + 3, k + 3] = r33
    return 0


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def _solve_four(x, y, z, w, i0, i1, i2, i3, r01, r02, r03, r12, r13, r23):
    """The panel's four rows right of its diagonal block: ``R_panel^-T`` applied, column by
    column, in one pass."""
    for j in range(x.shape[0]):
        v0 = x[j] * i0
        v1 = (y[j] - r01 * v0) * i1
        v2 = (z[j] - r02 * v0 - r12 * v1) * i2
        v3 = (w[j] - r03 * v0 - r13 * v1 - r23 * v2) * i3
        x[j], y[j], z[j], w[j] = v0, v1, v2, v3


@njit(cache=True, nogil=True, fastmath=_FAST)
def cholesky_rows(a, n_rows):
    """Rows ``0 <= k < n_rows`` of the upper factor of symmetric ``a`` (its C upper triangle
    read, overwritten; columns up to ``a.shape[1]``). Returns 0, or ``k + 1`` for the first
    pivot ``k`` that is not positive (as LAPACK's ``info``). The C lower triangle of the
    first ``n_rows`` rows is overwritten with meaningless values."""
    k = 0
    while k + 4 <= n_rows:  # panels of four pivots: each trailing row read and written once
        info = _diagonal_four(a, k)
        if info != 0:
            return info
        lo = k + 4
        _solve_four(a[k, lo:], a[k + 1, lo:], a[k + 2, lo:], a[k + 3, lo:],
                    1.0 / a[k, k], 1.0 / a[k + 1, k + 1], 1.0 / a[k + 2, k + 2], 1.0 / a[k + 3, k + 3],
                    a[k, k + 1], a[k, k + 2], a[k, k + 3], a[k + 1, k + 2], a[k + 1, k + 3], a[k + 2, k + 3])
        x, y, z, w = a[k], a[k + 1], a[k + 2], a[k + 3]
        i = lo
        while i + 2 <= n_rows:
            j = i - i % 4  # from a multiple of 4: whole vectors (what it changes left of the diagonal is unused)
            _minus_four_twice(a[i, j:], a[i + 1, j:], x[j:], y[j:], z[j:], w[j:],
                              x[i], y[i], z[i], w[i], x[i + 1], y[i + 1], z[i + 1], w[i + 1])
            i += 2
        if i < n_rows:
            j = i - i % 4
            _minus_four(a[i, j:], x[j:], y[j:], z[j:], w[j:], x[i], y[i], z[i], w[i])
        k += 4
    while k < n_rows:  # the last one to three
        if not _pivot(a, k):
            return k + 1
        for i in range(k + 1, n_rows):
            _minus_one(a[i, i:], a[k, i:], a[k, i])
        k += 1
    return 0


@njit(cache=True, nogil=True, fastmath=_FAST)
def gram_of_columns(a, rows_from, rows_to, cols_from, out, scratch):
    """``out = X' X`` with ``X = a[rows_from:rows_to, cols_from:]``, both triangles;
    ``scratch`` at least ``(a.shape[1] - cols_from, rows_to - rows_from)``."""
    width, depth = a.shape[1] - cols_from, rows_to - rows_from
    for r in range(depth):
        row = a[rows_from + r, cols_from:]
        for i in range(width):
            scratch[i, r] = row[i]
    for i in range(width):
        xi = scratch[i, :depth]
        for j in range(i, width):
            xj = scratch[j, :depth]
            acc = 0.0
            for r in range(depth):
                acc += xi[r] * xj[r]
            out[i, j] = acc
            out[j, i] = acc
