"""Close the loop around a small cavity model written here, through socc's public API only."""

import numpy as np

from socc import PulseBatch
from socc.control import SOCCController
from socc.detect import Detector

FS, W12, EXT = 1e6, 900.0, 888.0


def own_cavity_pulse(setpoint, limit, rng, heat):
    """A first-order cavity, forward-Euler at 1 MHz. Above ``limit`` a lossy zone grows during the
    flattop (half bandwidth rising linearly), faster when the wall is still warm."""
    n, fill, flat = 1800, 750, 1400
    forward = np.zeros(n, complex)
    forward[:fill] = setpoint / (2 * (1 - np.exp(-W12 * fill / FS)))
    forward[fill:flat] = setpoint / 2
    excess = max(setpoint / limit - 1 + heat, 0.0)
    w12 = np.full(n, W12)
    w12[fill:] += 4e4 * excess * np.clip((np.arange(n - fill)) / 650, 0, 1)
    v = np.zeros(n, complex)
    for k in range(n - 1):
        v[k + 1] = v[k] + (-w12[k] * v[k] + 2 * EXT * forward[k]) / FS
    noise = 3e-4 * limit
    probe = v + noise * (rng.normal(size=n) + 1j * rng.normal(size=n)) / np.sqrt(2)
    fwd = forward + 1e-3 * limit * (rng.normal(size=n) + 1j * rng.normal(size=n)) / np.sqrt(2)
    return fwd, probe, excess


def test_socc_holds_an_unknown_cavity_at_its_limit():
    rng = np.random.default_rng(42)
    limit, limiter = 24.0, 25.0  # the limiter value is 4 % too high
    reference = [own_cavity_pulse(20.0, limit, rng, 0.0) for _ in range(50)]
    batch = PulseBatch(np.array([r[0] for r in reference]), np.array([r[1] for r in reference]), sample_rate_hz=FS)
    detector = Detector().fit(batch)
    law = SOCCController(20.0, limiter)
    heat, worst, alarms = 0.0, 0.0, 0
    for pulse in range(400):
        forward, probe, excess = own_cavity_pulse(law.setpoint, limit, rng, heat)
        heat = 0.6 * heat + 0.5 * excess  # the wall keeps some heat for the next pulse
        worst = max(worst, excess)
        one = PulseBatch(forward[None], probe[None], sample_rate_hz=FS, pulse_id=[100 + pulse])
        decision = detector.decide(one)
        alarms += int(decision.alarm[0, 0])
        law.update(bool(decision.alarm[0, 0]), valid=decision.status[0, 0] == "ok")
    assert alarms >= 1                       # it found the limit by provoking it
    assert worst < 0.02                      # never more than 2 % above: no breakdown
    assert 0.97 * limit <= law.setpoint <= 1.02 * limit
