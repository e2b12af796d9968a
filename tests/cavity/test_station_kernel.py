"""The compiled station kernel against its plain transcription (tests/cavity/_reference_station.py):
the same pulses, outputs and carried state (mechanical modes, wall heat) equal to rounding,
through the cases that take its other branches: a quench with a warm wall, beam loading,
slow sampling (the exact exponential instead of the series) and a probe glitch."""

import numpy as np
import pytest

import socc.cavity.station as station_module
from socc.cavity import Fault, PulseTiming, Station, StationConfig

from _reference_station import station_pulse as reference_pulse

MODE_STATE, WALL_HEAT = 18, 29  # arguments the kernel changes in place


def _captured_pulses(monkeypatch, station, steps):
    calls = []
    kernel = station_module.station_pulse

    def capture(*args):
        calls.append([a.copy() if isinstance(a, np.ndarray) else a for a in args])
        result = kernel(*args)
        calls[-1].append((result, args[MODE_STATE].copy(), args[WALL_HEAT].copy()))
        return result

    monkeypatch.setattr(station_module, "station_pulse", capture)
    for step in steps:
        step(station)
    return calls


def _station(n=4, sample_rate_hz=1e6, **changes):
    rng = np.random.default_rng(11)
    config = StationConfig.tesla(n, rng, timing=PulseTiming(sample_rate_hz=sample_rate_hz),
                                 quench_limit=np.full(n, 30.0), **changes)
    return Station(config, rng)


CASES = {
    "nominal": (dict(), [lambda s: s.step(np.full(4, 24.0))] * 2),
    "quench and warm wall": (dict(), [lambda s: s.step(np.array([24.0, 33.0, 24.0, 31.0]))] * 3),
    "beam": (dict(), [lambda s: s.step(np.full(4, 24.0), beam=5.0)] * 2),
    "slow sampling": (dict(sample_rate_hz=1e5), [lambda s: s.step(np.full(4, 24.0))] * 2),
    # |a Ts| ~ 0.2, where the series would be off by 1e-9 per step: the exponential's branch
    "slow sampling, large detuning": (dict(sample_rate_hz=1e5, tuner_offset_hz=3000.0),
                                      [lambda s: s.step(np.full(4, 20.0))]),
    "probe glitch": (dict(), [lambda s: s.step(np.full(4, 24.0), [Fault("probe-glitch", 2, start=3e-4,
                                                                          magnitude=0.2)])]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_kernel_equals_its_transcription(monkeypatch, case):
    changes, steps = CASES[case]
    calls = _captured_pulses(monkeypatch, _station(**changes), steps)
    assert len(calls) == len(steps)
    zones = []
    for call in calls:
        (compiled, modes_after, heat_after) = call.pop()
        args = [a.copy() if isinstance(a, np.ndarray) else a for a in call]
        expected = reference_pulse(*args)
        for got, want in zip(compiled, expected):
            scale = max(float(np.max(np.abs(want))), 1e-30)
            assert np.max(np.abs(np.asarray(got) - np.asarray(want))) <= 1e-11 * scale, case
        np.testing.assert_allclose(modes_after, args[MODE_STATE], rtol=1e-11, atol=1e-12 * np.abs(modes_after).max())
        np.testing.assert_allclose(heat_after, args[WALL_HEAT], rtol=1e-11, atol=0)
        zones.append(compiled[-1])
    if case == "quench and warm wall":
        assert np.any(heat_after > 0) and np.any(np.array(zones) > 1e-3)  # the quench branch ran
