"""Correlation (Gram) matrix of block Hankel matrices, batched, and its Cholesky factor.

For signals ``w`` shaped (batch, c, n_samples) and ``2s`` block rows, the block Hankel matrix
``H`` (N x 2sc, N = n_samples - 2s + 1) has block column ``j`` equal to ``w[:, j:j+N]^T``.
Its Gram matrix ``G = H^T H`` is made of the lagged products

    T(i, j) = sum_{k=0}^{N-1} w[:, k+i] w[:, k+j]^T,

which are computed from the first block row ``T(0, d)`` (one BLAS product per pulse) and the
recursion ``T(i, j) = T(i-1, j-1) + w[:, N+i-1] w[:, N+j-1]^T - w[:, i-1] w[:, j-1]^T``. This is
the correlation approach of SLICOT's IB01MD with ALG = 'C' (Sima 1996), at a cost of about
``2s c^2 N`` multiply-adds per pulse instead of ``(2sc)^2 N``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["hankel_gram", "upper_cholesky"]

_CACHE_GROUP = 16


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
    batch, c, n_samples = w.shape
    n = n_samples - n_blocks + 1
    # first block row T(0, d), (batch, n_blocks, c, c): one small product per lag, taken over
    # groups of pulses small enough to stay in cache (measured 1.6x faster than all at once)
    first = np.empty((batch, n_blocks, c, c))
    for start in range(0, batch, _CACHE_GROUP):
        group = w[start:start + _CACHE_GROUP]
        head = group[:, :, :n]
        for d in range(n_blocks):
            np.matmul(head, group[:, :, d:d + n].transpose(0, 2, 1), out=first[start:start + _CACHE_GROUP, d])
    size = n_blocks * c
    position = np.arange(size) if order is None else np.argsort(np.asarray(order))
    out = np.empty((batch, size, size))
    _fill_gram(first, w, n, position.astype(np.int64), out)
    return out


@njit(cache=True)
def _fill_gram(first, w, n, position, out):
    """Block (i, j) of the Gram matrix from T(0, j - i) and the edge corrections, written at
    the permuted positions ``position[natural index]``."""
    batch, n_blocks, c, _ = first.shape
    size = n_blocks * c
    natural = np.empty((size, size))
    for b in range(batch):
        for d in range(n_blocks):
            for a in range(c):
                for e in range(c):
                    natural[a, d * c + e] = first[b, d, a, e]
        for i in range(1, n_blocks):
            for j in range(i, n_blocks):
                for a in range(c):
                    x_tail = w[b, a, n + i - 1]
                    x_head = w[b, a, i - 1]
                    for e in range(c):
                        natural[i * c + a, j * c + e] = (natural[(i - 1) * c + a, (j - 1) * c + e]
                                                         + x_tail * w[b, e, n + j - 1] - x_head * w[b, e, j - 1])
        for i in range(size):
            pi = position[i]
            for j in range(i, size):
                value = natural[i, j]
                pj = position[j]
                out[b, pi, pj] = value
                out[b, pj, pi] = value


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
