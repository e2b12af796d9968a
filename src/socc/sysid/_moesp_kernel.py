"""Compiled MOESP from the Gram matrix to ``A``, ``C`` and the singular values, per pulse.

The steps of :func:`socc.sysid.moesp` after the Gram matrix, in one loop over the batch:
the rows of the upper Cholesky factor that belong to ``[Uf Up Yp]``, their ``Yf`` columns
included (:mod:`._cholesky`, one pass in place of LAPACK ``dpotrf`` + ``dtrsm``),
``P = blk' blk`` of the block ``R[Up Yp, Yf]`` (whose singular values SLICOT IB01AD reports),
all eigenvalues of ``P`` (:func:`._dense.symmetric_eigenvalues_into`) and its ``n`` dominant
eigenvectors (the extended observability matrix): by subspace iteration
(:func:`._dense.dominant_subspace`) where the gap ``lambda_(n+1) / lambda_n`` lets it reach its
rounding floor within 40 steps, else by LAPACK's SVD of the block itself (numba's
``np.linalg.svd``); ``A`` from the shift equation, and on request ``B``, ``D`` and the noise
covariances (:mod:`._moesp_inputs`). Each pulse gets an error bound, ``eps trace(G)`` (plus the
iteration's residual, plus a regularisation where the plain Cholesky factorisation failed)
over the eigen-gap of ``P``; above ``tolerance`` the pulse is not valid. Pulses that fail a
check get ``valid = False`` and NaN; nothing raises.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._dense import dominant_subspace, small_matmul, solve_small, symmetric_eigenvalues_into
from .._threads import run_bounds
from ._cholesky import cholesky_rows, gram_of_columns
from ._gram import _first_block_row, moesp_gram_into
from ._moesp_inputs import inputs_and_noise

_EPS = 2.220446049250313e-16


@njit(cache=True, nogil=True, parallel=True)
def moesp_observability(products_ok, u, y, n_columns, m, l, s, n, dpotrf, dtrsm, dsyrk,
                        gamma, A, C, sv, valid, bound, tolerance, all_values, inputs, B, D, sigma, n_runs):
    """Fill ``gamma (b, ls, n)``, ``A (b, n, n)``, ``C (b, l, n)``, ``sv (b, ls)``, ``valid (b,)``
    (pre-filled NaN / False). Without ``all_values`` only the ``n`` leading singular values
    are computed (the Ritz values of the subspace iteration), the rest stay NaN. With
    ``inputs``, also ``B (b, n, m)``, ``D (b, l, m)`` and the noise covariance
    ``sigma (b, n + l, n + l)`` from the same factor (:mod:`._moesp_inputs`).

    Each pulse's lagged products (the Gram matrix's first block row) are computed in a scratch
    array, ``products_ok (b,)`` says whether they are finite, and the Gram matrix is built from
    them in SLICOT's order
    ``[Uf Up Yp Yf]`` (with ``Uf``'s first block last, :func:`._gram.moesp_gram_into`) while
    the pulse's samples are still in cache. A pulse with a non-finite sample, or products
    that overflow, has a non-finite Gram diagonal and is skipped before any factorisation.
    Pulses are shared among numba's threads in ``n_runs`` contiguous runs (:mod:`socc._threads`).
    """
    batch = u.shape[0]
    if n_runs == 1:  # no thread launch
        _observability_run(0, batch, products_ok, u, y, n_columns, m, l, s, n, dpotrf, dtrsm, dsyrk,
                           gamma, A, C, sv, valid, bound, tolerance, all_values, inputs, B, D, sigma)
        return
    for r in prange(n_runs):
        lo, hi = run_bounds(r, n_runs, batch)
        _observability_run(lo, hi, products_ok, u, y, n_columns, m, l, s, n, dpotrf, dtrsm, dsyrk,
                           gamma, A, C, sv, valid, bound, tolerance, all_values, inputs, B, D, sigma)


@njit(cache=True, nogil=True)
def _observability_run(lo, hi, products_ok, u, y, n_columns, m, l, s, n, dpotrf, dtrsm, dsyrk,
                       gamma, A, C, sv, valid, bound, tolerance, all_values, inputs, B, D, sigma):
    """Pulses ``lo <= b < hi`` of :func:`moesp_observability`, one set of scratch arrays."""
    c = m + l
    size = 2 * s * c
    first = np.empty((1, 2 * s, c, c))
    ms, ls = m * s, l * s
    n_factor = 2 * ms + ls
    work = np.empty((size, size))
    u_rows = np.empty((m, size))  # the Gram rows of u_s, for B and D
    edges = np.zeros((2, size))
    diagonal = np.empty(size)
    p = np.empty((ls, ls))
    gram_up = np.empty((n, n))
    cross = np.empty((n, n))
    scratch = np.empty((ls, ms + ls))
    eig, eig_work, eig_scratch = np.empty(ls), np.empty((ls, ls)), np.empty((2, ls))
    for b in range(lo, hi):
        _first_block_row(b, b + 1, u, y, 2 * s, first, b)
        ok = True  # the zero-lag products read the first N samples, the largest lag's the last
        for a in range(c):
            if not (np.isfinite(first[0, 0, a, a]) and np.isfinite(first[0, 2 * s - 1, a, a])):
                ok = False
        products_ok[b] = ok
        moesp_gram_into(first[0], u, y, b, n_columns, m, edges, work, size if inputs else n_factor)
        ok = True
        for i in range(size):
            diagonal[i] = work[i, i]
            if not (diagonal[i] > 0.0 and np.isfinite(diagonal[i])):
                ok = False
        if not ok:
            continue
        if inputs:
            u_rows[:, :] = work[ms - m:ms]
        jitter = 0.0
        if cholesky_rows(work, n_factor) != 0:
            # rank-deficient to rounding (noise-free data): factor again with a relative jitter
            # far below the data's precision, which the error bound then counts
            moesp_gram_into(first[0], u, y, b, n_columns, m, edges, work, size if inputs else n_factor)
            jitter = 1e-13
            for i in range(size):
                work[i, i] += jitter * diagonal[i]
            if cholesky_rows(work, n_factor) != 0:
                continue
        # the input pivots measure the excitation: below 1e-6 of the column scale the data
        # do not determine the row space (no RF, constant signals)
        for i in range(2 * ms):
            if not work[i, i] > 1e-6 * np.sqrt(diagonal[i]):
                ok = False
        if not ok:
            continue
        gram_of_columns(work, ms, n_factor, n_factor, p, scratch)  # P = blk' blk
        scale = 0.0
        for i in range(n_factor, size):
            scale += diagonal[i]
        trace_g = scale  # rounding of the Gram matrix is relative to its trace (error bound)
        for i in range(n_factor):
            trace_g += diagonal[i]
        trace_p = 0.0
        for i in range(ls):
            trace_p += p[i, i]
        if not (trace_p > 1e-20 * scale and np.isfinite(trace_p)):
            continue  # outputs that carry no response
        # the n dominant eigenvectors of P: subspace iteration where the gap lets it reach its
        # rounding floor in a few steps, else LAPACK's SVD of the block itself
        direct = False
        lam_next = np.nan
        if all_values:
            if not symmetric_eigenvalues_into(p, eig_work, eig_scratch, eig):
                direct = True
            else:
                lam_next = max(eig[n], 0.0) if n < ls else 0.0
                # (lambda_(n+1)/lambda_n)^k must reach 1e-13 within the iteration budget
                direct = not lam_next <= 0.45 * eig[n - 1]
        residual = 0.0
        if not direct:
            q, leading, converged, residual = dominant_subspace(p, n, 40)
            if not all_values:  # the trace bounds lambda_(n+1) from above (all eigenvalues >= 0)
                lam_next = trace_p
                for i in range(n):
                    lam_next -= leading[i]
                lam_next = max(lam_next, 0.0)
            lam_n = leading[n - 1]
            direct = not (converged and lam_n > lam_next)
            if not direct and ((_EPS + jitter) * trace_g + residual) > tolerance * (lam_n - lam_next) and not all_values:
                direct = True  # the trace's bound may be loose: decide on the exact gap
        if direct:
            blk = work[ms:n_factor, n_factor:].copy()
            _, values, vt = np.linalg.svd(blk, full_matrices=False)
            if not np.all(np.isfinite(values)):
                continue
            q = np.ascontiguousarray(vt[:n].T)
            for i in range(ls):
                eig[i] = values[i] * values[i] if i < values.shape[0] else 0.0
            lam_next = eig[n] if n < values.shape[0] else 0.0
            leading = eig[:n].copy()
            residual = 0.0
            if all_values:
                for i in range(ls):
                    sv[b, i] = values[i] if i < values.shape[0] else 0.0
        lam_n = leading[n - 1]
        if not leading[0] > 1e-20 * scale:
            continue
        # first-order bound of the relative error of the subspace, hence of the eigenvalues of
        # A: the Gram matrix's rounding (eps trace G, the formulation's own, SLICOT's ALG = 'C'
        # alike) and the iteration's residual, over the eigen-gap of P
        gap = lam_n - lam_next
        bound[b] = ((_EPS + jitter) * trace_g + residual) / gap if gap > 0 else np.inf
        if not direct or not all_values:
            if all_values:
                for i in range(ls):
                    sv[b, i] = np.sqrt(max(eig[i], 0.0))
            else:
                for i in range(n):
                    sv[b, i] = np.sqrt(max(leading[i], 0.0))
        if not bound[b] <= tolerance:
            continue  # the data do not determine the order-n subspace to the tolerance
        # shift equation Gamma_up A = Gamma_down by normal equations
        up = q[:ls - l]
        small_matmul(up.T, up, gram_up)
        small_matmul(up.T, q[l:], cross)
        a = solve_small(gram_up, cross)
        if not np.all(np.isfinite(a)):
            sv[b, :] = np.nan
            continue
        gamma[b] = q
        A[b] = a
        C[b] = q[:l]
        valid[b] = True
        if inputs:
            inputs_and_noise(work, u_rows, q, a, C[b], m, l, s, n, n_columns, dsyrk, dpotrf, dtrsm, B[b], D[b], sigma[b])
