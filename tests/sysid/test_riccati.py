"""The Kalman gain of the filter Riccati equation, against scipy's DARE solver."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_discrete_are

from socc.errors import IdentificationError
from socc.sysid import kalman_gain


def _random_system(rng, n, l):
    A = rng.normal(size=(n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    C = rng.normal(size=(l, n))
    noise = rng.normal(size=(n + l, n + l + 2))
    cov = noise @ noise.T / (n + l)
    return A, C, cov[:n, :n], cov[n:, n:], cov[:n, n:]


@pytest.mark.parametrize("n, l", [(2, 2), (4, 1), (1, 3)])
def test_kalman_gain_solves_the_filter_riccati_equation(n, l, rng):
    systems = [_random_system(rng, n, l) for _ in range(5)]
    A, C, Q, R, S = (np.stack(x) for x in zip(*systems))
    K, P, innovation = kalman_gain(A, C, Q, R, S)
    for b in range(5):
        expected = solve_discrete_are(A[b].T, C[b].T, Q[b], R[b], s=S[b])
        assert_allclose(P[b], expected, rtol=1e-8, atol=1e-10 * np.abs(expected).max())
        assert_allclose(innovation[b], C[b] @ expected @ C[b].T + R[b], rtol=1e-8)
        gain = (A[b] @ expected @ C[b].T + S[b]) @ np.linalg.inv(innovation[b])
        assert_allclose(K[b], gain, rtol=1e-7, atol=1e-10)
        assert max(abs(np.linalg.eigvals(A[b] - K[b] @ C[b]))) < 1.0


def test_entries_without_a_stabilising_solution_are_nan_and_alone(rng):
    A, C, Q, R, S = (np.stack(x) for x in zip(*[_random_system(rng, 2, 1) for _ in range(3)]))
    A[1] = np.diag([1.5, 0.5])    # an unstable mode the output cannot see, driven by no noise
    C[1] = [[0.0, 1.0]]
    Q[1], S[1] = np.diag([0.0, 1.0]), 0.0
    R[2] = np.nan                  # a NaN covariance
    K, P, _ = kalman_gain(A, C, Q, R, S)
    assert np.all(np.isfinite(K[0])) and np.all(np.isnan(K[1])) and np.all(np.isnan(K[2]))
    assert np.all(np.isnan(P[1]))


def test_leading_axes_and_broadcasting(rng):
    A, C, Q, R, S = _random_system(rng, 2, 2)
    K, P, innovation = kalman_gain(np.broadcast_to(A, (3, 4, 2, 2)), C, Q, R, S)
    assert K.shape == (3, 4, 2, 2) and P.shape == (3, 4, 2, 2) and innovation.shape == (3, 4, 2, 2)
    assert_allclose(K[2, 3], kalman_gain(A, C, Q, R, S)[0], rtol=1e-12)


def test_inconsistent_shapes_are_named(rng):
    A, C, Q, R, S = _random_system(rng, 2, 2)
    with pytest.raises(IdentificationError, match="S is"):
        kalman_gain(A, C, Q, R, S.T[:1])
    with pytest.raises(IdentificationError, match="do not broadcast"):
        kalman_gain(np.broadcast_to(A, (3, 2, 2)), np.broadcast_to(C, (4, 2, 2)), Q, R, S)
    with pytest.raises(IdentificationError, match="at least 2 axes"):
        kalman_gain(A, C, Q, R, S[0])
