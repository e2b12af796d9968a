"""Subspace identification: exact systems, batching, bad input."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.errors import IdentificationError
from socc.sysid import moesp, n4sid


def _cavity_like(rng, batch, n_samples=400, noise=0.0):
    """A discretised damped rotation (a cavity) driven by random I/Q inputs."""
    w12, dw, ts = 900.0, 2 * np.pi * 200, 1e-5
    a = np.exp((-w12 + 1j * dw) * ts)
    u = rng.normal(size=(batch, 2, n_samples))
    v = np.zeros((batch, n_samples), complex)
    drive = u[:, 0] + 1j * u[:, 1]
    for k in range(n_samples - 1):
        v[:, k + 1] = a * v[:, k] + (a - 1) / (-w12 + 1j * dw) * 2 * 888 * drive[:, k]
    y = np.stack([v.real, v.imag], axis=1) + noise * rng.normal(size=(batch, 2, n_samples))
    return u, y, np.log(a) / ts


@pytest.mark.parametrize("method", [moesp, n4sid])
def test_noise_free_system_is_identified_exactly(method, rng):
    u, y, eig = _cavity_like(rng, 3)
    model = method(u, y, order=2, block_rows=5, sample_time=1e-5)
    expected = np.sort_complex(np.array([eig, np.conj(eig)]))
    for got in model.eigenvalues():
        assert_allclose(np.sort_complex(got), expected, rtol=1e-7)
    # Markov parameters of the true system: D = 0, C B = 2 w12ext (a-1)/lambda I
    markov = model.markov_parameters(3)
    assert_allclose(markov[:, 0], 0, atol=1e-8)


def test_batch_equals_one_by_one(rng):
    u, y, _ = _cavity_like(rng, 4, noise=0.01)
    together = moesp(u, y, order=2, block_rows=6)
    for i in range(4):
        alone = moesp(u[i], y[i], order=2, block_rows=6)
        assert_allclose(together.eigenvalues()[i], alone.eigenvalues(), rtol=1e-10)
        assert_allclose(together.singular_values[i], alone.singular_values, rtol=1e-10)


def test_leading_batch_axes_are_kept(rng):
    u, y, _ = _cavity_like(rng, 6, noise=0.01)
    model = moesp(u.reshape(2, 3, 2, -1), y.reshape(2, 3, 2, -1), order=2, block_rows=5)
    assert model.A.shape == (2, 3, 2, 2) and model.K.shape == (2, 3, 2, 2) and model.valid.shape == (2, 3)


def test_one_bad_pulse_never_fails_the_batch(rng):
    u, y, _ = _cavity_like(rng, 4, noise=0.01)
    y[1, 0, 50] = np.nan
    u[2] = 0.0
    y[2] = 0.0  # RF off: no excitation
    for method in (moesp, n4sid):
        model = method(u, y, order=2, block_rows=5)
        assert model.valid.tolist() == [True, False, False, True]
        assert np.all(np.isnan(model.eigenvalues()[[1, 2]]))
        assert np.all(np.isfinite(model.eigenvalues()[[0, 3]]))
        assert np.all(np.isnan(model.B[[1, 2]])) and np.all(np.isfinite(model.B[[0, 3]]))


def test_single_bad_data_set_raises_a_clear_error(rng):
    u, y, _ = _cavity_like(rng, 1)
    y[0, 0, 10] = np.inf
    with pytest.raises(IdentificationError, match="non-finite"):
        moesp(u[0], y[0], order=2, block_rows=5)
    with pytest.raises(IdentificationError, match="rank-deficient"):
        moesp(np.zeros((2, 200)), np.zeros((2, 200)), order=2, block_rows=5)
    u, y, _ = _cavity_like(rng, 1)
    with pytest.raises(IdentificationError, match="overflow"):
        moesp(1e200 * u[0], y[0], order=2, block_rows=5)


@pytest.mark.parametrize("kwargs, text", [
    (dict(order=0, block_rows=5), "order must be a positive integer"),
    (dict(order=2, block_rows=2), "block_rows must be an integer larger than order"),
    (dict(order=2, block_rows=40), "too few for 40 block rows"),
])
def test_bad_parameters_are_refused(kwargs, text, rng):
    u, y, _ = _cavity_like(rng, 1, n_samples=200)
    with pytest.raises(IdentificationError, match=text):
        moesp(u[0], y[0], **kwargs)


def test_mismatched_shapes_and_complex_data_are_refused(rng):
    with pytest.raises(IdentificationError, match="do not match"):
        moesp(np.zeros((2, 100)), np.zeros((2, 99)), order=1, block_rows=3)
    with pytest.raises(IdentificationError, match="real and imaginary parts"):
        moesp(np.zeros((1, 100), complex), np.zeros((1, 100)), order=1, block_rows=3)


@pytest.mark.parametrize("position", [0, 37, 180, 199])
def test_a_non_finite_sample_anywhere_invalidates_only_its_pulse(position, rng):
    u, y, _ = _cavity_like(rng, 3, n_samples=200)
    y[1, 1, position] = np.nan
    u[2, 0, position] = -np.inf
    model = moesp(u, y, order=2, block_rows=5, input_matrices=False)
    assert model.valid.tolist() == [True, False, False]


def test_compiled_moesp_inputs_equal_the_numpy_state_sequence_path(rng):
    """MOESP's B, D and noise covariances come from the kernel's Cholesky factor; N4SID's from
    the same state-sequence equations through the Gram matrix with numpy. Given the same
    observability matrix, A and C, the two must agree to rounding."""
    from socc.sysid._gram import hankel_gram
    from socc.sysid.subspace import _input_and_noise, _layout, _moesp_observability

    m, l, s, n, n_samples = 2, 2, 6, 3, 900
    u = rng.normal(size=(4, m, n_samples))
    y = np.zeros((4, l, n_samples))
    x = np.zeros((4, n))
    A = np.array([[0.9, 0.2, 0.0], [-0.2, 0.9, 0.0], [0.0, 0.0, 0.5]])
    B, C = rng.normal(size=(n, m)), rng.normal(size=(l, n))
    for k in range(n_samples):
        y[:, :, k] = x @ C.T + 0.1 * u[:, :, k]
        x = x @ A.T + u[:, :, k] @ B.T + 0.05 * rng.normal(size=(4, n))
    y += 0.05 * rng.normal(size=y.shape)
    layout = _layout(s, m, l)
    _, gamma, A_id, C_id, _, valid, _, B_c, D_c, sigma = _moesp_observability(
        u, y, layout, s, m, l, n, 0.5, True, True)
    assert valid.all()
    gram = hankel_gram(u, y, 2 * s)
    B_n, D_n, (Q, Ry, S) = _input_and_noise(gram, layout, gamma, A_id, C_id, m, l, n_samples - 2 * s + 1, True)
    sigma = 0.5 * (sigma + np.swapaxes(sigma, -1, -2))
    # the two paths round differently (triangular solves vs normal equations): 1e-8 relative
    assert_allclose(B_c, B_n, rtol=1e-8, atol=1e-10 * np.abs(B_n).max())
    assert_allclose(D_c, D_n, rtol=1e-8, atol=1e-10 * np.abs(D_n).max())
    assert_allclose(sigma[:, :n, :n], Q, rtol=1e-7, atol=1e-10 * np.abs(Q).max())
    assert_allclose(sigma[:, n:, n:], Ry, rtol=1e-7, atol=1e-10 * np.abs(Ry).max())
    assert_allclose(sigma[:, :n, n:], S, rtol=1e-7, atol=1e-10 * np.abs(S).max())
