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


def _zoh(lam, forward, v0=0j, first=0):
    """The exact pulse of dV/dt = lambda V + G F from V[first] = v0 (the drive held fixed)."""
    v = np.zeros(N, complex)
    v[first] = v0
    p, q = np.exp(lam * TS), (np.exp(lam * TS) - 1) / lam
    for k in range(first, N - 1):
        v[k + 1] = p * v[k] + q * G * forward[k]
    return v


def _bound(columns, sigma):
    """sqrt of the (0, 0) element of the inverse Fisher information, complex noise E|n|^2 = sigma^2."""
    J = np.stack(columns, axis=1)
    return np.sqrt(np.linalg.inv((2 / sigma**2) * np.real(J.conj().T @ J))[0, 0])


def test_spread_ten_times_below_physics_and_at_the_cramer_rao_bound_of_its_model():
    """Probe noise 1e-3 of the flattop. Two Cramer-Rao bounds for w12, the drive known (docs/methods.md):
    everything known (w12, dw free; the cavity empty at the RF start), and the estimator's model
    (the field at its first usable sample, 5 % of the peak, unknown: it fits that offset; samples
    from there on). The second is some 20 % above the first (what the first samples of the fill
    say); the estimator is at the second and 1.22x the first. (With the detuning free on every
    sample instead of constant, the first bound moves by 0.3 %: the phase says nothing about w12.)"""
    forward, probe, _ = pulse()
    eps, sigma = 1e-3, 1e-3 * 23.0
    d_w12, d_dw = (_zoh(LAM - eps, forward) - probe) / eps, (_zoh(LAM + 1j * eps, forward) - probe) / eps
    full = _bound([d_w12, d_dw], sigma)
    first = int(np.flatnonzero(np.abs(probe) > 0.05 * np.abs(probe).max())[0])
    carried = np.where(np.arange(N) >= first, np.exp(LAM * TS) ** np.clip(np.arange(N) - first, 0, None), 0)
    window = slice(first, N)
    model = _bound([(d_w12 - carried * d_w12[first])[window], (d_dw - carried * d_dw[first])[window],
                    carried[window], 1j * carried[window]], sigma)
    assert_allclose(_zoh(LAM, forward, probe[first], first)[window], probe[window], rtol=1e-9)  # the model holds
    rng = np.random.default_rng(5)
    noisy = probe + sigma * (rng.normal(size=(1500, N)) + 1j * rng.normal(size=(1500, N))) / np.sqrt(2)
    ours = np.std(integral_fit(noisy, np.broadcast_to(forward, noisy.shape), TS, G)["half_bandwidth"])
    theirs = np.std(physics_fit(noisy, np.broadcast_to(forward, noisy.shape), TS)["half_bandwidth"])
    assert 1.1 * full < model < 1.3 * full
    assert 0.95 * model < ours < 1.05 * model        # at the bound of its model (1500 pulses: +-2 %)
    assert ours < 1.3 * full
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
