"""Named simulation scenarios and the pulse-by-pulse simulation loop.

A scenario decides, before each pulse, the set point of every cavity, the faults to
inject and whether RF is on; after each pulse it sees the result (for instance a cavity
taken out by the interlock), so it can react like an operator would.

=============  ===========================================================================
name           what happens
=============  ===========================================================================
nominal        every cavity at 80-90 % of its quench limit; microphonics and drift only
quench-ramp    after 60 nominal pulses (a detector's reference), half of the cavities
               ramp their gradient slowly through their limit
               (incipient, soft, hard quench, interlock, return lower, again); some ramps
               back off by themselves after heating (incipient episodes)
faults         nominal operation with non-quench faults on about 8 % of the pulses
mixed          quench ramps, faults, set-point changes of +/-20 %, tuner offsets to +/-50 Hz
=============  ===========================================================================
"""

from __future__ import annotations

import numpy as np

from ..errors import PulseValueError
from ..pulses import PulseBatch
from ..truth import Truth
from .faults import random_fault
from .station import PulseRecord, Station, StationConfig

__all__ = ["Scenario", "SCENARIOS", "make_scenario", "Truth", "simulate", "records_to_batch"]


class Scenario:
    """Base scenario: constant set points at ``fraction`` of each cavity's limit."""

    name = "nominal"

    def __init__(self, config: StationConfig, rng: np.random.Generator, *, fraction=(0.8, 0.9),
                 fault_rate: float = 0.0, setpoint_changes: bool = False):
        self.config = config
        self.rng = rng
        n = config.n_cavities
        self.base = config.quench_limit * rng.uniform(*fraction, n)
        self.setpoint = self.base.copy()
        self.fault_rate = float(fault_rate)
        self.setpoint_changes = setpoint_changes

    def plan(self, index: int):
        """Set points (n_cavities,), faults and RF-on flag for pulse ``index``."""
        if self.setpoint_changes and self.rng.random() < 0.01:
            # an operator moves the station: +/-20 % around the reference, below the limits
            factor = self.rng.uniform(0.8, 1.2)
            self.setpoint = np.minimum(self.base * factor, 0.95 * self.config.quench_limit)
        faults = []
        if self.fault_rate and self.rng.random() < self.fault_rate:
            timing = self.config.timing
            faults.append(random_fault(self.rng, self.config.n_cavities, timing.fill_time, timing.flattop_time))
        return self.setpoint.copy(), faults, True

    def observe(self, record: PulseRecord) -> None:
        """Learn from the pulse just simulated (default: nothing)."""


class QuenchRamp(Scenario):
    """Ramp some cavities through their limits, pulse after pulse."""

    name = "quench-ramp"

    def __init__(self, config, rng, *, ramping_fraction: float = 0.5, hold_pulses: int = 60, **kwargs):
        super().__init__(config, rng, **kwargs)
        self.hold_pulses = int(hold_pulses)
        n = config.n_cavities
        count = max(1, int(round(ramping_fraction * n)))
        self.ramping = np.zeros(n, bool)
        self.ramping[rng.choice(n, count, replace=False)] = True
        self.rate = np.zeros(n)
        self._restart(np.flatnonzero(self.ramping))

    def _restart(self, cavities):
        limit = self.config.quench_limit
        for c in cavities:
            self.setpoint[c] = limit[c] * self.rng.uniform(0.93, 0.97)
            # 0.02-0.15 % of the limit per pulse: from slow creeps to fast approaches
            self.rate[c] = limit[c] * 10 ** self.rng.uniform(np.log10(2e-4), np.log10(1.5e-3))

    def plan(self, index):
        setpoint, faults, rf_on = super().plan(index)
        if index >= self.hold_pulses:  # the first pulses stay nominal: a detector learns its reference
            self.setpoint[self.ramping] += self.rate[self.ramping]
        return self.setpoint.copy(), faults, rf_on

    def observe(self, record):
        ramping = np.flatnonzero(self.ramping)
        returned = ramping[~record.in_service[ramping]]
        # a cavity taken out by the interlock comes back lower and ramps again
        self._restart(returned)
        heated = ramping[(record.label[ramping] == 1) & (self.rng.random(ramping.size) < 0.15)]
        # sometimes the operator backs off at the first sign of heating (incipient episode)
        self.setpoint[heated] -= 0.02 * self.config.quench_limit[heated]


class Faults(Scenario):
    name = "faults"

    def __init__(self, config, rng, **kwargs):
        kwargs.setdefault("fault_rate", 0.08)
        super().__init__(config, rng, **kwargs)


class Mixed(QuenchRamp):
    name = "mixed"

    def __init__(self, config, rng, **kwargs):
        kwargs.setdefault("fault_rate", 0.05)
        kwargs.setdefault("setpoint_changes", True)
        kwargs.setdefault("ramping_fraction", 0.25)
        super().__init__(config, rng, **kwargs)


SCENARIOS = {cls.name: cls for cls in (Scenario, QuenchRamp, Faults, Mixed)}

#: Station settings that go with a scenario (tuner offsets are wider in "mixed").
_STATION_SETTINGS = {"mixed": {"tuner_offset_hz": 50.0}}


def make_scenario(name: str, n_cavities: int, rng: np.random.Generator, **station_changes):
    """The station configuration and scenario object for a named scenario."""
    if name not in SCENARIOS:
        raise PulseValueError(f"unknown scenario {name!r}; expected one of {sorted(SCENARIOS)}")
    settings = {**_STATION_SETTINGS.get(name, {}), **station_changes}
    config = StationConfig.tesla(n_cavities, rng, **settings)
    return config, SCENARIOS[name](config, rng)


def records_to_batch(records, config: StationConfig, first_pulse_id: int = 0) -> PulseBatch:
    """Stack pulse records into a PulseBatch."""
    return PulseBatch(
        forward=np.stack([r.forward for r in records]),
        probe=np.stack([r.probe for r in records]),
        reflected=np.stack([r.reflected for r in records]),
        sample_rate_hz=config.timing.sample_rate_hz,
        pulse_id=first_pulse_id + np.array([r.pulse_index for r in records], dtype=np.int64),
        timestamp=np.array([r.timestamp for r in records]),
        setpoint=np.stack([r.setpoint for r in records]),
        cavities=config.names,
        f0_hz=config.cavity.f0_hz,
    )


def simulate(scenario: Scenario, station: Station, n_pulses: int, *, chunk: int = 32, first_pulse_id: int = 0):
    """Run ``n_pulses`` pulses; yields ``(PulseBatch, Truth)`` chunks of up to ``chunk`` pulses."""
    if n_pulses < 0:
        raise PulseValueError(f"n_pulses must be >= 0, got {n_pulses}")
    records = []
    for index in range(n_pulses):
        setpoint, faults, rf_on = scenario.plan(index)
        record = station.step(setpoint, faults, rf_on)
        scenario.observe(record)
        records.append(record)
        if len(records) == chunk or index == n_pulses - 1:
            yield (records_to_batch(records, station.config, first_pulse_id),
                   Truth.from_records(records, station.config.quench_limit))
            records = []
