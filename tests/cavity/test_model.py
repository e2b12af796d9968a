"""The baseband model against closed-form solutions (fill, decay, steady state, eq. 1)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from socc.cavity import (
    TESLA,
    decay_response,
    fill_response,
    half_bandwidth,
    simulate_cavity,
    state_space,
    steady_state,
)

TS = 1e-6
W12EXT = TESLA.external_half_bandwidth


def test_tesla_preset_matches_xfel_numbers():
    # 141 Hz half bandwidth at Qext 4.6e6; R/Q 1036 ohm; 1.3 GHz
    assert_allclose(W12EXT / (2 * np.pi), 141.3, atol=0.1)
    assert TESLA.r_over_q == 1036.0 and TESLA.f0_hz == 1.3e9
    assert_allclose(TESLA.lorentz_constant_hz, -1.0)


@pytest.mark.parametrize("q0, expected_hz", [(1e8, 148.0), (1e7, 206.0), (1e10, 141.3)])
def test_eq1_half_bandwidth_of_a_quenching_cavity(q0, expected_hz):
    # paper eq. (1): 1/QL = 1/Qext + 1/Q0; the issue quotes "about 148 Hz" and "about 206 Hz"
    assert_allclose(half_bandwidth(1.3e9, 4.6e6, q0) / (2 * np.pi), expected_hz, atol=0.5)


def test_fill_on_resonance_is_exact():
    t = np.arange(800) * TS
    forward = np.full(800, 12.0 + 0j)
    w12 = half_bandwidth(1.3e9, 4.6e6, 1e10)
    field = simulate_cavity(forward, w12, 0.0, W12EXT, TS)
    # ZOH of a constant drive is exact: agreement to rounding
    assert_allclose(field, fill_response(t, 12.0, w12, W12EXT), rtol=1e-10, atol=1e-12)
    # and with Q0 >> Qext this is V = 2F (1 - exp(-w12 t)): to Qext/Q0 = 5e-4 at Q0 = 1e10,
    # to 1e-7 at Q0 = 1e14
    assert_allclose(np.abs(field), 2 * 12.0 * (1 - np.exp(-w12 * t)), rtol=6e-4)
    w12 = half_bandwidth(1.3e9, 4.6e6, 1e14)
    field = simulate_cavity(forward, w12, 0.0, W12EXT, TS)
    assert_allclose(np.abs(field), 2 * 12.0 * (1 - np.exp(-w12 * t)), rtol=1e-7, atol=1e-12)


def test_free_decay_with_detuning():
    w12, dw = 900.0, 2 * np.pi * 50
    t = np.arange(400) * TS
    field = simulate_cavity(np.zeros(400, complex), w12, dw, W12EXT, TS, initial=20.0)
    assert_allclose(field, decay_response(t, 20.0, w12, dw), rtol=1e-10)


@pytest.mark.parametrize("detuning_hz", [0.0, 100.0, -300.0])
def test_steady_detuned_amplitude(detuning_hz):
    dw = 2 * np.pi * detuning_hz
    w12 = TESLA.half_bandwidth
    field = simulate_cavity(np.full(20000, 10.0 + 0j), w12, dw, W12EXT, TS)
    expected = 2 * 10.0 * W12EXT / np.sqrt(w12**2 + dw**2)
    # 20 ms = 18 time constants: the transient is below 1e-7
    assert_allclose(np.abs(field[-1]), expected, rtol=1e-7)
    assert_allclose(field[-1], steady_state(10.0, w12, dw, W12EXT), rtol=1e-7)


def test_time_varying_zoh_matches_an_ode_solver():
    # a slow, obvious reference: the ODE with piecewise-constant coefficients, solved tightly
    n = 300
    rng = np.random.default_rng(3)
    forward = 10 * np.exp(1j * np.linspace(0, 1, n)) + rng.normal(size=n)
    w12 = 900 + 300 * np.linspace(0, 1, n) ** 2
    dw = 2 * np.pi * 400 * np.sin(np.linspace(0, 3, n))
    field = simulate_cavity(forward, w12, dw, W12EXT, TS, initial=1.0 + 1j)

    def rhs(t, y):
        k = min(int(t / TS), n - 1)
        v = y[0] + 1j * y[1]
        d = (-w12[k] + 1j * dw[k]) * v + 2 * W12EXT * forward[k]
        return [d.real, d.imag]

    v = [1.0, 1.0]
    ref = [1.0 + 1j]
    for k in range(n - 1):
        sol = solve_ivp(rhs, (k * TS, (k + 1) * TS - 1e-15), v, rtol=1e-12, atol=1e-12)
        v = sol.y[:, -1]
        ref.append(v[0] + 1j * v[1])
    assert_allclose(field, np.array(ref), rtol=1e-8, atol=1e-9)


def test_batched_simulation_equals_one_by_one():
    rng = np.random.default_rng(4)
    forward = rng.normal(size=(3, 2, 100)) + 1j * rng.normal(size=(3, 2, 100))
    w12 = rng.uniform(800, 1000, size=(3, 2, 1))
    together = simulate_cavity(forward, w12, 50.0, W12EXT, TS)
    for i in range(3):
        for j in range(2):
            single = simulate_cavity(forward[i, j], w12[i, j, 0], 50.0, W12EXT, TS)
            assert_allclose(together[i, j], single, rtol=0, atol=0)


def test_state_space_eigenvalues_are_minus_w12_plus_minus_j_dw():
    A, B, C, D = state_space([900.0, 1000.0], [100.0, -200.0])
    eig = np.sort_complex(np.linalg.eigvals(A[1]))
    assert_allclose(eig, [-1000 - 200j, -1000 + 200j])
    # the paper's B = w12 I; socc's convention B = 2 w12ext I
    assert_allclose(B[0], 900 * np.eye(2))
    _, B2, _, _ = state_space(900.0, 0.0, external_half_bandwidth=W12EXT)
    assert_allclose(B2, 2 * W12EXT * np.eye(2))
    assert_allclose(C[0], np.eye(2)) and assert_allclose(D, 0)
