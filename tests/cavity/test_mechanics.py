"""Lorentz-force detuning: the static shift K E^2 and the mode dynamics."""

import numpy as np
from numpy.testing import assert_allclose

from socc.cavity import TESLA, MechanicalMode, lorentz_detuning


def test_static_lorentz_shift_is_k_e_squared():
    # a field held constant long enough for every mode to ring down: detuning = K E^2
    e = 25.0
    ts = 2e-5
    n = 150000  # 3 s; the slowest mode (235 Hz, Q 80) rings down with 0.11 s
    detuning = lorentz_detuning(np.full((1, n), e**2), TESLA.mechanical_modes, ts)
    expected = 2 * np.pi * TESLA.lorentz_constant_hz * e**2  # rad/s
    assert_allclose(detuning[0, -1], expected, rtol=1e-6)


def test_single_mode_rings_at_its_frequency():
    mode = MechanicalMode(300.0, 1e4, -1.0)
    ts = 1e-5
    n = 20000
    drive = np.zeros((1, n))
    drive[0, :10] = 1e4  # a short kick
    response = lorentz_detuning(drive, (mode,), ts)[0]
    spectrum = np.abs(np.fft.rfft(response))
    frequency = np.fft.rfftfreq(n, ts)[np.argmax(spectrum)]
    assert abs(frequency - 300.0) < 1.0 / (n * ts) + 1e-9


def test_per_cavity_scale():
    ts = 1e-5
    drive = np.full((2, 2000), 400.0)
    response = lorentz_detuning(drive, TESLA.mechanical_modes, ts, scales=[1.0, 1.2])
    assert_allclose(response[1], 1.2 * response[0], rtol=1e-12)
