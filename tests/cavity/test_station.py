"""The RF station: regulation, decay time constant, quench progression, interlock, faults."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.cavity import Fault, PulseTiming, Station, StationConfig, label_from_q0
from socc.errors import PulseValueError


def quiet_station(n=4, rng=None, **changes):
    rng = np.random.default_rng(7) if rng is None else rng
    settings = dict(microphonics_hz=0.0, drift_hz=0.0, tuner_offset_hz=0.0, quench_limit=np.full(n, 30.0))
    settings.update(changes)
    return Station(StationConfig.tesla(n, rng, **settings), rng)


def test_vector_sum_is_regulated_to_the_set_point():
    station = quiet_station(8)
    setpoint = np.linspace(18, 25, 8)
    for _ in range(3):
        record = station.step(setpoint)
    t = station.config.timing
    flat = slice(t.fill_end + 50, t.flattop_end)
    vector_sum = record.probe[:, flat].mean(axis=0)
    # the PI loop holds the mean field at the mean set point (probe noise 3e-4 of 30 MV/m)
    assert_allclose(np.abs(vector_sum).mean(), setpoint.mean(), rtol=2e-3)
    # the calibrated distribution gives each cavity its own gradient within 1.5 %
    assert_allclose(np.abs(record.probe[:, flat]).mean(axis=1), setpoint, rtol=0.015)


def test_decay_time_constant_recovers_loaded_q():
    station = quiet_station(1, probe_noise=1e-4)
    record = station.step([25.0])
    config, t = station.config, station.config.timing
    decay = slice(t.flattop_end + 2, t.flattop_end + 300)
    time = np.arange(decay.stop - decay.start) * t.sample_time
    slope = np.polyfit(time, np.log(np.abs(record.probe[0, decay])), 1)[0]
    expected = config.cavity.angular_frequency / 2 * (1 / config.external_q[0] + 1 / config.intrinsic_q[0])
    assert abs(-slope / expected - 1) < 5e-3


def test_runs_at_the_controller_sample_rate():
    timing = PulseTiming(sample_rate_hz=9.03e6)
    fast = quiet_station(2, timing=timing, probe_noise=1e-5).step([20.0, 22.0])
    slow = quiet_station(2, probe_noise=1e-5).step([20.0, 22.0])
    k_fast = int(timing.flattop_end - 10)
    k_slow = int(PulseTiming().flattop_end - 10)
    assert fast.probe.shape[1] == timing.n_samples
    assert_allclose(np.abs(fast.probe[:, k_fast]), np.abs(slow.probe[:, k_slow]), rtol=5e-3)


def test_same_seed_same_pulses_and_other_seed_differs():
    a = quiet_station(3, rng=np.random.default_rng(1), microphonics_hz=2.0).step([20, 21, 22])
    b = quiet_station(3, rng=np.random.default_rng(1), microphonics_hz=2.0).step([20, 21, 22])
    c = quiet_station(3, rng=np.random.default_rng(2), microphonics_hz=2.0).step([20, 21, 22])
    assert np.array_equal(a.probe, b.probe) and np.array_equal(a.forward, b.forward)
    assert not np.array_equal(a.probe, c.probe)


def test_labels_follow_the_contract_thresholds():
    q0 = np.array([2e10, 1e9, 9.99e8, 1e8, 9e7, 1e7, 5e6])
    assert label_from_q0(q0).tolist() == [0, 0, 1, 1, 2, 2, 3]


def test_ramp_through_the_limit_heats_quenches_and_trips():
    station = quiet_station(4)
    limit = station.config.quench_limit[0]
    labels = []
    setpoint = np.full(4, 25.0)
    for i in range(200):
        setpoint[0] = 0.99 * limit + 0.0005 * limit * i
        record = station.step(setpoint)
        labels.append(record.label[0])
        if record.label[0] == 4:
            break
    labels = np.array(labels)
    first_hard = int(np.argmax(labels == 3))
    assert labels[first_hard] == 3, "a cavity ramped 10 % over its limit must quench"
    # thermal runaway over several pulses: incipient pulses come before the hard quench
    assert (labels[:first_hard] == 1).sum() >= 2
    # no warning-free jump from nominal far below the limit
    assert np.all(labels[: first_hard - 10] == 0)
    # the interlock takes the cavity out for interlock_pulses, then it returns
    outs = []
    for _ in range(station.config.interlock_pulses + 2):
        outs.append(station.step(np.full(4, 20.0)).label[0])
    assert outs[: station.config.interlock_pulses - 1] == [4] * (station.config.interlock_pulses - 1)
    assert outs[-1] == 0


def test_vector_sum_feedback_drives_the_others_harder_when_one_quenches():
    station = quiet_station(8)
    t = station.config.timing
    setpoint = np.full(8, 25.0)
    nominal = station.step(setpoint)
    setpoint[0] = 1.05 * station.config.quench_limit[0]
    quench = station.step(setpoint)
    assert quench.label[0] == 3
    late = slice(t.flattop_end - 20, t.flattop_end)
    # nobody scripted this: the loop sees the vector sum drop and raises the klystron drive
    ratio = np.abs(quench.forward[1:, late]).mean() / np.abs(nominal.forward[1:, late]).mean()
    assert ratio > 1.05
    assert np.abs(quench.probe[1:, late]).mean() > 1.02 * np.abs(nominal.probe[1:, late]).mean()


@pytest.mark.parametrize("kind", ["klystron-dropout", "detuning-jump", "probe-glitch", "forward-calibration"])
def test_each_fault_is_labelled_and_leaves_its_signature(kind):
    station = quiet_station(4)
    t = station.config.timing
    for _ in range(3):
        before = station.step(np.full(4, 22.0))
    onset = t.fill_time + 0.3 * t.flattop_time
    magnitude = {"detuning-jump": 150.0, "probe-glitch": 0.2, "forward-calibration": 0.1}.get(kind, 0.0)
    cavity = None if kind == "klystron-dropout" else 2
    record = station.step(np.full(4, 22.0), [Fault(kind, cavity, start=onset, magnitude=magnitude)])
    k = t.rf_start + int(round(onset / t.sample_time))
    faulted = slice(None) if cavity is None else cavity
    assert np.all(record.label[faulted] == 5)
    assert np.all(record.fault[faulted] == kind)
    if kind == "klystron-dropout":
        assert np.abs(record.forward[:, k + 5:t.flattop_end]).max() < 0.1
    elif kind == "detuning-jump":
        assert record.detuning_hz[2] - before.detuning_hz[2] > 30  # 150 Hz over the last third
    elif kind == "probe-glitch":
        assert np.abs(record.probe[2, k] - before.probe[2, k]) > 0.15 * 30
    else:
        ratio = np.abs(record.forward[2, t.fill_end + 100]) / np.abs(before.forward[2, t.fill_end + 100])
        assert_allclose(ratio, 1.1, rtol=0.02)
    untouched = [c for c in range(4) if cavity is not None and c != cavity]
    assert np.all(record.label[untouched] == 0)


def test_rf_off_pulse_is_label_4():
    record = quiet_station(2).step([20.0, 20.0], rf_on=False)
    assert record.label.tolist() == [4, 4]
    assert np.abs(record.forward).max() < 0.1


def test_bad_configuration_is_refused_with_the_name():
    with pytest.raises(PulseValueError, match="n_cavities"):
        StationConfig.tesla(0)
    with pytest.raises(PulseValueError, match="quench_limit"):
        StationConfig.tesla(2, quench_limit=[-1.0, 20.0])
    with pytest.raises(PulseValueError, match="setpoint has shape"):
        quiet_station(2).step([20.0])
    with pytest.raises(PulseValueError, match="rng"):
        Station(StationConfig.tesla(2), rng=3)
    with pytest.raises(PulseValueError, match="unknown fault"):
        Fault("earthquake", 0)


def test_a_vector_sum_station_shares_its_one_set_point_by_its_fixed_distribution():
    rng = np.random.default_rng(21)
    config = StationConfig.tesla(8, rng, station_type="vector-sum", microphonics_hz=0.0, drift_hz=0.0,
                                 tuner_offset_hz=0.0)
    station = Station(config, rng)
    assert config.vector_sum and config.station_type == "vector-sum"
    assert_allclose(config.power_ratio.mean(), 1.0)
    # the distribution follows the cavities' limits within its 5 % set-up error (field ~ sqrt(power))
    field_ratio = np.sqrt(config.power_ratio)
    assert np.all(np.abs(field_ratio / (config.quench_limit / config.quench_limit.mean()) - 1) < 0.12)
    for _ in range(4):
        record = station.step(20.0)
    t = config.timing
    flat = np.abs(record.probe[:, t.fill_end + 50:t.flattop_end])
    # the vector sum (mean of the cavities) is held at the set point
    assert_allclose(flat.mean(axis=0).mean(), 20.0, rtol=2e-3)
    # steady state on resonance: share_c = sqrt(p_c Qext_c / Qext0) / (1 + Qext_c/Q0_c), normalised
    share = np.sqrt(config.power_ratio * config.external_q / config.cavity.external_q) / (
        1 + config.external_q / config.intrinsic_q)
    assert_allclose(station.field_share(), share / share.mean(), rtol=1e-12)
    assert_allclose(flat.mean(axis=1) / 20.0, station.field_share(), rtol=0.02)
    assert record.station_setpoint == 20.0
    assert_allclose(record.setpoint, 20.0 * station.field_share(), rtol=1e-12)   # each cavity's expected field
    with pytest.raises(PulseValueError, match="a vector-sum station takes one set point"):
        station.step(np.full(8, 20.0))
    with pytest.raises(PulseValueError, match="power_ratio needs 8 positive"):
        StationConfig.tesla(8, rng, power_ratio=np.r_[np.ones(7), -1.0])


def test_noise_table_is_the_normal_quantile():
    from scipy.special import ndtri

    from socc.cavity.noise import TABLE

    levels = TABLE.size
    quantiles = ndtri((np.arange(levels) + 0.5) / levels)
    assert_allclose(TABLE, quantiles / quantiles.std(), rtol=1e-14, atol=1e-15)
    assert TABLE.std() == pytest.approx(1.0, abs=1e-15) and abs(TABLE.mean()) < 1e-15
