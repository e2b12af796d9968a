"""Correlation (Gram) matrix of block Hankel matrices, batched, and its Cholesky factor.

For signals ``w`` shaped (batch, c, n_samples) and ``2s`` block rows, the block Hankel matrix
``H`` (N x 2sc, N = n_samples - 2s + 1) has block column ``j`` equal to ``w[:, j:j+N]^T``.
Its Gram matrix ``G = H^T H`` is made of the lagged products

    T(i, j) = sum_{k=0}^{N-1} w[:, k+i] w[:, k+j]^T,

which are computed from the first block row ``T(0, d)`` (a compiled, register-blocked kernel) and the
recursion ``T(i, j) = T(i-1, j-1) + w[:, N+i-1] w[:, N+j-1]^T - w[:, i-1] w[:, j-1]^T``. This is
the correlation approach of SLICOT's IB01MD with ALG = 'C' (Sima 1996), at a cost of about
``2s c^2 N`` multiply-adds per pulse instead of ``(2sc)^2 N``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["hankel_gram", "upper_cholesky"]

_FAST = {"reassoc", "contract"}


@njit(cache=True, fastmath=_FAST, boundscheck=False)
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


@njit(cache=True)
def _first_block_row(w, n_blocks, out):
    """``out[b, d, a, e] = sum_{k<N} w[b, a, k] w[b, e, k + d]`` in blocks of 4 channels x 4 lags
    (the last block of each repeats its last channel/lag and discards the copies)."""
    batch, c, n_samples = w.shape
    n = n_samples - n_blocks + 1
    for b in range(batch):
        for a0 in range(0, c, 4):
            i0, i1, i2, i3 = a0, min(a0 + 1, c - 1), min(a0 + 2, c - 1), min(a0 + 3, c - 1)
            x0, x1, x2, x3 = w[b, i0, :n], w[b, i1, :n], w[b, i2, :n], w[b, i3, :n]
            for e in range(c):
                for d0 in range(0, n_blocks, 4):
                    j1, j2, j3 = min(d0 + 1, n_blocks - 1), min(d0 + 2, n_blocks - 1), min(d0 + 3, n_blocks - 1)
                    s = _lagged_block(x0, x1, x2, x3, w[b, e, d0:d0 + n], w[b, e, j1:j1 + n],
                                      w[b, e, j2:j2 + n], w[b, e, j3:j3 + n], n)
                    for i in range(min(4, c - a0)):
                        for j in range(min(4, n_blocks - d0)):
                            out[b, d0 + j, a0 + i, e] = s[4 * i + j]


def hankel_gram(w: np.ndarray, n_blocks: int, order: np.ndarray | None = None) -> np.ndarray:
    """Gram matrix ``H^T H`` of the block Hankel matrix of ``w`` with ``n_blocks`` block columns.

    Parameters
    ----------
    w : ndarray, shape (batch, c, n_samples), float64
    n_blocks : int
        ``2s``.

    order : ndarray of int, optional
        A permutation of the natural indices: row/column ``i`` of the result is natural index
        ``order[i]`` (written directly, without a permuted copy).

    Returns
    -------
    ndarray, shape (batch, n_blocks * c, n_blocks * c)
        Index ``j*c + ch`` is channel ``ch`` of block column ``j`` (time shift ``j``).
    """
    w = np.ascontiguousarray(w, dtype=float)
    batch, c, n_samples = w.shape
    n = n_samples - n_blocks + 1
    first = np.empty((batch, n_blocks, c, c))
    _first_block_row(w, n_blocks, first)
    size = n_blocks * c
    order = np.arange(size) if order is None else np.asarray(order, dtype=np.int64)
    out = np.empty((batch, size, size))
    _fill_gram(first, w, n, order, out)
    return out


@njit(cache=True, boundscheck=False)
def _fill_gram(first, w, n, order, out):
    """Block (i, j) of the Gram matrix from T(0, j - i) and the edge corrections (natural
    order, both triangles), then gathered row by row into ``out[b, r, :] = G[order[r], order]``."""
    batch, n_blocks, c, _ = first.shape
    size = n_blocks * c
    natural = np.empty((size, size))
    tail = np.zeros(size)  # tail[i c + a] = w[a, N + i - 1], head[i c + a] = w[a, i - 1] (i >= 1)
    head = np.zeros(size)
    for b in range(batch):
        for i in range(1, n_blocks):
            for a in range(c):
                tail[i * c + a] = w[b, a, n + i - 1]
                head[i * c + a] = w[b, a, i - 1]
        for d in range(n_blocks):
            for a in range(c):
                for e in range(c):
                    natural[a, d * c + e] = first[b, d, a, e]
        for row in range(c, size):
            t_row, h_row = tail[row], head[row]
            previous = natural[row - c]
            current = natural[row]
            for col in range((row // c) * c, size):
                current[col] = previous[col - c] + t_row * tail[col] - h_row * head[col]
        for i in range(size):
            for j in range((i // c) * c, size):
                natural[j, i] = natural[i, j]
        for r in range(size):
            source = natural[order[r]]
            target = out[b, r]
            for k in range(size):
                target[k] = source[order[k]]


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
