"""Beam loading and couplers: closed-form steady states, compensation, coupler motion and heating."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.cavity import Station, StationConfig
from socc.cavity.couplers import CouplerParameters, Couplers
from socc.errors import PulseValueError
from socc.sysid.physics import beam_constant


def quiet_station(n=1, **changes):
    rng = np.random.default_rng(11)
    settings = dict(microphonics_hz=0.0, drift_hz=0.0, tuner_offset_hz=0.0, quench_limit=np.full(n, 35.0),
                    lorentz_scale=np.zeros(n), probe_noise=1e-5, forward_noise=1e-5, reflected_noise=1e-5)
    settings.update(changes)
    config = StationConfig.tesla(n, rng, **{k: v for k, v in settings.items() if k != "lorentz_scale"})
    config = StationConfig(**{**config.__dict__, "lorentz_scale": settings["lorentz_scale"]})
    return Station(config, rng)


def test_beam_constant_is_omega_r_over_q_over_two_l():
    # TESLA: w0 (R/Q) / (2 L) = 2 pi 1.3 GHz x 1036 ohm / 2.076 m, in (MV/m)/s per mA
    assert_allclose(beam_constant(), 2 * np.pi * 1.3e9 * 1036 / (2 * 1.038) * 1e-9, rtol=1e-12)
    assert_allclose(beam_constant(), 4076.2, rtol=1e-4)


@pytest.mark.parametrize("current", [1.0, 5.0])
def test_beam_loaded_forward_wave_is_the_closed_form(current):
    """On resonance, in steady state: 2 w_ext F = w12 V + k_b I, i.e. the forward wave grows by
    (R/Q) Q_L I / (2 L) over its unloaded V w12 / (2 w_ext); the loop holds V at its set point."""
    station = quiet_station(1)
    setpoint = 23.0
    for _ in range(2):
        record = station.step([setpoint], beam=current)
    t = station.config.timing
    beam = record.beam_current > 0
    last = np.flatnonzero(beam)[-1]
    steady = slice(last - 100, last)                       # the end of the bunch train
    w0 = station.config.cavity.angular_frequency
    ext = w0 / (2 * station.couplers.external_q[0])
    w12 = ext + w0 / (2 * station.config.intrinsic_q[0])
    field = np.abs(record.probe[0, steady]).mean()
    forward = np.abs(record.forward[0, steady]).mean()
    assert_allclose(field, setpoint, rtol=2e-3)           # the loop holds the field under beam
    expected = (w12 * field + station.beam_constant * current) / (2 * ext)
    assert_allclose(forward, expected, rtol=2e-3)
    # the textbook form: F = V/2 (w12/w_ext) (1 + (R/Q) Q_L I / (V L))
    cavity = station.config.cavity
    q_loaded = w0 / (2 * w12)
    loading = cavity.r_over_q * q_loaded * current * 1e-3 / (field * 1e6 * cavity.active_length)
    assert_allclose(forward, field / 2 * w12 / ext * (1 + loading), rtol=2e-3)
    # the reflected wave V - F (forward-normalised units): it vanishes at the matched current
    # I = (2 w_ext - w12) V / k_b, about 5 mA at 23 MV/m for Qext = 4.6e6
    reflected = np.abs(record.reflected[0, steady]).mean()
    matched = (2 * ext - w12) * field / station.beam_constant
    assert_allclose(reflected, abs(field - expected), rtol=2e-2, atol=0.02)
    assert 4.0 < matched < 6.0
    # without beam, the unloaded forward wave at the same place
    unloaded = station.step([setpoint])
    assert_allclose(np.abs(unloaded.forward[0, steady]).mean(), w12 * setpoint / (2 * ext), rtol=2e-3)
    assert t.fill_end < steady.start


def test_feed_forward_compensation_keeps_the_field_when_the_beam_arrives():
    def worst_drop(compensation):
        station = quiet_station(1, beam_compensation=compensation, proportional_gain=2.0, integral_gain=0.0)
        record = station.step([23.0], beam=5.0)
        beam = record.beam_current > 0
        return float(np.max(23.0 - np.abs(record.probe[0, beam])))

    without, with_ff = worst_drop(0.0), worst_drop(1.0)
    assert without > 0.5          # a 5 mA train takes MV/m off a weakly regulated field
    assert with_ff < 0.1 * without


def test_beam_waveform_is_the_bunch_train_in_the_flattop():
    station = quiet_station(1)
    t = station.config.timing
    wave = station.beam_waveform(3.0)
    on = np.flatnonzero(wave)
    assert np.all(wave[on] == 3.0) and on[0] >= t.fill_end and on[-1] < t.flattop_end
    assert_allclose(on.size, round(station.config.beam_length * t.sample_rate_hz), atol=1)
    with pytest.raises(PulseValueError, match="samples"):
        station.beam_waveform(np.ones(10))
    with pytest.raises(PulseValueError, match=">= 0 mA"):
        station.beam_waveform(-1.0)


def test_a_pulse_without_beam_records_none_and_the_coupler_q():
    record = quiet_station(2).step([20.0, 20.0])
    assert record.beam_current is None
    assert record.external_q.shape == (2,)


def test_coupler_moves_at_its_rate_and_takes_up_backlash_on_reversal():
    couplers = Couplers([4.6e6], CouplerParameters(rate=0.02, backlash=0.002))
    couplers.move(0, 4.6e6 * np.exp(0.05))     # 5 % in log: 2.5 s at 2 %/s
    for _ in range(10):
        couplers.advance(0.1)
    assert_allclose(np.log(couplers.external_q[0] / 4.6e6), 0.02, rtol=1e-9)
    for _ in range(20):
        couplers.advance(0.1)
    assert_allclose(couplers.external_q[0], 4.6e6 * np.exp(0.05), rtol=1e-12)
    couplers.move(0, 4.6e6)                    # back: the first 0.002 is backlash
    couplers.advance(0.1)
    assert_allclose(np.log(couplers.external_q[0] / 4.6e6), 0.05 - (0.002 - 0.002), rtol=1e-9)
    couplers.advance(0.1)
    assert_allclose(np.log(couplers.external_q[0] / 4.6e6), 0.05 - 0.002, rtol=1e-9)


def test_coupler_heating_drift_is_the_first_order_closed_form():
    p = CouplerParameters(drift_per_hour=0.01, drift_time=3600.0)
    couplers = Couplers([5e6], p)
    for _ in range(36000):        # one hour in 0.1 s steps
        couplers.advance(0.1)
    expected = 0.01 * (1 - np.exp(-1.0))   # rate tau (1 - e^(-t/tau)), tau = 1 h
    assert_allclose(couplers.external_q[0] / 5e6 - 1, expected, rtol=1e-3)


def test_coupler_parameters_are_checked():
    with pytest.raises(PulseValueError, match="q_range"):
        CouplerParameters(q_range=(1e7, 1e6))
    with pytest.raises(PulseValueError, match="rate"):
        CouplerParameters(rate=0.0)
    with pytest.raises(PulseValueError, match="external_q"):
        Couplers([4e6]).move(0, -1.0)


def test_a_coupler_move_changes_the_decay_time_constant():
    station = quiet_station(1)
    before = station.step([20.0]).external_q[0]
    station.couplers.move(0, before * 1.05)
    for _ in range(40):   # 4 s at 10 Hz: the motor got there
        record = station.step([20.0])
    assert_allclose(record.external_q[0], before * 1.05, rtol=1e-9)
    t = station.config.timing
    decay = slice(t.flattop_end + 2, t.flattop_end + 300)
    time = np.arange(decay.stop - decay.start) * t.sample_time
    slope = -np.polyfit(time, np.log(np.abs(record.probe[0, decay])), 1)[0]
    w0 = station.config.cavity.angular_frequency
    assert_allclose(slope, w0 / 2 * (1 / record.external_q[0] + 1 / station.config.intrinsic_q[0]), rtol=3e-3)
