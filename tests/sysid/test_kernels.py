"""The compiled small-matrix kernels behind moesp, against numpy/LAPACK and direct products."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.sysid import moesp
from socc.sysid._dense import dominant_subspace, solve_small, symmetric_eigenvalues
from socc.sysid._gram import finite_pulses, hankel_gram
from socc.sysid._lapack import LAPACK


@pytest.mark.parametrize("m, l, n_blocks", [(2, 2, 20), (1, 2, 7), (3, 2, 6), (2, 3, 9)])
def test_gram_equals_the_explicit_hankel_product(m, l, n_blocks, rng):
    """Channel and lag counts that are not multiples of the 4 x 4 kernel blocks included."""
    n_samples = 97
    u = rng.normal(size=(3, m, n_samples))
    y = rng.normal(size=(3, l, n_samples))
    w = np.concatenate([u, y], axis=1)
    columns = n_samples - n_blocks + 1
    order = rng.permutation(n_blocks * (m + l))
    got = hankel_gram(u, y, n_blocks, order)
    for b in range(3):
        hankel = np.concatenate([w[b, :, j:j + columns].T for j in range(n_blocks)], axis=1)
        expected = (hankel.T @ hankel)[np.ix_(order, order)]
        assert_allclose(got[b], expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())


def test_finite_pulses_flags_only_the_bad_pulse(rng):
    u, y = rng.normal(size=(4, 2, 50)), rng.normal(size=(4, 2, 50))
    u[1, 0, 3] = np.nan
    y[3, 1, 49] = np.inf
    assert finite_pulses(u, y).tolist() == [True, False, True, False]


def test_symmetric_eigenvalues_match_lapack_with_a_large_dynamic_range(rng):
    q, _ = np.linalg.qr(rng.normal(size=(20, 20)))
    values = np.concatenate([[3.0, 1.0], 1e-7 * rng.uniform(0.5, 2, 18)])
    p = (q * values) @ q.T
    got = symmetric_eigenvalues(p, LAPACK.dsterf)
    assert_allclose(got, np.sort(values)[::-1], atol=1e-14 * values.max())


def test_dominant_subspace_spans_the_leading_eigenvectors(rng):
    q, _ = np.linalg.qr(rng.normal(size=(20, 20)))
    values = np.concatenate([[2.0, 1.9, 0.5], 1e-3 * rng.uniform(size=17)])
    p = (q * values) @ q.T
    basis, leading, converged = dominant_subspace(p, 3, values.max())
    assert converged
    assert_allclose(basis.T @ basis, np.eye(3), atol=1e-12)
    # the same span: the projector onto it equals the one onto the true eigenvectors
    assert_allclose(basis @ basis.T, q[:, :3] @ q[:, :3].T, atol=1e-10)
    assert_allclose(leading, values[:3], rtol=1e-12)


def test_solve_small_solves_and_flags_singular_systems(rng):
    lhs = rng.normal(size=(4, 4))
    rhs = rng.normal(size=(4, 2))
    assert_allclose(solve_small(lhs, rhs), np.linalg.solve(lhs, rhs), rtol=1e-10)
    singular = lhs.copy()
    singular[3] = singular[0]
    assert np.isnan(solve_small(singular, rhs)).all()


def test_leading_singular_values_only(rng):
    """``all_singular_values=False``: the same A (eigenvalues), the leading values, NaN after."""
    u = rng.normal(size=(5, 2, 300))
    y = np.zeros((5, 2, 300))
    for k in range(299):
        y[:, 0, k + 1] = 0.95 * y[:, 0, k] + 0.1 * y[:, 1, k] + u[:, 0, k]
        y[:, 1, k + 1] = -0.1 * y[:, 0, k] + 0.95 * y[:, 1, k] + u[:, 1, k]
    y += 1e-3 * rng.normal(size=y.shape)
    full = moesp(u, y, order=2, block_rows=6, input_matrices=False)
    lean = moesp(u, y, order=2, block_rows=6, input_matrices=False, all_singular_values=False)
    assert_allclose(np.sort_complex(lean.eigenvalues(continuous=False)),
                    np.sort_complex(full.eigenvalues(continuous=False)), rtol=1e-10)
    assert_allclose(lean.singular_values[:, :2], full.singular_values[:, :2], rtol=1e-10)
    assert np.isnan(lean.singular_values[:, 2:]).all()


def test_dominant_subspace_resolves_a_weak_second_direction(rng):
    """lambda_1 / lambda_2 = 2.5e4 (a pulse that excites one direction far more than the
    other): the second vector must still be accurate, the second pole depends on it."""
    q, _ = np.linalg.qr(rng.normal(size=(20, 20)))
    values = np.concatenate([[3e6, 120.0], rng.uniform(0.01, 0.06, 18)])
    p = (q * values) @ q.T
    basis, leading, converged = dominant_subspace(p, 2, values.max())
    assert converged
    assert np.abs(basis @ basis.T - q[:, :2] @ q[:, :2].T).max() < 1e-12


@pytest.mark.parametrize("n_samples", [1820, 1819, 7])
def test_pulse_scan_matches_a_plain_numpy_reading(n_samples, rng):
    from socc.sysid.pulse_status import scan_pulses

    probe = rng.normal(size=(6, n_samples)) + 1j * rng.normal(size=(6, n_samples))
    forward = rng.normal(size=(6, n_samples)) + 1j * rng.normal(size=(6, n_samples))
    probe[1, 3] = np.nan
    top = probe[2].real.max() + 1.0
    probe[2, 2:6] = top + 1j * probe[2, 2:6].imag       # four samples stuck at the extreme
    probe[3, 2:5] = (probe[3].real.max() + 1.0) + 1j * probe[3, 2:5].imag  # three: not a clip
    finite, clipped, peak_v, peak_f, start, stop = scan_pulses(probe, forward)
    assert finite.tolist() == [True, False, True, True, True, True]
    assert clipped.tolist() == [False, False, n_samples >= 6, False, False, False]
    ok = finite
    assert_allclose(peak_v[ok], np.abs(probe[ok]).max(-1))
    assert_allclose(peak_f[ok], np.abs(forward[ok]).max(-1))


@pytest.mark.parametrize("method", ["physics", "inverse", "subspace"])
def test_results_do_not_depend_on_the_number_of_threads(method):
    """The compiled kernels share pulses among numba's threads; each pulse is computed alone."""
    import numba

    from socc.cavity import Station, StationConfig
    from socc.cavity.scenarios import records_to_batch
    from socc.sysid import identify

    rng = np.random.default_rng(11)
    config = StationConfig.tesla(8, rng)
    station = Station(config, rng)
    batch = records_to_batch([station.step(0.8 * config.quench_limit) for _ in range(3)], config)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        alone = identify(batch, method, fits=False)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        shared = identify(batch, method, fits=False)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(alone.half_bandwidth, shared.half_bandwidth)
    np.testing.assert_array_equal(alone.detuning, shared.detuning)


def test_detector_scores_do_not_depend_on_the_number_of_threads():
    import numba

    from socc.cavity import Station, StationConfig
    from socc.cavity.scenarios import records_to_batch
    from socc.detect import Detector

    rng = np.random.default_rng(12)
    config = StationConfig.tesla(8, rng)
    station = Station(config, rng)
    batch = records_to_batch([station.step(0.8 * config.quench_limit) for _ in range(12)], config)
    detector = Detector(reference_pulses=8).fit(batch)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        alone = detector.score(batch)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        shared = detector.score(batch)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(alone.score, shared.score)
    np.testing.assert_array_equal(alone.alarm, shared.alarm)
