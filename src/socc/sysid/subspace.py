"""Batched subspace identification: PO-MOESP and N4SID with noise covariances and K.

Notation (Verhaegen 1994; Van Overschee & De Moor 1996; SLICOT IB01AD/BD): ``s`` block rows,
``m`` inputs, ``l`` outputs, ``N = n_samples - 2s + 1`` columns. The block Hankel matrix
holds past inputs ``Up``, future inputs ``Uf``, past and future outputs ``Yp``, ``Yf``. With the
upper-triangular factor ``R`` of ``H = [Uf Up Yp Yf]`` (``R'R = H'H``, from the Gram matrix
by Cholesky as SLICOT's ALG = 'C'):

* **MOESP** (PO-MOESP): the SVD of ``[R_24; R_34]`` (the part of ``Yf`` in the past data
  orthogonal to ``Uf``) gives the order and the extended observability matrix ``Gamma``;
  ``C`` is its first block row and ``A`` solves ``Gamma_up A = Gamma_down`` by least squares.
  This is SLICOT IB01AD/IB01BD's computation (METH = 'M', ALG = 'C'); the two agree to the
  rounding they share, which :attr:`StateSpaceModel.error_bound` bounds.
* **N4SID**: the SVD of the oblique projection ``O = Yf /_Uf Wp`` gives ``Gamma = U_n S_n^(1/2)``
  (the unweighted N4SID, ``W1 = W2 = I``; SLICOT's IB01ND weights it with the projection
  orthogonal to ``Uf``, so the two give different, equally consistent, estimates).

``B``, ``D`` and the noise covariances then come from the state sequences
``X_i = Gamma^+ O_i`` and ``X_(i+1) = Gamma_up^+ O_(i+1)`` (Van Overschee & De Moor 1996,
alg. 2), evaluated without forming them (MOESP: from the kernel's Cholesky factor,
:mod:`._moesp_inputs`; N4SID: through the Gram matrix, here): with ``A``, ``C`` fixed,
``B`` and ``D`` solve ``[X_(i+1) - A X_i; Y_i - C X_i] = [B; D] U_i`` by least squares and the
residuals give ``Q``, ``S``, ``Ry``; ``K`` follows from the filter Riccati equation.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..errors import IdentificationError
from .._threads import runs
from ._gram import finite_pulses, first_block_row, hankel_gram, upper_cholesky
from ._lapack import LAPACK
from ._moesp_kernel import moesp_observability
from .model import StateSpaceModel
from .riccati import kalman_gain

__all__ = ["moesp", "n4sid", "minimum_samples"]


def minimum_samples(block_rows: int, n_inputs: int, n_outputs: int) -> int:
    """Fewest samples for ``block_rows``: ``2 (m + l + 1) s - 1`` (as SLICOT IB01AD)."""
    return 2 * (n_inputs + n_outputs + 1) * block_rows - 1


def _tolerance(value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise IdentificationError(f"tolerance must be a number, got {value!r}") from None
    if not 0 < value < 1:
        raise IdentificationError(f"tolerance must be in (0, 1), got {value!r}")
    return value


def _prepare(u, y, order, block_rows):
    u = np.asarray(u)
    y = np.asarray(y)
    for name, value in (("u", u), ("y", y)):
        if value.dtype.kind not in "biuf":
            raise IdentificationError(f"{name} must be real numbers, got dtype {value.dtype}"
                                      + (" (pass real and imaginary parts as two channels)" if value.dtype.kind == "c" else ""))
    if u.ndim == 1:
        u = u[np.newaxis]
    if y.ndim == 1:
        y = y[np.newaxis]
    if u.shape[:-2] != y.shape[:-2] or u.shape[-1] != y.shape[-1]:
        raise IdentificationError(
            f"u shaped {u.shape} and y shaped {y.shape} do not match: expected (..., n_inputs, n_samples) "
            "and (..., n_outputs, n_samples) with the same leading axes and n_samples")
    if not isinstance(order, (int, np.integer)) or order < 1:
        raise IdentificationError(f"order must be a positive integer, got {order!r}")
    if not isinstance(block_rows, (int, np.integer)) or block_rows <= order:
        raise IdentificationError(f"block_rows must be an integer larger than order ({order}), got {block_rows!r}")
    m, l, n_samples = u.shape[-2], y.shape[-2], u.shape[-1]
    if l * block_rows < order:
        raise IdentificationError(f"order {order} exceeds n_outputs * block_rows = {l * block_rows}")
    needed = minimum_samples(block_rows, m, l)
    if n_samples < needed:
        raise IdentificationError(
            f"{n_samples} samples are too few for {block_rows} block rows with {m} inputs and {l} outputs "
            f"(need at least {needed})")
    batch_shape = u.shape[:-2]
    u = np.ascontiguousarray(u.reshape((-1, m, n_samples)), dtype=float)
    y = np.ascontiguousarray(y.reshape((-1, l, n_samples)), dtype=float)
    return u, y, batch_shape


class _Layout:
    """Index sets of the natural Gram order ``j * c + channel`` (j = time shift); shared by
    every call with the same sizes (:func:`_layout`), so read-only."""

    def __init__(self, s, m, l):
        c = m + l
        idx = lambda blocks, channels: np.array([j * c + ch for j in blocks for ch in channels], dtype=np.int64)
        inputs, outputs = range(m), range(m, c)
        self.up, self.uf = idx(range(s), inputs), idx(range(s, 2 * s), inputs)
        self.yp, self.yf = idx(range(s), outputs), idx(range(s, 2 * s), outputs)
        self.wp = np.concatenate([self.up, self.yp])
        self.permuted = np.concatenate([self.uf, self.up, self.yp, self.yf])  # SLICOT's order
        # shifted partition for X_(i+1): one more past block
        self.wp_next = np.concatenate([idx(range(s + 1), inputs), idx(range(s + 1), outputs)])
        self.uf_next, self.yf_next = idx(range(s + 1, 2 * s), inputs), idx(range(s + 1, 2 * s), outputs)
        self.u_now, self.y_now = idx([s], inputs), idx([s], outputs)
        self.size = 2 * s * c


@lru_cache(maxsize=64)
def _layout(s, m, l):
    layout = _Layout(s, m, l)
    for value in vars(layout).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return layout


def _t(x):
    return np.swapaxes(x, -1, -2)


def _sub(g, rows, cols):
    return g[:, rows[:, None], cols[None, :]]


def _solve(lhs, rhs):
    """Batched ``lhs x = rhs`` that never raises: per-entry least squares where singular."""
    with np.errstate(all="ignore"):
        try:
            return np.linalg.solve(lhs, rhs)
        except np.linalg.LinAlgError:
            out = np.full(lhs.shape[:-1] + rhs.shape[-1:], np.nan)
            for b in range(lhs.shape[0]):
                if np.all(np.isfinite(lhs[b])) and np.all(np.isfinite(rhs[b])):
                    out[b] = np.linalg.lstsq(lhs[b], rhs[b], rcond=1e-12)[0]
            return out


def _regression(gram, target, regressors):
    """Coefficients ``Theta`` of ``target ~ Theta regressors`` from the Gram matrix (batched).

    A relative ridge of 1e-12 keeps the normal equations defined when the regressors are
    exactly dependent (noise-free data, where the past outputs span only n directions).
    """
    lhs = _sub(gram, regressors, regressors).copy()
    np.einsum("bii->bi", lhs)[...] *= 1.0 + 1e-12
    return _t(_solve(lhs, _sub(gram, regressors, target)))


def _observability_to_ac(gamma, l):
    up, down = gamma[:, :-l], gamma[:, l:]
    A = _solve(_t(up) @ up, _t(up) @ down)
    return A, gamma[:, :l].copy()


def _input_and_noise(gram, layout, gamma, A, C, m, l, n_columns, covariances):
    """B, D and the noise covariances through the state sequences (see module notes)."""
    batch, n = A.shape[0], A.shape[-1]
    size = layout.size
    theta = _regression(gram, layout.yf, np.concatenate([layout.uf, layout.wp]))
    theta_w = theta[:, :, layout.uf.size:]
    with np.errstate(all="ignore"):
        gamma_pinv = np.linalg.pinv(gamma)
        gamma_up_pinv = np.linalg.pinv(gamma[:, :-l])
    M1 = np.zeros((batch, n, size))
    M1[:, :, layout.wp] = gamma_pinv @ theta_w
    theta_next = _regression(gram, layout.yf_next, np.concatenate([layout.uf_next, layout.wp_next]))
    M2 = np.zeros((batch, n, size))
    M2[:, :, layout.wp_next] = gamma_up_pinv @ theta_next[:, :, layout.uf_next.size:]
    Eu = np.zeros((m, size))
    Eu[np.arange(m), layout.u_now] = 1.0
    Ey = np.zeros((l, size))
    Ey[np.arange(l), layout.y_now] = 1.0
    state_part = M2 - A @ M1          # X_(i+1) - A X_i
    output_part = Ey - C @ M1         # Y_i - C X_i
    with np.errstate(all="ignore"):
        gu = gram @ Eu.T               # (batch, size, m)
        uu = Eu @ gu                   # (batch, m, m)
        uu_inv = np.linalg.pinv(uu)
        B = state_part @ gu @ uu_inv
        D = output_part @ gu @ uu_inv
        if not covariances:
            return B, D, None
        F = np.concatenate([state_part - B @ Eu, output_part - D @ Eu], axis=1)
        sigma = F @ gram @ _t(F) / n_columns
    sigma = 0.5 * (sigma + _t(sigma))
    return B, D, (sigma[:, :n, :n], sigma[:, n:, n:], sigma[:, :n, n:])


_CHUNK = 64  # pulses per internal step: temporaries stay small (page faults cost more than the work)


def _identify(u, y, order, block_rows, sample_time, covariances, method, input_matrices=True,
              all_singular_values=True, tolerance=1e-6):
    u, y, batch_shape = _prepare(u, y, order, block_rows)
    tolerance = _tolerance(tolerance)
    if u.shape[0] > _CHUNK:
        parts = [_identify_batch(u[s:s + _CHUNK], y[s:s + _CHUNK], order, block_rows, covariances, method,
                                 input_matrices, all_singular_values, tolerance)
                 for s in range(0, u.shape[0], _CHUNK)]
        results = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    else:
        results = _identify_batch(u, y, order, block_rows, covariances, method, input_matrices,
                                  all_singular_values, tolerance)
    valid = results.pop("valid")
    finite = results.pop("finite")
    overflow = results.pop("overflow")
    for key, value in results.items():
        results[key] = value.reshape(batch_shape + value.shape[1:])
    valid = valid.reshape(batch_shape)
    if batch_shape == () and not valid:
        bound = float(results["error_bound"])
        sv = results["singular_values"]
        if not finite[0]:
            reason = "non-finite samples"
        elif overflow[0]:
            reason = "samples so large that their products overflow"
        elif np.isfinite(bound) and bound > tolerance or np.isinf(bound):
            reason = (f"the order-{order} subspace is not determined to the tolerance {tolerance:g}: singular values "
                      f"{sv[order - 1]:.6g} and {sv[order]:.6g} are too close for the rounding of the data (error "
                      f"bound {bound:.3g}); choose another order or raise tolerance")
        else:
            reason = "rank-deficient data (no excitation?)"
        raise IdentificationError(f"cannot identify a model from these data: {reason}")
    return StateSpaceModel(**results, sample_time=float(sample_time), valid=valid)


def _moesp_observability(u, y, layout, s, m, l, n, tolerance, all_singular_values=True, inputs=False):
    """Compiled MOESP (:mod:`._moesp_kernel`): per pulse whether its lagged products are
    finite, gamma, A, C, the singular values, the error bound, and with ``inputs`` B, D and the
    noise covariance."""
    batch, ls = u.shape[0], l * s
    columns = u.shape[-1] - 2 * s + 1
    products_ok = np.zeros(batch, bool)
    nan = lambda *shape: np.full((batch,) + shape, np.nan)
    gamma, A, C, singular_values = nan(ls, n), nan(n, n), nan(l, n), nan(ls)
    B, D, sigma = nan(n, m), nan(l, m), nan(n + l, n + l) if inputs else nan(0, 0)  # filled with inputs
    valid = np.zeros(batch, bool)
    bound = np.full(batch, np.nan)
    moesp_observability(products_ok, u, y, columns, m, l, s, n,
                        LAPACK.dpotrf, LAPACK.dtrsm, LAPACK.dsyrk,
                        gamma, A, C, singular_values, valid, bound, float(tolerance), all_singular_values, inputs,
                        B, D, sigma, runs(batch))
    return products_ok, gamma, A, C, singular_values, valid, bound, B, D, sigma


def _n4sid_observability(u, y, first, layout, s, m, l, n, tolerance):
    """N4SID: the oblique projection's SVD through the Gram matrix (numpy, batched)."""
    ls, ms = l * s, m * s
    gram = hankel_gram(u, y, 2 * s, first=first)
    permuted = gram[:, layout.permuted[:, None], layout.permuted[None, :]]
    output_scale = np.sqrt(np.abs(np.einsum("bii->b", _sub(gram, layout.yf, layout.yf))))
    _, valid = upper_cholesky(permuted, 2 * ms, overwrite=True)
    theta = _regression(gram, layout.yf, np.concatenate([layout.uf, layout.wp]))
    theta_w = theta[:, :, layout.uf.size:]
    product = theta_w @ _sub(gram, layout.wp, layout.wp) @ _t(theta_w)
    product = np.where(valid[:, None, None], product, np.eye(ls))
    eigval, eigvec = np.linalg.eigh(0.5 * (product + _t(product)))
    singular_values = np.sqrt(np.maximum(eigval[:, ::-1], 0.0))
    valid &= singular_values[:, 0] > 1e-10 * output_scale  # outputs that carry no response
    bound = _error_bound(gram, eigval[:, ::-1], n)
    valid &= bound <= tolerance
    gamma = eigvec[:, :, ::-1][:, :, :n] * np.sqrt(singular_values[:, None, :n])
    A, C = _observability_to_ac(gamma, l)
    return gamma, A, C, singular_values, valid, bound, gram


def _error_bound(gram, values, n):
    """First-order bound of the relative error of the order-``n`` subspace (and so of the
    eigenvalues of A) that the Gram matrix's rounding allows: ``eps trace(G) / (lambda_n -
    lambda_(n+1))`` with ``lambda`` the eigenvalues (descending) of the matrix whose dominant
    eigenvectors give the observability matrix. Infinite where the two are not separated."""
    trace = np.einsum("bii->b", gram)
    after = values[:, n] if values.shape[1] > n else np.zeros(values.shape[0])
    gap = values[:, n - 1] - np.maximum(after, 0.0)
    with np.errstate(all="ignore"):
        return np.where(gap > 0, np.finfo(float).eps * trace / gap, np.inf)


def _identify_batch(u, y, order, block_rows, covariances, method, input_matrices, all_singular_values=True,
                    tolerance=1e-6):
    batch, m, n_samples = u.shape
    l, s, n = y.shape[1], int(block_rows), int(order)
    layout = _layout(s, m, l)
    n_columns = n_samples - 2 * s + 1
    # a NaN or Inf sample makes the sums of its channel's products NaN or Inf: the zero-lag ones
    # read the first n - 2s + 1 samples, the largest lag's the last, together all of them
    if method == "moesp":
        products_ok, gamma, A, C, singular_values, valid, bound, B, D, sigma = _moesp_observability(
            u, y, layout, s, m, l, n, tolerance, all_singular_values, input_matrices)
    else:
        first = first_block_row(u, y, 2 * s)
        products_ok = (np.isfinite(np.einsum("bii->bi", first[:, 0])).all(axis=1)
                       & np.isfinite(np.einsum("bii->bi", first[:, -1])).all(axis=1))
    finite = products_ok.copy()
    if not products_ok.all():
        finite[~products_ok] = finite_pulses(u[~products_ok], y[~products_ok])  # else: overflow
    nan = lambda *shape: np.full((batch,) + shape, np.nan)
    noise = None
    if method == "moesp":  # the kernel skipped pulses with non-finite products
        valid &= products_ok
        if input_matrices and covariances:
            sigma = 0.5 * (sigma + _t(sigma))
            noise = (sigma[:, :n, :n], sigma[:, n:, n:], sigma[:, :n, n:])
    else:
        if not products_ok.all():  # zeros in place of such pulses: no NaN reaches LAPACK (masked below)
            u, y = np.where(products_ok[:, None, None], u, 0.0), np.where(products_ok[:, None, None], y, 0.0)
            first = np.where(products_ok[:, None, None, None], first, 0.0)
        gamma, A, C, singular_values, valid, bound, gram = _n4sid_observability(u, y, first, layout, s, m, l, n,
                                                                                tolerance)
        valid &= products_ok
        if input_matrices:
            B, D, noise = _input_and_noise(gram, layout, gamma, A, C, m, l, n_columns, covariances)
        else:
            B, D = nan(n, m), nan(l, m)
    if noise is None:
        Q, Ry, S, K, innovation = nan(n, n), nan(l, l), nan(n, l), nan(n, l), nan(l, l)
    else:
        Q, Ry, S = noise
        K, _, innovation = kalman_gain(A, C, Q, Ry, S)
    valid &= np.all(np.isfinite(A), axis=(1, 2))
    if input_matrices:
        valid &= np.all(np.isfinite(B), axis=(1, 2))
    results = dict(A=A, B=B, C=C, D=D, K=K, state_covariance=Q, output_covariance=Ry, cross_covariance=S,
                   innovation_covariance=innovation, singular_values=singular_values)
    if not valid.all():  # the singular values stay: they say why an order is not determined
        for name, value in results.items():
            if name != "singular_values":
                value[~valid] = np.nan
    results["valid"] = valid
    results["error_bound"] = np.where(products_ok, bound, np.nan)
    results["finite"] = finite
    results["overflow"] = finite & ~products_ok
    return results


def moesp(u, y, *, order, block_rows, sample_time=1.0, input_matrices=True, covariances=True,
          all_singular_values=True, tolerance=1e-6) -> StateSpaceModel:
    """PO-MOESP subspace identification, batched over leading axes.

    Parameters
    ----------
    u : array_like, shape (..., n_inputs, n_samples)
        Real input signals.
    y : array_like, shape (..., n_outputs, n_samples)
        Real output signals.
    order : int
        Model order n (``0 < n < block_rows``).
    block_rows : int
        Number of block rows s of the Hankel matrices.
    sample_time : float
        Ts, s; used for continuous-time eigenvalues.
    input_matrices : bool
        Estimate B and D (default True); without them only A, C and the singular values
        (all the eigenvalue residuals need) are computed.
    covariances : bool
        Estimate Q, Ry, S and the Kalman gain K (default True; needs input_matrices).
    all_singular_values : bool
        All ``l * block_rows`` singular values (default True, for choosing the order); False
        computes only the ``order`` leading ones (the rest NaN), which a per-pulse monitor of
        the eigenvalues does not need.
    tolerance : float
        Largest accepted :attr:`StateSpaceModel.error_bound` (default 1e-6): a data set whose
        order-``order`` subspace the rounding of its Gram matrix leaves less certain than this
        is flagged invalid, not returned as a guess.

    Returns
    -------
    StateSpaceModel
        With the batch's leading shape. Entries whose data are non-finite or rank-deficient,
        or whose error bound exceeds ``tolerance``, are NaN with ``valid`` False (their
        singular values and error bound are kept: they tell why); for a single (unbatched)
        data set this raises IdentificationError instead, naming the reason.

    Notes
    -----
    The ``order`` dominant right singular vectors of the PO-MOESP block ``R[Up Yp, Yf]`` of
    the Cholesky factor are the dominant eigenvectors of ``P = blk' blk``. They come from
    subspace iteration on ``P`` where the eigen-gap lets it reach its rounding floor in a few
    steps (the cavity case), and from LAPACK's SVD of the block itself otherwise (near-equal
    singular values); the iteration's residual enters the error bound, so no unconverged
    vector is ever used. The eigenvalues of ``A`` equal SLICOT's (IB01AD/IB01BD, METH = 'M',
    ALG = 'C') to about the error bound, which is the rounding both share
    (``tests/sysid/test_subspace_slicot.py``, docs/benchmarks.md).

    References
    ----------
    M. Verhaegen, "Identification of the deterministic part of MIMO state space models given
    in innovations form from input-output data", Automatica 30 (1994) 61-74; SLICOT IB01AD,
    IB01BD (METH = 'M', ALG = 'C'); paper section III.C.

    Examples
    --------
    >>> import numpy as np
    >>> from socc.sysid import moesp
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(1, 500))
    >>> y = np.zeros((1, 500))
    >>> for k in range(1, 500):
    ...     y[0, k] = 0.9 * y[0, k - 1] + u[0, k - 1]
    >>> model = moesp(u, y, order=1, block_rows=5)
    >>> round(float(model.eigenvalues(continuous=False)[0].real), 6)
    0.9
    """
    return _identify(u, y, order, block_rows, sample_time, covariances and input_matrices, "moesp", input_matrices,
                     all_singular_values, tolerance)


def n4sid(u, y, *, order, block_rows, sample_time=1.0, input_matrices=True, covariances=True,
          tolerance=1e-6) -> StateSpaceModel:
    """N4SID subspace identification (unweighted oblique projection), batched; see :func:`moesp`.

    The subspace comes from LAPACK's symmetric eigensolver (numpy ``eigh``) of the oblique
    projection's product; ``tolerance`` bounds the error bound as in :func:`moesp`.

    References
    ----------
    P. Van Overschee, B. De Moor, "N4SID: subspace algorithms for the identification of
    combined deterministic-stochastic systems", Automatica 30 (1994) 75-93.
    """
    return _identify(u, y, order, block_rows, sample_time, covariances and input_matrices, "n4sid", input_matrices,
                     True, tolerance)
