"""The Luenberger observer trace: exact level on closed-form pulses, its step response, causality."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.cavity import simulate_cavity
from socc.sysid import observer_traces

TS = 1e-6
EXT = 888.0


def _drive():
    return np.r_[np.zeros(20), np.full(750, 24.0), np.full(650, 12.0), np.zeros(400)] + 0j


def test_the_observer_settles_on_the_half_bandwidth_and_detuning_of_a_constant_cavity():
    forward = np.tile(_drive(), (3, 1))
    w12 = np.array([[880.0], [950.0], [1300.0]])
    dw = 2 * np.pi * np.array([[0.0], [80.0], [-300.0]])
    probe = simulate_cavity(forward, w12, dw, EXT, TS)
    trace_w12, trace_dw = observer_traces(probe, forward, TS, EXT)
    settled = slice(600, 1400)
    # noise-free zero-order-hold pulses: the exact prediction makes the truth the fixed point
    assert_allclose(trace_w12[:, settled], np.broadcast_to(w12, (3, 800)), rtol=1e-6)
    assert_allclose(trace_dw[:, settled], np.broadcast_to(dw, (3, 800)), atol=1e-6 * 1300)


def test_step_response_of_the_trace_at_10_khz():
    forward = _drive()[None]
    w12 = np.full(forward.shape, 900.0)
    w12[:, 1000:] = 1000.0    # a quench zone appears at 1000 us
    probe = simulate_cavity(forward, w12, 0.0, EXT, TS)
    trace, _ = observer_traces(probe, forward, TS, EXT, bandwidth_hz=10e3)
    rise = (trace[0, 1000:] - trace[0, 999]) / (1000.0 - trace[0, 999])
    t80 = int(np.argmax(rise >= 0.8))
    assert 30 <= t80 <= 70          # some 50 us to 80 % (documented)
    assert np.all(trace[0, 980:1000] < 901.0)     # causal: nothing before the step
    slow, _ = observer_traces(probe, forward, TS, EXT, bandwidth_hz=2e3)
    rise_slow = (slow[0, 1000:] - slow[0, 999]) / (1000.0 - slow[0, 999])
    assert int(np.argmax(rise_slow >= 0.8)) > 3 * t80  # a lower observer bandwidth is slower


def test_noise_averages_down_and_bad_input_is_refused(rng):
    forward = np.tile(_drive(), (40, 1))
    probe = simulate_cavity(forward, 900.0, 0.0, EXT, TS)
    noisy = probe + 0.024 * (rng.normal(size=probe.shape) + 1j * rng.normal(size=probe.shape))
    trace, _ = observer_traces(noisy, forward, TS, EXT)
    per_pulse = trace[:, 300:1400].mean(axis=1)
    assert abs(per_pulse.mean() - 900.0) < 0.5 and per_pulse.std() < 2.0
    with pytest.raises(ValueError, match="one shape"):
        observer_traces(probe[:, :10], forward, TS, EXT)
    with pytest.raises(ValueError, match="external_half_bandwidth"):
        observer_traces(probe, forward, TS, -1.0)
