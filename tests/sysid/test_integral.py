"""integral_fit: the energy balance in integral form, against closed-form pulses and its bound."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.errors import IdentificationError
from socc.sysid import integral_fit, physics_fit
from socc.sysid.physics import beam_constant

TS, N, FILL, FLAT = 1e-6, 1800, 700, 1350
LAM = -2 * np.pi * 141 + 1j * 2 * np.pi * 40
G = 2 * 2 * np.pi * 141 * 0.998


def pulse(lam=LAM, g=G, swing=0.0, current=0.0, h=None):
    """The exact zero-order-hold pulse of dV/dt = lambda(t) V + g F - h I (fill, flattop, decay)."""
    forward = np.zeros(N, complex)
    forward[:FILL] = 23.0 / (2 * (1 - np.exp(lam.real * FILL * TS)))
    forward[FILL:FLAT] = 23.0 / 2 * (1 + beam_constant() * current / (g * 23.0 / 2))
    beam = np.zeros(N)
    beam[FILL + 30:FLAT - 20] = current
    h = beam_constant() + 0j if h is None else h
    v = np.zeros(N, complex)
    for k in range(N - 1):
        step = lam + 1j * swing * k / N       # a detuning that moves within the pulse
        p, q = np.exp(step * TS), (np.exp(step * TS) - 1) / step
        v[k + 1] = p * v[k] + q * (g * forward[k] - h * beam[k])
    return forward, v, beam


def test_noise_free_pulses_give_the_half_bandwidth_and_detuning_to_1e_7():
    forward, probe, _ = pulse()
    result = integral_fit(probe, forward, TS, G)
    assert_allclose(result["half_bandwidth"], -LAM.real, rtol=1e-7)
    assert_allclose(result["detuning"], LAM.imag, rtol=1e-5)
    assert result["samples_used"] > 1500


def test_a_lorentz_force_swing_does_not_bias_the_half_bandwidth():
    forward, probe, _ = pulse(swing=2 * np.pi * 400)
    assert_allclose(integral_fit(probe, forward, TS, G)["half_bandwidth"], -LAM.real, rtol=1e-6)


def test_the_beam_as_a_known_input():
    forward, probe, beam = pulse(current=5.0)
    known = integral_fit(probe, forward, TS, G, beam=beam, beam_gain=beam_constant() + 0j)
    blind = integral_fit(probe, forward, TS, G)
    assert_allclose(known["half_bandwidth"], -LAM.real, rtol=1e-6)
    assert abs(blind["half_bandwidth"] + LAM.real) > 2 * np.pi * 10


def test_spread_ten_times_below_physics_and_within_3x_of_the_cramer_rao_bound():
    """Probe noise 1e-3 of the flattop (complex, E|n|^2 = sigma^2): the bound for w12 with the
    drive known is sigma^2 / 2 / sum |dV/dw12|^2 (the inverse Fisher information over w12 and
    dw). The energy form gives up the information the detuning carries (that is what makes it
    blind to a detuning swing): 2.4x the bound, measured, against physics' 60x."""
    forward, probe, _ = pulse()
    eps = 1e-3
    jac = np.stack([(pulse(LAM - eps)[1] - probe) / eps, (pulse(LAM + 1j * eps)[1] - probe) / eps], axis=1)
    sigma = 1e-3 * 23.0
    bound = np.sqrt(np.linalg.inv((2 / sigma**2) * np.real(jac.conj().T @ jac))[0, 0])
    rng = np.random.default_rng(5)
    noisy = probe + sigma * (rng.normal(size=(600, N)) + 1j * rng.normal(size=(600, N))) / np.sqrt(2)
    ours = np.std(integral_fit(noisy, np.broadcast_to(forward, noisy.shape), TS, G)["half_bandwidth"])
    theirs = np.std(physics_fit(noisy, np.broadcast_to(forward, noisy.shape), TS)["half_bandwidth"])
    assert bound < ours < 3.0 * bound
    assert ours < 0.1 * theirs
    assert ours / (2 * np.pi) < 0.05      # Hz: the target, here at 1e-3 noise


def test_bad_inputs_are_named_and_silent_pulses_are_nan():
    forward, probe, _ = pulse()
    with pytest.raises(ValueError, match="drive_gain"):
        integral_fit(probe, forward, TS, np.nan)
    with pytest.raises(IdentificationError, match="drive_gain"):
        integral_fit(np.stack([probe, probe]), np.stack([forward, forward]), TS, [G, G, G])
    with pytest.raises(ValueError, match="threshold"):
        integral_fit(probe, forward, TS, G, threshold=1.5)
    silent = integral_fit(np.zeros(N, complex), forward, TS, G)
    assert np.isnan(silent["half_bandwidth"]) and silent["samples_used"] == 0
