"""MOESP against SLICOT's published IB01 example and against SLICOT itself (ctrlsys)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.errors import IdentificationError
from socc.sysid import moesp, n4sid
from socc.sysid.regression import regress_input_matrices

# IB01CD.res (A, C printed to 4 decimals; B, D, x0 from IB01CD)
A_PUB = np.array([[0.8924, 0.3887, 0.1285, 0.1716], [-0.0837, 0.6186, -0.6273, -0.4582],
                  [0.0052, 0.1307, 0.6685, -0.6755], [0.0055, 0.0734, -0.2148, 0.4788]])
C_PUB = np.array([[-0.4442, 0.6663, 0.3961, 0.4102]])
B_CD = np.array([[-0.2150], [-0.1962], [0.0511], [0.0373]])
D_CD = -0.0018
X0_CD = np.array([-11.4329, -0.6767, 0.0472, 0.3600])
K_PUB = np.array([[-1.9513], [-0.1867], [0.6348], [-0.3486]])
SV_PUB = [69.8841, 14.9963, 3.6675, 1.9677, 0.3000, 0.2078, 0.1651, 0.1373, 0.1133, 0.1059, 0.0856, 0.0784,
          0.0733, 0.0678, 0.0571]


@pytest.fixture(scope="module")
def hair_dryer(shared_data):
    values = np.loadtxt(shared_data / "slicot-ib01" / "IB01BD.dat", skiprows=3)
    return values[:1000][None], values[1000:][None]


@pytest.fixture(scope="module")
def model(hair_dryer):
    return moesp(*hair_dryer, order=4, block_rows=15)


def test_singular_values_match_slicot_to_printed_precision(model):
    assert_allclose(model.singular_values, SV_PUB, atol=0.51e-4)


def test_eigenvalues_match_slicot(model):
    expected = np.sort_complex(np.array([0.4758 - 0.1999j, 0.4758 + 0.1999j, 0.7456, 0.9610]))
    assert_allclose(np.sort_complex(model.eigenvalues(continuous=False)), expected, atol=0.6e-4)
    # and the eigenvalues of the published (rounded) A, basis independent
    assert_allclose(np.sort_complex(model.eigenvalues(continuous=False)),
                    np.sort_complex(np.linalg.eigvals(A_PUB)), atol=3e-4)


def _markov(A, B, C, D, count):
    return np.array([D] + [(C @ np.linalg.matrix_power(A, k) @ B).item() for k in range(count - 1)])


def test_markov_parameters_match_the_published_ib01cd_model(model, hair_dryer):
    x0, B, D = regress_input_matrices(model.A, model.C, *hair_dryer)
    ours = _markov(model.A, B, model.C, D.item(), 12)
    published = _markov(A_PUB, B_CD, C_PUB, D_CD, 12)
    # the published matrices are rounded to 1e-4: their Markov parameters carry ~1e-4 errors
    assert_allclose(ours, published, atol=2e-4)
    # the initial state is basis dependent; its free response C A^k x0 is not
    free = [(model.C @ np.linalg.matrix_power(model.A, k) @ x0).item() for k in range(10)]
    free_pub = [(C_PUB @ np.linalg.matrix_power(A_PUB, k) @ X0_CD).item() for k in range(10)]
    assert_allclose(free, free_pub, atol=3e-3)


def test_kalman_gain_and_output_covariance_agree_with_slicot(model):
    # SLICOT computes covariances its own way (IB01PD); socc from the state sequences:
    # the Kalman Markov parameters C A^k K agree to about 1e-3 and Ry to its printed 1e-4
    ours = model.kalman_markov_parameters(6).ravel()
    published = [(C_PUB @ np.linalg.matrix_power(A_PUB, k) @ K_PUB).item() for k in range(6)]
    assert_allclose(ours, published, atol=2e-3)
    assert_allclose(model.output_covariance.item(), 0.0012, atol=0.6e-4 + 1e-4)


def test_n4sid_finds_the_same_dynamics(hair_dryer, model):
    other = n4sid(*hair_dryer, order=4, block_rows=15)
    assert_allclose(np.sort_complex(other.eigenvalues(False)), np.sort_complex(model.eigenvalues(False)), atol=3e-3)


ctrlsys = pytest.importorskip("ctrlsys", reason="ctrlsys (SLICOT) is a bench extra: pip install ctrlsys")


def _random_system(rng, n, m, l, n_samples, noise):
    while True:
        A = rng.normal(size=(n, n))
        A *= rng.uniform(0.5, 0.95) / np.max(np.abs(np.linalg.eigvals(A)))
        if np.min(np.abs(np.diff(np.sort(np.abs(np.linalg.eigvals(A)))))) > 1e-3:
            break
    B, C = rng.normal(size=(n, m)), rng.normal(size=(l, n))
    D = rng.normal(size=(l, m))
    u = rng.normal(size=(n_samples, m))
    x = np.zeros(n)
    y = np.empty((n_samples, l))
    for k in range(n_samples):
        y[k] = C @ x + D @ u[k] + noise * rng.normal(size=l)
        x = A @ x + B @ u[k] + noise * rng.normal(size=n)
    return u, y


def _slicot(u, y, order, block_rows, meth="M", job="C", jobck="N"):
    """SLICOT IB01AD (ALG = 'C') + IB01BD: (A, C, B, D, Q, Ry, S, K) and the singular values."""
    m, l = u.shape[1], y.shape[1]
    _, r, sv, _, info = ctrlsys.ib01ad("N" if meth == "N" else "M", "C", "N", "O", "N", "N", block_rows, m, l,
                                       np.asfortranarray(u), np.asfortranarray(y), 0.0, -1.0)
    assert info == 0
    out = ctrlsys.ib01bd(meth, job, jobck, block_rows, order, m, l, u.shape[0], r, 0.0)
    assert out[-1] == 0
    return out[:8], sv


@pytest.mark.parametrize("seed", range(6))
def test_eigenvalues_equal_slicot_on_random_mimo_systems(seed):
    rng = np.random.default_rng(seed)
    n, m, l = int(rng.integers(1, 5)), int(rng.integers(1, 3)), int(rng.integers(1, 4))
    s = n + int(rng.integers(2, 5))
    u, y = _random_system(rng, n, m, l, 600, noise=0.1)
    (A, *_), sv = _slicot(u, y, n, s)
    theirs = np.sort_complex(np.linalg.eigvals(A))
    model = moesp(u.T, y.T, order=n, block_rows=s)
    ours = np.sort_complex(model.eigenvalues(continuous=False))
    assert_allclose(model.singular_values, sv, rtol=1e-7, atol=1e-10 * sv[0])
    assert_allclose(ours, theirs, rtol=1e-7, atol=1e-9)


@pytest.fixture(scope="module")
def hard_systems():
    """500 data sets, 125 in each band of sigma_(n+1) / sigma_n (0-0.8, 0.8-0.9, 0.9-0.99,
    0.99-0.999), sigma_n / sigma_1 down to 1e-4, with SLICOT's eigenvalues and singular values."""
    from random_systems import PICKS, SEED, slicot_singular_values, systems_at

    out = []
    for band, u, y, order, block_rows, sigma in systems_at(SEED, PICKS, slicot_singular_values):
        (A, *_), _ = _slicot(u, y, order, block_rows)
        out.append((band, u, y, order, block_rows, sigma, np.linalg.eigvals(A)))
    return out


def _distance(ours, theirs):
    """Largest eigenvalue difference relative to the spectral radius (the normwise measure a
    backward-stable method guarantees; an eigenvalue near 0 has no relative accuracy)."""
    return np.max(np.abs(np.sort_complex(ours) - np.sort_complex(theirs))) / np.max(np.abs(theirs))


def test_moesp_eigenvalues_equal_slicot_in_every_singular_value_band(hard_systems):
    """Regression: the subspace iteration stopped at 1e-12 of lambda_1 whatever the gap and
    returned eigenvalues off SLICOT's by up to 0.16 as valid. Now every valid result is
    within 1e-8 of SLICOT, and most of every band is valid."""
    from random_systems import RATIO_BANDS

    assert [sum(item[0] == b for item in hard_systems) for b in range(4)] == [125] * 4
    assert min(sigma[n - 1] / sigma[0] for _, _, _, n, _, sigma, _ in hard_systems) < 3e-4
    flagged = np.zeros(4, int)
    for band, u, y, order, block_rows, sigma, theirs in hard_systems:
        model = moesp(u.T[None], y.T[None], order=order, block_rows=block_rows)
        # singular values "as now": SLICOT's to 1e-7
        assert_allclose(model.singular_values[0], sigma, rtol=1e-7, atol=1e-10 * sigma[0])
        if model.valid[0]:
            assert _distance(model.eigenvalues(False)[0], theirs) <= 1e-8, RATIO_BANDS[band]
        else:
            flagged[band] += 1
            assert model.error_bound[0] > 1e-6 and np.isnan(model.A).all()
    # what is flagged is where sigma_n and sigma_(n+1) are too close for the data's rounding
    assert flagged[0] <= 10 and flagged[1] <= 15 and flagged[3] <= 60, flagged


def test_error_bound_bounds_the_difference_from_slicot(hard_systems):
    """With every result returned (tolerance 0.5), the reported bound is a bound: SLICOT's
    eigenvalues (its own rounding included) are within it."""
    ratios = []
    for band, u, y, order, block_rows, sigma, theirs in hard_systems:
        model = moesp(u.T[None], y.T[None], order=order, block_rows=block_rows, tolerance=0.5)
        assert model.valid[0]
        ratios.append(_distance(model.eigenvalues(False)[0], theirs) / model.error_bound[0])
    assert max(ratios) < 1.0


def test_an_untrusted_single_data_set_raises_naming_the_singular_values(hard_systems):
    band, u, y, order, block_rows, sigma, _ = max(
        hard_systems, key=lambda item: moesp(item[1].T[None], item[2].T[None], order=item[3],
                                             block_rows=item[4], input_matrices=False).error_bound[0])
    with pytest.raises(IdentificationError, match="too close for the rounding"):
        moesp(u.T, y.T, order=order, block_rows=block_rows)


def _markov_vector(A, B, C, D, count=8):
    out, power = [D], B
    for _ in range(count):
        out.append(C @ power)
        power = A @ power
    return np.concatenate([x.ravel() for x in out])


def _kalman_markov(A, C, K, count=6):
    out, power = [], K
    for _ in range(count):
        out.append(C @ power)
        power = A @ power
    return np.concatenate([x.ravel() for x in out])


@pytest.fixture(scope="module")
def known_noise_systems():
    """Random systems with known process and output noise (Q = qn^2 I, R = rn^2 I, S = 0), their
    true Markov and Kalman Markov parameters (scipy's DARE) and the data."""
    from scipy.linalg import solve_discrete_are

    rng = np.random.default_rng(4)
    out = []
    for _ in range(20):
        n, m, l = int(rng.integers(2, 5)), int(rng.integers(1, 3)), int(rng.integers(1, 3))
        while True:
            A = rng.normal(size=(n, n))
            A *= rng.uniform(0.5, 0.95) / np.max(np.abs(np.linalg.eigvals(A)))
            if np.min(np.abs(np.diff(np.sort(np.abs(np.linalg.eigvals(A)))))) > 1e-2:
                break
        B, C, D = rng.normal(size=(n, m)), rng.normal(size=(l, n)), rng.normal(size=(l, m))
        qn, rn = 10 ** rng.uniform(-2, -1), 10 ** rng.uniform(-2, -1)
        u = rng.normal(size=(3000, m))
        w, v = qn * rng.normal(size=(3000, n)), rn * rng.normal(size=(3000, l))
        x, y = np.zeros(n), np.empty((3000, l))
        for k in range(3000):
            y[k] = C @ x + D @ u[k] + v[k]
            x = A @ x + B @ u[k] + w[k]
        P = solve_discrete_are(A.T, C.T, qn ** 2 * np.eye(n), rn ** 2 * np.eye(l))
        K = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + rn ** 2 * np.eye(l))
        out.append((u, y, n, n + 4, _markov_vector(A, B, C, D), _kalman_markov(A, C, K)))
    return out


@pytest.mark.parametrize("method, meth", [("moesp", "C"), ("n4sid", "N")])
def test_input_matrices_and_kalman_gain_agree_with_slicot_within_the_estimation_error(
        known_noise_systems, method, meth):
    """B, D and K are estimated, not exact: socc (state-sequence least squares, K from the
    filter Riccati equation) and SLICOT IB01BD (JOB = 'A', JOBCK = 'K'; METH = 'C' for MOESP,
    whose own METH = 'M' B, D through ctrlsys are unusable, 'N' for N4SID) use different
    formulas. Pinned: socc's Markov and Kalman Markov parameters are much closer to SLICOT's
    than either is to the truth (measured: at most 33 % and 1.5 % of that distance)."""
    from socc.sysid import n4sid as n4sid_fn

    identify_fn = moesp if method == "moesp" else n4sid_fn
    for u, y, order, block_rows, markov_true, kalman_true in known_noise_systems:
        (A, C, B, D, _, _, _, K), _ = _slicot(u, y, order, block_rows, meth=meth, job="A", jobck="K")
        model = identify_fn(u.T, y.T, order=order, block_rows=block_rows)
        theirs, ours = _markov_vector(A, B, C, D), _markov_vector(model.A, model.B, model.C, model.D)
        assert np.linalg.norm(ours - theirs) <= 0.5 * np.linalg.norm(theirs - markov_true)
        k_theirs, k_ours = _kalman_markov(A, C, K), _kalman_markov(model.A, model.C, model.K)
        assert np.linalg.norm(k_ours - k_theirs) <= 0.05 * np.linalg.norm(k_theirs - kalman_true)
