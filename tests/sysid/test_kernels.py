"""The compiled small-matrix kernels behind moesp, against numpy/LAPACK and direct products."""

import numpy as np
import pytest
import scipy.linalg
from numpy.testing import assert_allclose

from socc.sysid import moesp
from socc.sysid._cholesky import cholesky_rows, gram_of_columns
from socc.sysid._dense import _symmetric_eig_2, dominant_subspace, solve_small, symmetric_eigenvalues
from socc.sysid._gram import finite_pulses, first_block_row, hankel_gram, moesp_gram_into
from socc.sysid._tridiagonal import tridiagonal_eigenvalues

#: the kernels' placeholders of a pulse without beam (current, gain, has_beam)
NO_BEAM = (np.zeros((1, 1)), np.zeros(1, np.complex128), False)
NO_BEAM_ROW = (np.zeros(1), 0j, False)   # one waveform's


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


@pytest.mark.parametrize("m, l, n_blocks", [(2, 2, 20), (1, 2, 6), (3, 1, 8), (2, 3, 10), (2, 2, 2)])
def test_moesp_order_gram_equals_the_permuted_hankel_product(m, l, n_blocks, rng):
    """The Gram matrix the MOESP kernel factorises, in SLICOT's order [Uf Up Yp Yf] with
    Uf's blocks s+1, ..., 2s-1, s."""
    n_samples, c, s = 61, m + l, n_blocks // 2
    u = rng.normal(size=(2, m, n_samples))
    y = rng.normal(size=(2, l, n_samples))
    w = np.concatenate([u, y], axis=1)
    columns = n_samples - n_blocks + 1
    first = first_block_row(u, y, n_blocks)
    size = n_blocks * c
    order = [j * c + ch for group in [([*range(s + 1, 2 * s), s], range(m)), (range(s), range(m)),
                                      (range(s), range(m, c)), (range(s, 2 * s), range(m, c))]
             for j in group[0] for ch in group[1]]
    for b in range(2):
        got = np.full((size, size), np.nan)
        moesp_gram_into(first[b], u, y, b, columns, m, np.zeros((2, size)), got, size)
        hankel = np.concatenate([w[b, :, j:j + columns].T for j in range(n_blocks)], axis=1)
        expected = (hankel.T @ hankel)[np.ix_(order, order)]
        assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
        full = size - l * s  # Yf's rows: the diagonal alone (what A and C need of them)
        lean = np.full((size, size), np.nan)
        moesp_gram_into(first[b], u, y, b, columns, m, np.zeros((2, size)), lean, full)
        assert_allclose(lean[:full], expected[:full], rtol=1e-12, atol=1e-12 * np.abs(expected).max())
        assert_allclose(np.diag(lean)[full:], np.diag(expected)[full:], rtol=1e-12)
        assert np.isnan(lean[full:][~np.eye(size, dtype=bool)[full:]]).all()


@pytest.mark.parametrize("size, n_rows", [(80, 60), (23, 13), (9, 9), (12, 1)])
def test_cholesky_rows_equal_lapacks_factor_and_solve(size, n_rows, rng):
    """The leading rows of the upper factor, the later columns included (R12 = R11^-T G12),
    for row counts that are not multiples of the four-pivot panels."""
    x = rng.normal(size=(size, 3 * size))
    gram = x @ x.T
    work = gram.copy()
    assert cholesky_rows(work, n_rows) == 0
    upper = np.linalg.cholesky(gram).T
    assert_allclose(np.triu(work[:n_rows]), upper[:n_rows], rtol=1e-10, atol=1e-12 * np.abs(upper).max())
    block = upper[:n_rows, n_rows:]
    if block.size:
        out = np.empty((size - n_rows, size - n_rows))
        gram_of_columns(work, 0, n_rows, n_rows, out, np.empty((size - n_rows, n_rows)))
        assert_allclose(out, block.T @ block, rtol=1e-10, atol=1e-12 * np.abs(gram).max())


@pytest.mark.parametrize("bad", [4, 5, 6, 7, 9])
def test_cholesky_rows_reports_the_first_pivot_that_is_not_positive(rng, bad):
    """At every position within a four-pivot panel, and in the rows after the last panel."""
    x = rng.normal(size=(10, 30))
    gram = x @ x.T
    gram[bad, :] = gram[:, bad] = gram[2, :]  # row `bad` repeats row 2: singular from there on
    gram[bad, bad] = gram[2, 2] * (1 - 1e-3)  # and indefinite there
    work = gram.copy()
    assert cholesky_rows(work, 10) == bad + 1
    nan = np.eye(5)
    nan[3, 3] = np.nan
    assert cholesky_rows(nan, 5) == 4


@pytest.mark.parametrize("a, b, c", [(1.0, 0.5, -2.0), (3.0, 0.0, 1.0), (1.0, 0.0, 3.0), (2.0, 1e-9, 2.0), (0.0, 1.0, 0.0)])
def test_two_by_two_eigenpairs_in_closed_form(a, b, c):
    values, vectors = _symmetric_eig_2(a, b, c)
    t = np.array([[a, b], [b, c]])
    assert_allclose(values, np.linalg.eigvalsh(t)[::-1], atol=1e-15)
    assert_allclose(t @ vectors, vectors * values, atol=1e-15)
    assert_allclose(vectors.T @ vectors, np.eye(2), atol=1e-15)


def test_finite_pulses_flags_only_the_bad_pulse(rng):
    u, y = rng.normal(size=(4, 2, 50)), rng.normal(size=(4, 2, 50))
    u[1, 0, 3] = np.nan
    y[3, 1, 49] = np.inf
    assert finite_pulses(u, y).tolist() == [True, False, True, False]


def test_symmetric_eigenvalues_match_lapack_with_a_large_dynamic_range(rng):
    q, _ = np.linalg.qr(rng.normal(size=(20, 20)))
    values = np.concatenate([[3.0, 1.0], 1e-7 * rng.uniform(0.5, 2, 18)])
    p = (q * values) @ q.T
    got = symmetric_eigenvalues(p)
    assert_allclose(got, np.sort(values)[::-1], atol=1e-14 * values.max())


def _tridiagonal_cases(rng):
    yield "random", rng.normal(size=20), rng.normal(size=19)
    yield "graded", np.logspace(6, -9, 20), np.logspace(5, -10, 19)
    yield "reverse graded", np.logspace(-9, 6, 20), np.logspace(-10, 5, 19)
    yield "splits", rng.normal(size=12), np.array([1.0, 0, 2, 0, 0, 3, 1, 0, 1, 1, 0.0])
    yield "repeated", np.ones(10), np.zeros(9)
    yield "wilkinson", np.abs(np.arange(21) - 10.0), np.ones(20)
    yield "huge", 1e200 * rng.normal(size=8), 1e200 * rng.normal(size=7)
    yield "tiny", 1e-200 * rng.normal(size=8), 1e-200 * rng.normal(size=7)
    yield "near overflow", 1e307 * rng.uniform(-1, 1, 8), 1e306 * rng.uniform(-1, 1, 7)
    yield "subnormal", 1e-310 * rng.uniform(-1, 1, 8), 1e-310 * rng.uniform(-1, 1, 7)
    yield "2 x 2", np.array([1.0, 3.0]), np.array([2.0])
    yield "1 x 1", np.array([-4.0]), np.zeros(0)


@pytest.mark.parametrize("case", range(12))
def test_tridiagonal_ql_matches_lapack(rng, case):
    name, d, e = list(_tridiagonal_cases(rng))[case]
    expected = scipy.linalg.eigvalsh_tridiagonal(d, e, lapack_driver="sterf")[::-1]
    out = np.empty(d.size)
    assert tridiagonal_eigenvalues(d.copy(), np.append(e, 0.0), out), name
    scale = max(np.abs(d).max(), np.abs(e).max(initial=0.0))
    assert_allclose(out, expected, rtol=0, atol=1e-14 * scale, err_msg=name)


def test_tridiagonal_ql_reports_non_finite_entries():
    out = np.zeros(3)
    assert not tridiagonal_eigenvalues(np.array([1.0, np.nan, 2.0]), np.array([1.0, 1.0, 0.0]), out)
    assert np.isnan(out).all()
    assert not tridiagonal_eigenvalues(np.ones(3), np.array([np.inf, 1.0, 0.0]), out)
    assert tridiagonal_eigenvalues(np.zeros(3), np.zeros(3), out) and (out == 0).all()


def test_dominant_subspace_spans_the_leading_eigenvectors(rng):
    q, _ = np.linalg.qr(rng.normal(size=(20, 20)))
    values = np.concatenate([[2.0, 1.9, 0.5], 1e-3 * rng.uniform(size=17)])
    p = (q * values) @ q.T
    basis, leading, converged, residual = dominant_subspace(p, 3)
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
    basis, leading, converged, residual = dominant_subspace(p, 2)
    assert converged
    assert np.abs(basis @ basis.T - q[:, :2] @ q[:, :2].T).max() < 1e-12
    # the residual it reports bounds the subspace error through the gap (Davis-Kahan)
    assert residual <= 1e-13 * values.max()


def test_dominant_subspace_reports_a_gap_it_cannot_resolve(rng):
    """lambda_3 / lambda_2 = 0.999: 40 steps cannot separate them. The iteration must say
    so (the MOESP kernel then takes LAPACK's SVD), not return the vectors as converged."""
    q, _ = np.linalg.qr(rng.normal(size=(20, 20)))
    values = np.concatenate([[4.0, 1.0, 0.999], rng.uniform(0.01, 0.06, 17)])
    p = (q * values) @ q.T
    _, _, converged, residual = dominant_subspace(p, 2)
    assert not converged
    assert residual > 1e-13 * values.max()


@pytest.mark.parametrize("n_samples", [1820, 1819, 7])
@pytest.mark.parametrize("dtype", [np.complex128, np.complex64])
def test_pulse_scan_matches_a_plain_numpy_reading(n_samples, dtype, rng):
    from socc.sysid.pulse_status import scan_pulses

    probe = rng.normal(size=(7, n_samples)) + 1j * rng.normal(size=(7, n_samples))
    forward = rng.normal(size=(7, n_samples)) + 1j * rng.normal(size=(7, n_samples))
    probe[1, 3] = np.nan
    top = probe[2].real.max() + 1.0
    probe[2, 2:6] = top + 1j * probe[2, 2:6].imag       # four samples stuck at the extreme
    probe[3, 2:5] = (probe[3].real.max() + 1.0) + 1j * probe[3, 2:5].imag  # three: not a clip
    probe[4, 1:5] = probe[4, 1:5].real + 1j * (probe[4].imag.min() - 0.5)  # stuck at the negative end
    probe, forward = probe.astype(dtype), forward.astype(dtype)
    finite, clipped, peak_v, peak_f, start, stop = scan_pulses(probe, forward)
    assert finite.tolist() == [True, False, True, True, True, True, True]
    assert clipped.tolist() == [False, False, n_samples >= 6, False, n_samples >= 5, False, False]
    ok = finite
    wide = lambda x: x.astype(np.complex128)
    rtol = 1e-15 if dtype == np.complex128 else 1e-6  # single-precision data: single-precision powers
    assert_allclose(peak_v[ok], np.abs(wide(probe[ok])).max(-1), rtol=rtol)
    assert_allclose(peak_f[ok], np.abs(wide(forward[ok])).max(-1), rtol=rtol)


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
        alone = detector.decide(batch)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        shared = detector.decide(batch)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(alone.score, shared.score)
    np.testing.assert_array_equal(alone.alarm, shared.alarm)


def _energy_fit_reference(probe, forward, ts, window, threshold, stride):
    """The energy-balance least squares of socc.sysid.physics, written plainly in numpy."""
    n = probe.size
    starts = np.arange(0, n - window, stride)  # window [s, s + window), difference uses s + window
    vbar = np.array([probe[s:s + window].mean() for s in starts])
    fbar = np.array([forward[s:s + window].mean() for s in starts])
    d = (probe[starts + window] - probe[starts]) / (window * ts)
    a = np.abs(vbar) ** 2
    keep = a > threshold ** 2 * a.max()
    mid = (vbar + d * ts / 2)[keep]  # the mean of the step midpoints
    cvf, cvd = np.conj(mid) * fbar[keep], np.conj(mid) * d[keep]
    x = np.stack([-np.abs(mid) ** 2, cvf.real, -cvf.imag], axis=1)
    sol = np.linalg.solve(x.T @ x, x.T @ cvd.real)
    dw = (cvd.imag.sum() - ((sol[1] + 1j * sol[2]) * cvf.sum()).imag) / np.sum(np.abs(mid) ** 2)
    return sol, dw, keep.sum()


@pytest.mark.parametrize("n_samples, window, stride", [(1820, 32, 4), (1817, 32, 4), (601, 30, 4), (500, 12, 3)])
def test_energy_fit_kernel_matches_a_plain_numpy_fit(n_samples, window, stride, rng):
    """Lengths that are no multiple of the stride, and strides that do not divide the window."""
    from socc.sysid._energy_fit import _fit_kernel

    t = np.arange(n_samples) * 1e-6
    forward = np.where(t < 0.6 * t[-1], 1.0, 0.0) * np.exp(0.4j) + 0.01 * rng.normal(size=n_samples)
    lam = (-2 * np.pi * 230 + 2j * np.pi * 60) * 1e-6
    probe = np.zeros(n_samples, complex)
    for k in range(1, n_samples):
        probe[k] = probe[k - 1] * np.exp(lam) + 2e-3 * forward[k - 1]
    probe += 1e-4 * (rng.normal(size=n_samples) + 1j * rng.normal(size=n_samples))
    got = _fit_kernel(probe[None], forward[None], 1e-6, window, 0.05, stride, 1, *NO_BEAM)[0]
    sol, dw, used = _energy_fit_reference(probe, forward, 1e-6, window, 0.05, stride)
    assert got[4] == used
    assert_allclose(got[0], sol[0], rtol=1e-9)
    # the kernel's 1e-10 ridge moves the weakly excited Im g by ~1e-8 of |g|
    assert_allclose(got[1:3], sol[1:], atol=1e-7 * np.abs(sol[1:]).max())
    assert_allclose(got[3], dw, rtol=1e-6)


def test_energy_fit_of_a_pulse_with_a_nan_sample_is_nan(rng):
    from socc.sysid import physics_fit

    probe = np.exp(-np.arange(400) / 300) + 0j
    forward = np.ones(400, complex)
    probe = np.stack([probe, probe])
    probe[1, 200] = np.nan
    fit = physics_fit(probe, np.stack([forward, forward]), 1e-6)
    assert np.isfinite(fit["half_bandwidth"][0]) and np.isnan(fit["half_bandwidth"][1])


def test_order2_poles_match_the_general_eigenvalue_path(rng):
    import sys

    from socc.sysid.model import StateSpaceModel

    identify_module = sys.modules["socc.sysid.identification"]
    A = rng.normal(scale=0.6, size=(200, 2, 2)) + 0.3 * np.eye(2)
    C = rng.normal(size=(200, 2, 2))
    A[0] = np.diag([0.9, 0.95])   # real poles
    A[1] = np.diag([-0.5, 0.7])   # a negative one: log has imaginary part pi
    A[2] = np.nan                 # an invalid pulse
    nan = np.full((200, 2, 2), np.nan)
    model = StateSpaceModel(A=A, B=nan, C=C, D=nan, K=nan, state_covariance=nan, output_covariance=nan,
                            cross_covariance=nan, innovation_covariance=nan, singular_values=nan[..., 0],
                            sample_time=1e-6)
    # the numpy path identify took before: eigenvalues of A, log, lambda_1 the larger imaginary part
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.log(model.eigenvalues(continuous=False)) / 1e-6
    general = np.where((lam[:, 1].imag > lam[:, 0].imag)[:, None], lam[:, ::-1], lam)
    poles, sense = identify_module._order2_poles(A, C, 1e-6)
    assert_allclose(poles, general, rtol=1e-12)
    assert np.array_equal(np.abs(sense), np.abs(identify_module._rotation_sense(A, C)))
    assert np.array_equal(sense, np.nan_to_num(np.sign(identify_module._rotation_sense(A, C))) + 0.0)


@pytest.mark.parametrize("window", [31, 32, 17])
def test_full_and_strided_traces_agree_for_any_window(window, rng):
    """The running-sum path (stride 1) and the block path (stride 4) read the same windows."""
    from socc.sysid._inverse_trace import trace_row, trace_scratch

    n = 600
    t = np.arange(n) * 1e-6
    forward = np.where(t < 4e-4, 1.0, 0.0) * np.exp(0.3j) + 0.01 * rng.normal(size=n)
    probe = np.zeros(n, complex)
    for k in range(1, n):
        probe[k] = probe[k - 1] * np.exp((-1400 + 600j) * 1e-6) + 2.8e-3 * forward[k - 1]
    blk, grid = trace_scratch(n, window)
    full = [np.full(n, np.nan), np.full(n, np.nan)]
    strided = [np.full(n, np.nan), np.full(n, np.nan)]
    trace_row(probe, forward, 1e-6, window, 0.05, 2800.0 + 0j, *full, 1, blk, grid, *NO_BEAM_ROW)
    trace_row(probe, forward, 1e-6, window, 0.05, 2800.0 + 0j, *strided, 4, blk, grid, *NO_BEAM_ROW)
    on = np.isfinite(strided[0])
    assert on.sum() > 50 and np.array_equal(on, np.isfinite(full[0]) & ((np.arange(n) - window // 2) % 4 == 0))
    assert_allclose(full[0][on], strided[0][on], rtol=1e-9)
    assert_allclose(full[1][on], strided[1][on], rtol=1e-9, atol=1e-6)
    assert_allclose(np.nanmedian(full[0]), 1400.0, rtol=5e-3)  # g is the nominal 2800, not the ZOH value
