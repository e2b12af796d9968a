"""MOESP against SLICOT's published IB01 example and against SLICOT itself (ctrlsys)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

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


@pytest.mark.parametrize("seed", range(6))
def test_eigenvalues_equal_slicot_on_random_mimo_systems(seed):
    rng = np.random.default_rng(seed)
    n, m, l = int(rng.integers(1, 5)), int(rng.integers(1, 3)), int(rng.integers(1, 4))
    s = n + int(rng.integers(2, 5))
    u, y = _random_system(rng, n, m, l, 600, noise=0.1)
    _, r, sv, _, info = ctrlsys.ib01ad("M", "C", "N", "O", "N", "N", s, m, l, np.asfortranarray(u),
                                       np.asfortranarray(y), 0.0, -1.0)
    assert info == 0
    out = ctrlsys.ib01bd("C", "C", "N", s, n, m, l, 600, r, 0.0)
    theirs = np.sort_complex(np.linalg.eigvals(out[0]))
    model = moesp(u.T, y.T, order=n, block_rows=s)
    ours = np.sort_complex(model.eigenvalues(continuous=False))
    assert_allclose(model.singular_values, sv, rtol=1e-7, atol=1e-10 * sv[0])
    assert_allclose(ours, theirs, rtol=1e-7, atol=1e-9)
