"""Correlation (Gram) matrix of block Hankel matrices, batched, and its Cholesky factor.

For signals ``w = [u; y]`` shaped (batch, c, n_samples) and ``2s`` block rows, the block Hankel matrix
``H`` (N x 2sc, N = n_samples - 2s + 1) has block column ``j`` equal to ``w[:, j:j+N]^T``.
Its Gram matrix ``G = H^T H`` is made of the lagged products

    T(i, j) = sum_{k=0}^{N-1} w[:, k+i] w[:, k+j]^T,

which are computed from the first block row ``T(0, d)`` (a compiled, register-blocked kernel) and the
recursion ``T(i, j) = T(i-1, j-1) + w[:, N+i-1] w[:, N+j-1]^T - w[:, i-1] w[:, j-1]^T``. This is
the correlation approach of SLICOT's IB01MD with ALG = 'C' (Sima 1996), at a cost of about
``2s c^2 N`` multiply-adds per pulse instead of ``(2sc)^2 N``. The kernels read ``u`` and ``y``
in place (channel ``a < m`` of ``w`` is ``u[a]``, the others ``y[a - m]``): no stacked copy.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._threads import for_runs, runs
from ._prefetch import prefetch_part

__all__ = ["hankel_gram", "first_block_row", "finite_pulses", "upper_cholesky"]

_FAST = {"reassoc", "contract"}


@njit(cache=True, nogil=True, inline="always")
def _channel(u, y, b, a):
    """Channel ``a`` of pulse ``b`` of ``w = [u; y]`` (a view)."""
    m = u.shape[1]
    return u[b, a] if a < m else y[b, a - m]


@njit(cache=True, nogil=True, fastmath=_FAST, boundscheck=False)
def _lagged_block(x0, x1, x2, x3, z0, z1, z2, z3, n):
    """The 4 x 4 sums ``sum_k x_i[k] z_j[k]``: 16 accumulators that the compiler keeps in
    vector registers, 8 loads per 16 multiply-adds (plain dot products are load-bound)."""
    s00 = s01 = s02 = s03 = s10 = s11 = s12 = s13 = 0.0
    s20 = s21 = s22 = s23 = s30 = s31 = s32 = s33 = 0.0
    for k in range(n):
        y0 = z0[k]
        y1 = z1[k]
        y2 = z2[k]
        y3 = z3[k]
        a0 = x0[k]
        a1 = x1[k]
        a2 = x2[k]
        a3 = x3[k]
        s00 += a0 * y0
        s01 += a0 * y1
        s02 += a0 * y2
        s03 += a0 * y3
        s10 += a1 * y0
        s11 += a1 * y1
        s12 += a1 * y2
        s13 += a1 * y3
        s20 += a2 * y0
        s21 += a2 * y1
        s22 += a2 * y2
        s23 += a2 * y3
        s30 += a3 * y0
        s31 += a3 * y1
        s32 += a3 * y2
        s33 += a3 * y3
    return (s00, s01, s02, s03, s10, s11, s12, s13, s20, s21, s22, s23, s30, s31, s32, s33)


def finite_pulses(u, y):
    """Per pulse: are all samples of ``u`` and ``y`` finite?"""
    out = np.ones(u.shape[0], np.bool_)
    _finite_runs(u, y, out, runs(u.shape[0]))
    return out


def _finite_runs(u, y, out, n_runs):
    for_runs(_finite_run, u.shape[0], n_runs, u, y, out)


@njit(cache=True, nogil=True)
def _finite_run(lo, hi, u, y, out):
    for b in range(lo, hi):
        for x in (u[b], y[b]):
            for row in range(x.shape[0]):
                for k in range(x.shape[1]):
                    if not np.isfinite(x[row, k]):
                        out[b] = False


def first_block_row(u, y, n_blocks):
    """``T(0, d)``, shaped (batch, n_blocks, c, c), of C-contiguous float64 ``u``, ``y``."""
    c = u.shape[1] + y.shape[1]
    out = np.empty((u.shape[0], n_blocks, c, c))
    _first_block_rows(u, y, n_blocks, out, runs(u.shape[0]))
    return out


def _first_block_rows(u, y, n_blocks, out, n_runs):
    for_runs(_first_block_row, u.shape[0], n_runs, u, y, int(n_blocks), out, 0)


@njit(cache=True, nogil=True)
def _first_block_row(lo, hi, u, y, n_blocks, out, base):
    """``out[b - base, d, a, e] = sum_{k<N} w[b, a, k] w[b, e, k + d]`` for pulses
    ``lo <= b < hi``, in blocks of 4 channels x 4 lags (the last block of each repeats its last
    channel/lag and discards the copies)."""
    n_samples = u.shape[2]
    c = u.shape[1] + y.shape[1]
    n = n_samples - n_blocks + 1
    n_parts = ((c + 3) // 4) * c * ((n_blocks + 3) // 4)
    for b in range(lo, hi):
        part = 0
        ahead = min(b + 1, u.shape[0] - 1)  # the next pulse, prefetched a part per 4 x 4 block
        u_next = u[ahead].reshape(u.shape[1] * n_samples)
        y_next = y[ahead].reshape(y.shape[1] * n_samples)
        for a0 in range(0, c, 4):
            x0 = _channel(u, y, b, a0)[:n]
            x1 = _channel(u, y, b, min(a0 + 1, c - 1))[:n]
            x2 = _channel(u, y, b, min(a0 + 2, c - 1))[:n]
            x3 = _channel(u, y, b, min(a0 + 3, c - 1))[:n]
            for e in range(c):
                we = _channel(u, y, b, e)
                for d0 in range(0, n_blocks, 4):
                    if ahead > b:
                        prefetch_part(u_next, part, n_parts)
                        prefetch_part(y_next, part, n_parts)
                    part += 1
                    j1, j2, j3 = min(d0 + 1, n_blocks - 1), min(d0 + 2, n_blocks - 1), min(d0 + 3, n_blocks - 1)
                    s = _lagged_block(x0, x1, x2, x3, we[d0:d0 + n], we[j1:j1 + n], we[j2:j2 + n], we[j3:j3 + n], n)
                    for i in range(min(4, c - a0)):
                        for j in range(min(4, n_blocks - d0)):
                            out[b - base, d0 + j, a0 + i, e] = s[4 * i + j]


def hankel_gram(u: np.ndarray, y: np.ndarray, n_blocks: int, order: np.ndarray | None = None,
                first: np.ndarray | None = None) -> np.ndarray:
    """Gram matrix ``H^T H`` of the block Hankel matrix of ``w = [u; y]`` with ``n_blocks`` block columns.

    Parameters
    ----------
    u, y : ndarray, shapes (batch, m, n_samples) and (batch, l, n_samples), float64
    n_blocks : int
        ``2s``.
    order : ndarray of int, optional
        A permutation of the natural indices: row/column ``i`` of the result is natural index
        ``order[i]``.
    first : ndarray, optional
        :func:`first_block_row` of ``u``, ``y``, if the caller has it.

    Returns
    -------
    ndarray, shape (batch, n_blocks * c, n_blocks * c)
        Index ``j*c + ch`` is channel ``ch`` of block column ``j`` (time shift ``j``).
    """
    u = np.ascontiguousarray(u, dtype=float)
    y = np.ascontiguousarray(y, dtype=float)
    batch, n_samples = u.shape[0], u.shape[2]
    c = u.shape[1] + y.shape[1]
    n = n_samples - n_blocks + 1
    first = first_block_row(u, y, n_blocks) if first is None else first
    size = n_blocks * c
    out = np.empty((batch, size, size))
    _fill_gram(first, u, y, n, out)
    if order is not None:
        order = np.asarray(order, dtype=np.int64)
        out = np.ascontiguousarray(out[:, order[:, None], order[None, :]])
    return out


@njit(cache=True, nogil=True)
def _fill_gram(first, u, y, n, out):
    edges = np.zeros((2, out.shape[1]))
    for b in range(first.shape[0]):
        natural_gram_into(first[b], u, y, b, n, edges, out[b])


@njit(cache=True, nogil=True, inline="always", boundscheck=False, fastmath=_FAST)
def _shifted_step(row, previous, tail, head, start, shift, stop, t_row, h_row):
    """``row[k] = previous[k - shift] + t_row tail[k] - h_row head[k]`` for ``start <= k < stop``,
    through views indexed from 0 (a negative index test per element would stop vectorisation)."""
    r = row[start:stop]
    p = previous[start - shift:stop - shift]
    t = tail[start:stop]
    h = head[start:stop]
    for k in range(stop - start):
        r[k] = p[k] + t_row * t[k] - h_row * h[k]


@njit(cache=True, nogil=True, boundscheck=False)
def natural_gram_into(first, u, y, b, n, edges, target):
    """Pulse ``b``'s Gram matrix in the natural order ``j c + ch``, whole, from its first block
    row ``first (n_blocks, c, c)``: block column 0 is ``T(0, i)^T``, every later entry
    the recursion on the entry ``c`` rows and columns before it (scratch ``edges (2, size)``)."""
    n_blocks, c = first.shape[0], first.shape[1]
    size = n_blocks * c
    tail, head = edges[0], edges[1]  # tail[i c + a] = w[a, N + i - 1], head[i c + a] = w[a, i - 1]
    for a in range(c):
        x = _channel(u, y, b, a)
        for i in range(1, n_blocks):
            tail[i * c + a] = x[n + i - 1]
            head[i * c + a] = x[i - 1]
    for a in range(c):
        for d in range(n_blocks):
            for e in range(c):
                target[a, d * c + e] = first[d, a, e]
    for r in range(c, size):
        i, a = r // c, r % c
        row = target[r]
        for e in range(c):
            row[e] = first[i, e, a]
        _shifted_step(row, target[r - c], tail, head, c, c, size, tail[r], head[r])


@njit(cache=True, nogil=True, inline="always")
def _moesp_position(j, ch, m, l, s):
    """Index of channel ``ch`` at shift ``j`` in :func:`moesp_gram_into`'s order."""
    if ch >= m:
        return 2 * m * s + j * l + ch - m   # Yp, Yf: outputs by shift
    if j > s:
        return (j - s - 1) * m + ch         # Uf's later blocks
    if j == s:
        return (s - 1) * m + ch             # u_s, last of Uf
    return m * s + j * m + ch               # Up


@njit(cache=True, nogil=True, boundscheck=False)
def moesp_gram_into(first, u, y, b, n, m, edges, target, full_rows):
    """Pulse ``b``'s Gram matrix in MOESP's order, whole (:func:`natural_gram_into`), for an
    even number ``2s`` of blocks: SLICOT's ``[Uf Up Yp Yf]``, except that ``Uf`` holds its
    blocks as ``s+1, ..., 2s-1, s`` (the current input ``u_s`` last, where the regression for
    the next state sequence needs it; the span of ``Uf``, and so MOESP's projection, is the same).

    Each row follows from the row one block before by the recursion, in five contiguous runs
    of columns (within each run a block's predecessor is a fixed distance away). Rows from
    ``full_rows`` on (``Yf``'s, when only ``A`` and ``C`` are wanted) get their diagonal
    alone, by the same recursion on the diagonal; the rest of those rows is left as it was.
    """
    n_blocks, c = first.shape[0], first.shape[1]
    l = c - m
    s = n_blocks // 2
    size = n_blocks * c
    n_in = n_blocks * m
    half = n_in // 2
    tail, head = edges[0], edges[1]
    for a in range(c):
        x = _channel(u, y, b, a)
        for i in range(1, n_blocks):
            k = _moesp_position(i, a, m, l, s)
            tail[k] = x[n + i - 1]
            head[k] = x[i - 1]
    for a in range(c):
        row = target[_moesp_position(0, a, m, l, s)]
        for d in range(n_blocks):
            for e in range(c):
                row[_moesp_position(d, e, m, l, s)] = first[d, a, e]
    for i in range(1, n_blocks):
        for a in range(c):
            r = _moesp_position(i, a, m, l, s)
            before = _moesp_position(i - 1, a, m, l, s)
            tr, hr = tail[r], head[r]
            if r >= full_rows:
                target[r, r] = target[before, before] + tr * tr - hr * hr
                continue
            row, previous = target[r], target[before]
            for e in range(m):  # block 0: T(i, 0) = T(0, i)'
                row[half + e] = first[i, e, a]
            for e in range(l):
                row[n_in + e] = first[i, m + e, a]
            if s > 1:
                _shifted_step(row, previous, tail, head, 0, -(half - m), m, tr, hr)  # s+1 <- u_s
                _shifted_step(row, previous, tail, head, m, m, half - m, tr, hr)     # Uf
            _shifted_step(row, previous, tail, head, half - m, -half, half, tr, hr)  # u_s <- Up's last
            _shifted_step(row, previous, tail, head, half + m, m, n_in, tr, hr)      # Up
            _shifted_step(row, previous, tail, head, n_in + l, l, size, tr, hr)      # Yp, Yf


def upper_cholesky(gram: np.ndarray, n_required: int | None = None, overwrite: bool = False):
    """Upper-triangular ``R`` with ``R^T R = gram`` per batch entry, and a validity mask.

    The first ``n_required`` columns (the inputs) must be linearly independent: where they
    are not (no excitation, constant signals) the entry gets NaN in ``R`` and False in the
    mask; the rest of the batch is unaffected (no LinAlgError escapes). Later columns may be
    dependent (noise-free outputs are).
    """
    diagonal = np.einsum("bii->bi", gram)
    # a relative jitter far below the data's precision keeps the factorisation defined
    jittered = gram if overwrite else gram.copy()
    np.einsum("bii->bi", jittered)[...] += 1e-13 * diagonal
    ok = np.all(np.isfinite(diagonal), axis=1) & np.all(diagonal > 0, axis=1)
    jittered[~ok] = np.eye(gram.shape[-1])
    try:
        lower = np.linalg.cholesky(jittered)
    except np.linalg.LinAlgError:
        lower = np.full(gram.shape, np.nan)
        for b in range(gram.shape[0]):
            try:
                lower[b] = np.linalg.cholesky(jittered[b])
            except np.linalg.LinAlgError:
                ok[b] = False
    # the pivots measure the rank: a pivot below 1e-6 of its column's scale means the
    # data do not determine the Hankel row space (no excitation, constant signals)
    with np.errstate(invalid="ignore", divide="ignore"):
        relative = np.einsum("bii->bi", lower) / np.sqrt(diagonal)
        ok &= np.all(relative[:, :n_required] > 1e-6, axis=1)
        ok &= np.all(np.isfinite(relative), axis=1)
    upper = np.swapaxes(lower, -1, -2)
    upper[~ok] = np.nan
    return upper, ok
