"""`StateSpaceModel`: the identified discrete-time innovation model, batched.

    x[k+1] = A x[k] + B u[k] + K e[k]
    y[k]   = C x[k] + D u[k] + e[k],     cov(e) = innovation_covariance

Every array has the same leading (batch) axes. A change of state basis ``T`` changes
``A, B, C, K`` but not the eigenvalues, the Markov parameters ``D, CB, CAB, ...`` or the
Kalman Markov parameters ``C A^k K``: compare models on those.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import IdentificationError

__all__ = ["StateSpaceModel"]


@dataclass(frozen=True, eq=False)
class StateSpaceModel:
    """Identified model(s) of order n with m inputs and l outputs.

    Attributes
    ----------
    A, B, C, D : ndarray, shapes (..., n, n), (..., n, m), (..., l, n), (..., l, m)
    K : ndarray, shape (..., n, l)
        Kalman gain of the innovation form (NaN where the Riccati equation has no
        stabilising solution or covariances were not estimated).
    state_covariance, output_covariance, cross_covariance : ndarray
        Estimated noise covariances ``Q (n, n)``, ``Ry (l, l)``, ``S (n, l)`` of
        ``x[k+1] = A x + B u + w``, ``y = C x + D u + v`` (SLICOT's Q, Ry, S).
    innovation_covariance : ndarray, shape (..., l, l)
    singular_values : ndarray, shape (..., l * block_rows)
        Singular values that reveal the order (kept where ``valid`` is False because the
        order is not determined by the data).
    sample_time : float
        Ts, s (1.0 for dimensionless data).
    valid : ndarray of bool, shape (...)
        False where the data did not allow a trustworthy identification (NaN in every other
        result).
    error_bound : ndarray of float, shape (...), optional
        First-order bound of the relative error of the identified subspace, hence of the
        eigenvalues of ``A``, that the rounding of the data's Gram matrix allows:
        ``eps trace(G) / (sigma_n^2 - sigma_(n+1)^2)``. Results above the identification's
        ``tolerance`` are not valid.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    K: np.ndarray
    state_covariance: np.ndarray
    output_covariance: np.ndarray
    cross_covariance: np.ndarray
    innovation_covariance: np.ndarray
    singular_values: np.ndarray
    sample_time: float = 1.0
    valid: np.ndarray | None = None
    error_bound: np.ndarray | None = None

    @property
    def order(self) -> int:
        return self.A.shape[-1]

    @property
    def batch_shape(self) -> tuple:
        return self.A.shape[:-2]

    def eigenvalues(self, continuous: bool = True) -> np.ndarray:
        """Eigenvalues of A sorted by imaginary part then real part, shape (..., n).

        With ``continuous=True`` (default) they are mapped to continuous time,
        ``log(z) / sample_time`` in rad/s (per second when sample_time is in s).
        """
        if self.A.shape[-1] == 2:  # closed form: half trace +/- sqrt(discriminant)
            a, b, c, d = self.A[..., 0, 0], self.A[..., 0, 1], self.A[..., 1, 0], self.A[..., 1, 1]
            root = np.sqrt((0.25 * (a - d) ** 2 + b * c).astype(complex))
            z = 0.5 * (a + d)[..., None] + np.stack([root, -root], axis=-1)
        else:
            z = np.full(self.A.shape[:-1], np.nan + 0j)
            finite = np.all(np.isfinite(self.A), axis=(-2, -1))
            z[finite] = np.linalg.eigvals(self.A[finite])
        if continuous:
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.log(z.astype(complex)) / self.sample_time
        if z.shape[-1] == 2:  # the same order as the lexsort below, without its overhead
            im = np.round(z.imag, 12)
            swap = (im[..., 1] < im[..., 0]) | ((im[..., 1] == im[..., 0]) & (z.real[..., 1] < z.real[..., 0]))
            return np.where(swap[..., None], z[..., ::-1], z)
        order = np.lexsort((z.real, np.round(z.imag, 12)), axis=-1)
        return np.take_along_axis(z, order, axis=-1)

    def markov_parameters(self, count: int) -> np.ndarray:
        """``h_0 = D, h_k = C A^(k-1) B``; shape (..., count, l, m)."""
        out = np.empty(self.batch_shape + (count,) + self.D.shape[-2:])
        out[..., 0, :, :] = self.D
        power = self.B
        for k in range(1, count):
            out[..., k, :, :] = self.C @ power
            power = self.A @ power
        return out

    def kalman_markov_parameters(self, count: int) -> np.ndarray:
        """``C A^k K`` for k = 0 .. count-1; shape (..., count, l, l)."""
        out = np.empty(self.batch_shape + (count,) + (self.C.shape[-2],) * 2)
        power = self.K
        for k in range(count):
            out[..., k, :, :] = self.C @ power
            power = self.A @ power
        return out

    def simulate(self, u, initial_state=None) -> np.ndarray:
        """Output of the deterministic model (K ignored): the paper's "simulation".

        ``u`` shaped (..., m, n_samples); returns (..., l, n_samples).
        """
        from ._filter import simulate_state_space

        return simulate_state_space(self.A, self.B, self.C, self.D, u, initial_state)

    def predict(self, u, y, initial_state=None) -> np.ndarray:
        """One-step-ahead predicted output through the innovation form (with K)."""
        from ._filter import predict_state_space

        if not np.all(np.isfinite(self.K)):
            raise IdentificationError("this model has no Kalman gain (covariances were not estimated)")
        return predict_state_space(self.A, self.B, self.C, self.D, self.K, u, y, initial_state)
