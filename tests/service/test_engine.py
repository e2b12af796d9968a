"""StationEngine: learning, the modes, and the safety rules of the contract (pure, no EPICS)."""

import numpy as np
import pytest

from socc.cavity import Station, StationConfig
from socc.service.assembly import AssembledPulse
from socc.service.config import ServiceConfig
from socc.service.engine import StationEngine


@pytest.fixture(scope="module")
def station_pulses():
    rng = np.random.default_rng(11)
    config = StationConfig.tesla(3, rng, names=("C1", "C2", "C3"))
    station = Station(config, rng)
    records = [station.step(0.85 * config.quench_limit) for _ in range(40)]
    return config, records


def _assembled(pulse_id, record, present=None):
    parts = {}
    for c in range(record.probe.shape[0]):
        for name, wave in (("probe", record.probe), ("forward", record.forward), ("reflected", record.reflected)):
            parts[(name, 0, c)], parts[(name, 1, c)] = wave[c].real.copy(), wave[c].imag.copy()
    present = np.ones(record.probe.shape[0], bool) if present is None else np.asarray(present)
    return AssembledPulse(pulse_id, 1.7e9 + pulse_id / 10, parts, present, 0.0, 0.0)


def _engine(config, mode="control", **changes):
    service = ServiceConfig(cavities=config.names, limits=dict(zip(config.names, config.quench_limit)),
                            detector={"reference_pulses": 10}, **changes)
    engine = StationEngine(service, 1e6, mode=mode)
    for c in range(config.n_cavities):
        engine.set_readback(c, 0.85 * config.quench_limit[c])
    return engine


def test_learning_then_running_with_writes_only_in_control(station_pulses):
    config, records = station_pulses
    for mode in ("monitor", "advise", "control"):
        engine = _engine(config, mode)
        results = [engine.on_pulse(_assembled(k, r), now=k * 0.1) for k, r in enumerate(records[:20])]
        assert all(r.state == "learning" and (r.status == "reference").all() for r in results[:10])
        assert results[-1].state == "running" and (results[-1].status == "ok").all()
        writes = sum(len(r.writes) for r in results)
        assert (writes > 0) == (mode == "control")
        assert np.isnan(results[-1].setpoint).all() == (mode == "monitor")


def test_writes_respect_hard_max_rise_limit_and_status(station_pulses):
    config, records = station_pulses
    engine = _engine(config, rise_limit=0.02, hard_max={config.names[0]: 0.855 * config.quench_limit[0]})
    for k, r in enumerate(records[:10]):
        engine.on_pulse(_assembled(k, r), now=k * 0.1)
    for k, r in enumerate(records[10:30], start=10):
        present = [True, True, k % 3 != 0]  # cavity 3 misses a waveform every third pulse
        result = engine.on_pulse(_assembled(k, r, present), now=k * 0.1)
        for c, value in result.writes.items():
            assert value <= engine.config.hard_max_of(config.names[c]) + 1e-12
            assert value <= engine.readback[c] + 0.02 + 1e-12
            assert result.status[c] == "ok"
        if not present[2]:
            assert 2 not in result.writes and result.status[2] == "missing"
        for c, value in result.writes.items():
            engine.set_readback(c, value)  # the station applies what was written
    assert engine.readback[0] <= 0.855 * config.quench_limit[0] + 1e-12


def test_stale_data_mean_holding_and_no_writes(station_pulses):
    config, records = station_pulses
    engine = _engine(config, stale_s=1.0)
    for k, r in enumerate(records[:12]):
        engine.on_pulse(_assembled(k, r), now=k * 0.1)
    assert engine.on_tick(1.15 + 0.5) == "running"
    assert engine.on_tick(1.1 + 1.01) == "holding"
    incomplete = engine.on_pulse(_assembled(12, records[12], [True, False, True]), now=2.2)
    assert incomplete.writes == {} and engine.state == "holding"
    fresh = engine.on_pulse(_assembled(13, records[13]), now=2.3)
    assert engine.state == "running" and fresh.state == "running"


def test_a_refused_write_is_not_retried_blindly(station_pulses):
    config, records = station_pulses
    engine = _engine(config)
    for k, r in enumerate(records[:11]):
        engine.on_pulse(_assembled(k, r), now=k * 0.1)
    engine.refused(0)
    quiet = [engine.on_pulse(_assembled(k, r), now=k * 0.1) for k, r in enumerate(records[11:20], start=11)]
    assert all(0 not in q.writes for q in quiet)
    assert any(1 in q.writes for q in quiet)


def test_an_operator_move_is_followed_by_the_law(station_pulses):
    config, records = station_pulses
    engine = _engine(config)
    for k, r in enumerate(records[:12]):
        result = engine.on_pulse(_assembled(k, r), now=k * 0.1)
        for c, value in result.writes.items():
            engine.set_readback(c, value)  # the station applies socc's writes
    engine.set_readback(1, 0.7 * config.quench_limit[1])  # then an operator lowers C2
    result = engine.on_pulse(_assembled(12, records[12]), now=1.2)
    assert abs(result.setpoint[1] - 0.7 * config.quench_limit[1]) < 0.2
    assert any("outside the law" in a.reason for a in engine.laws[1].audit)


def test_advise_and_control_need_limits(station_pulses):
    config, _ = station_pulses
    service = ServiceConfig(cavities=config.names)
    with pytest.raises(ValueError, match="tested limit"):
        StationEngine(service, 1e6, mode="control")
    with pytest.raises(ValueError, match="unknown mode"):
        StationEngine(service, 1e6).set_mode("autopilot")


def test_beam_the_station_does_not_publish_holds_the_set_points(station_pulses):
    """Beam-loaded pulses without {P}BEAM:CURRENT are judged on the decay alone: no alarm
    storm, and the law holds (nothing raised while socc cannot see the whole drive)."""
    config, records = station_pulses
    rng = np.random.default_rng(12)
    station = Station(config, rng)
    learning = [station.step(0.85 * config.quench_limit) for _ in range(10)]
    loaded = [station.step(0.85 * config.quench_limit, beam=4.5) for _ in range(15)]
    engine = _engine(config)
    for k, r in enumerate(learning):
        engine.on_pulse(_assembled(k, r), now=k * 0.1)
    results = [engine.on_pulse(_assembled(k, r), now=k * 0.1) for k, r in enumerate(loaded, start=10)]
    assert engine.unrecorded_beam > 0
    assert all(r.unsure.all() and (r.status == "ok").all() and not r.alarm.any() for r in results)
    assert all(value <= engine.readback[c] + 1e-12 for r in results for c, value in r.writes.items())


def test_a_vector_sum_engine_writes_the_station_set_point_only_when_every_cavity_is_judged():
    rng = np.random.default_rng(12)
    config = StationConfig.tesla(3, rng, names=("C1", "C2", "C3"), station_type="vector-sum")
    station = Station(config, rng)
    start = 0.85 * float(np.min(config.quench_limit / station.field_share()))
    records = [station.step(start) for _ in range(40)]
    service = ServiceConfig(cavities=config.names, limits=dict(zip(config.names, config.quench_limit)),
                            detector={"reference_pulses": 10}, rise_limit=0.05, station_type="vector-sum")
    engine = StationEngine(service, 1e6, mode="control", vector_sum=True)
    engine.set_station_readback(start)
    results = []
    for k, record in enumerate(records):
        present = [True, True, not 20 <= k < 25]   # C3's waveforms are missing for five pulses
        result = engine.on_pulse(_assembled(k, record, present), now=k * 0.1)
        if result.station_write is not None:
            engine.set_station_readback(result.station_write)   # the station applies it
        results.append(result)
    assert all(not r.writes for r in results)                   # never a per-cavity write
    written = [(k, r.station_write) for k, r in enumerate(results) if r.station_write is not None]
    assert written and all(not 20 <= k < 25 for k, _ in written)    # none while C3 cannot be judged
    values = [start] + [v for _, v in written]
    assert np.all(np.diff(values) <= 0.05 + 1e-12) and values[-1] > start
    last = results[-1]
    assert np.isfinite(last.station_setpoint)
    assert np.allclose(last.setpoint / last.station_setpoint, station.field_share(), rtol=0.03)
