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
beam           set points at 60-95 % of the limits; after 60 pulses without beam, beam
               switched on and off and its current changed (0.5-5 mA) at random pulses,
               95 % beam-loading compensation
couplers       quench ramps (as quench-ramp) through coupler heating drift of 1 %/h (the
               clock 10x compressed) and logged 5 % Qext moves of random cavities
day            a day of operation compressed into the run (its length, at least 1,000
               pulses; 20,000 on a live ``socc ioc``): set-point changes, beam on/off and charge changes, coupler drift of
               1 %/h (the day's 24 h), a logged Qext move of 5 % on one cavity, microphonic
               bursts, two cavities ramped into a quench
=============  ===========================================================================

Besides set points, faults and RF, a scenario gives each pulse's beam current
(:meth:`Scenario.beam`) and the coupler moves an operator makes (:meth:`Scenario.moves`); the
moves it logs are collected in :attr:`Scenario.events` as ``(pulse_index, cavity, kind)``.
:func:`run_pulse` applies all of them to a station: :func:`simulate` and ``socc ioc`` share it.
"""

from __future__ import annotations

import numpy as np

from ..errors import PulseValueError
from ..pulses import PulseBatch
from ..truth import Truth
from .couplers import CouplerParameters
from .faults import random_fault
from .station import PulseRecord, Station, StationConfig

__all__ = ["Scenario", "SCENARIOS", "make_scenario", "Truth", "simulate", "run_pulse", "records_to_batch",
           "station_plan"]


class Scenario:
    """Base scenario: constant set points at ``fraction`` of each cavity's limit."""

    name = "nominal"
    has_beam = False

    def __init__(self, config: StationConfig, rng: np.random.Generator, *, fraction=(0.8, 0.9),
                 fault_rate: float = 0.0, setpoint_changes: bool = False):
        self.config = config
        self.rng = rng
        n = config.n_cavities
        self.base = config.quench_limit * rng.uniform(*fraction, n)
        self.setpoint = self.base.copy()
        self.fault_rate = float(fault_rate)
        self.setpoint_changes = setpoint_changes
        self.events: list[tuple[int, int, str]] = []   # (pulse_index, cavity, kind), logged moves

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

    def prepare(self, n_pulses: int) -> None:
        """Told the length of the run before its first pulse (a compressed day fits itself to it)."""

    def beam(self, index: int) -> float:
        """Bunch-train current of pulse ``index``, mA (default: no beam)."""
        return 0.0

    def moves(self, index: int, station: Station) -> list:
        """Coupler moves an operator makes before pulse ``index``: ``(cavity, external_q)``."""
        return []

    def time_scale(self) -> float:
        """Seconds of machine time per second of pulses (1; a compressed day runs faster)."""
        return 1.0

    def microphonics(self, index: int):
        """Extra microphonics of each cavity for pulse ``index``, Hz rms (default none)."""
        return None

    def detuning(self, index: int):
        """A slow detuning offset of each cavity for pulse ``index``, Hz (default none)."""
        return None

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


class Beam(Scenario):
    """Beam switched on and off, its current changed, at random pulses (after ``hold_pulses``)."""

    name = "beam"
    has_beam = True

    def __init__(self, config, rng, *, hold_pulses=60, change_probability=0.02, current=(0.5, 5.0), **kwargs):
        kwargs.setdefault("fraction", (0.6, 0.95))
        super().__init__(config, rng, **kwargs)
        self.hold_pulses = int(hold_pulses)
        self.change_probability = float(change_probability)
        self.current_range = current
        self.current = 0.0

    def beam(self, index):
        if index >= self.hold_pulses and self.rng.random() < self.change_probability:
            if self.current > 0 and self.rng.random() < 0.5:
                self.current = 0.0           # beam off
            else:
                self.current = float(self.rng.uniform(*self.current_range))  # on, or a new charge
        return self.current


class CouplerMoves(QuenchRamp):
    """Quench ramps through coupler heating drift (1 %/h, the clock 10x compressed) and logged
    5 % Qext moves of random cavities every ``move_every`` pulses on average."""

    name = "couplers"

    def __init__(self, config, rng, *, move_every=600, step=0.05, compression=10.0, **kwargs):
        super().__init__(config, rng, **kwargs)
        self.move_every = float(move_every)
        self.step = float(step)
        self.compression = float(compression)

    def time_scale(self):
        return self.compression

    def moves(self, index, station):
        if index < self.hold_pulses or self.rng.random() >= 1.0 / self.move_every:
            return []
        cavity = int(self.rng.integers(self.config.n_cavities))
        factor = (1 + self.step) if self.rng.random() < 0.5 else 1 / (1 + self.step)
        self.events.append((index, cavity, "qext-move"))
        return [(cavity, float(station.couplers.target[cavity] * factor))]


class Day(QuenchRamp):
    """A day of operation in ``day_pulses`` pulses (see the module table)."""

    name = "day"
    has_beam = True

    def __init__(self, config, rng, *, day_pulses=20_000, **kwargs):
        kwargs.setdefault("fraction", (0.75, 0.85))
        kwargs.setdefault("ramping_fraction", 0.0)
        super().__init__(config, rng, **kwargs)
        n = config.n_cavities
        picks = rng.choice(n, min(n, 3), replace=False)
        self.quenching = picks[:2] if n >= 2 else picks[:1]
        self.moved = int(picks[-1])
        self.ramping[:] = False
        self.current = 0.0
        self.burst = np.zeros(n)
        self.phase_sign = rng.choice([-1.0, 1.0], n)
        self.prepare(day_pulses)

    def prepare(self, n_pulses):
        """The day in ``n_pulses`` pulses (at least 1,000)."""
        if n_pulses < 1000:
            raise PulseValueError(f"a day scenario needs at least 1000 pulses, got {n_pulses}")
        self.day_pulses = int(n_pulses)
        at = lambda fraction: int(fraction * self.day_pulses)
        self.schedule = {at(0.08): ("setpoint", 0.92), at(0.15): ("beam", 2.0), at(0.25): ("beam", 4.5),
                         at(0.32): ("qext", 1.05), at(0.40): ("beam", 0.0), at(0.42): ("beam", 3.0),
                         at(0.50): ("quench", self.quenching[0]), at(0.62): ("setpoint", 1.08),
                         at(0.70): ("beam", 1.0), at(0.80): ("quench", self.quenching[-1]), at(0.90): ("beam", 0.0)}

    def time_scale(self):
        return 86400.0 * self.config.timing.repetition_rate_hz / self.day_pulses

    def plan(self, index):
        action = self.schedule.get(index)
        if action is not None and action[0] == "setpoint":  # the operator moves the station
            self.setpoint[~self.ramping] = np.minimum(self.setpoint[~self.ramping] * action[1],
                                                      0.9 * self.config.quench_limit[~self.ramping])
        if action is not None and action[0] == "quench":
            self.ramping[action[1]] = True
            self._restart([action[1]])
        return super().plan(index)

    def observe(self, record):
        # a ramped cavity taken out by its quench is set back to 85 % and stays there
        for c in np.flatnonzero(self.ramping & ~record.in_service):
            self.ramping[c] = False
            self.setpoint[c] = 0.85 * self.config.quench_limit[c]

    def beam(self, index):
        action = self.schedule.get(index)
        if action is not None and action[0] == "beam":
            self.current = float(action[1])
        return self.current

    def moves(self, index, station):
        action = self.schedule.get(index)
        if action is None or action[0] != "qext":
            return []
        self.events.append((index, self.moved, "qext-move"))
        return [(self.moved, float(station.couplers.target[self.moved] * action[1]))]

    def microphonics(self, index):
        """Extra microphonics (Hz rms) of each cavity: bursts of a few hundred pulses."""
        if self.rng.random() < 2e-4:
            self.burst[self.rng.integers(self.config.n_cavities)] = self.rng.uniform(5.0, 15.0)
        self.burst *= 0.995
        return self.burst

    def detuning(self, index):
        """The day's temperature cycle: each cavity's tuner offset drifts by up to 10 Hz."""
        return 10.0 * self.phase_sign * np.sin(2 * np.pi * index / self.day_pulses)


SCENARIOS = {cls.name: cls for cls in (Scenario, QuenchRamp, Faults, Mixed, Beam, CouplerMoves, Day)}

#: Station settings that go with a scenario (tuner offsets are wider in "mixed").
_STATION_SETTINGS = {"mixed": {"tuner_offset_hz": 50.0},
                     "couplers": {"couplers": CouplerParameters(drift_per_hour=0.01, drift_time=24 * 3600.0)},
                     "day": {"couplers": CouplerParameters(drift_per_hour=0.01, drift_time=24 * 3600.0)}}


def make_scenario(name: str, n_cavities: int, rng: np.random.Generator, **station_changes):
    """The station configuration and scenario object for a named scenario."""
    if name not in SCENARIOS:
        raise PulseValueError(f"unknown scenario {name!r}; expected one of {sorted(SCENARIOS)}")
    settings = {**_STATION_SETTINGS.get(name, {}), **station_changes}
    config = StationConfig.tesla(n_cavities, rng, **settings)
    return config, SCENARIOS[name](config, rng)


def records_to_batch(records, config: StationConfig, first_pulse_id: int = 0, beam: bool | None = None) -> PulseBatch:
    """Stack pulse records into a PulseBatch (with the beam current when a record has beam,
    or when ``beam`` says so: a station with beam records zero current on its beam-off pulses)."""
    if beam is None:
        beam = any(r.beam_current is not None for r in records)
    n = config.timing.n_samples
    current = np.stack([r.beam_current if r.beam_current is not None else np.zeros(n) for r in records]) if beam else None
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
        beam_current=current,
    )


def station_plan(planned, config: StationConfig) -> np.ndarray:
    """A scenario's planned set points as the station takes them: per cavity on a per-cavity
    station; on a vector-sum station, whose one input is the vector sum, their mean over the
    cavities planned on (shape (1,); a scenario that moves one cavity moves the vector sum by
    its share, docs/model.md)."""
    planned = np.asarray(planned, float)
    if not config.vector_sum or planned.shape == (1,):
        return planned
    on = planned > 0
    return np.array([float(planned[on].mean()) if on.any() else 0.0])


def run_pulse(scenario: Scenario, station: Station, index: int, setpoint=None) -> PulseRecord:
    """Pulse ``index`` of ``scenario`` on ``station``: its coupler moves, set points, faults, RF
    and beam; the scenario then sees the result. ``setpoint``, a function of the planned set
    points, gives the ones used instead (a live station's operator writes)."""
    for cavity, external_q in scenario.moves(index, station):
        station.couplers.move(cavity, external_q)
    planned, faults, rf_on = scenario.plan(index)
    planned = station_plan(planned, station.config)
    record = station.step(planned if setpoint is None else setpoint(planned), faults, rf_on,
                          beam=scenario.beam(index), time_scale=scenario.time_scale(),
                          microphonics_hz=scenario.microphonics(index), detuning_hz=scenario.detuning(index))
    scenario.observe(record)
    return record


def simulate(scenario: Scenario, station: Station, n_pulses: int, *, chunk: int = 32, first_pulse_id: int = 0):
    """Run ``n_pulses`` pulses; yields ``(PulseBatch, Truth)`` chunks of up to ``chunk`` pulses.
    The events the scenario logs are in ``scenario.events`` (pulse indices from 0)."""
    if n_pulses < 0:
        raise PulseValueError(f"n_pulses must be >= 0, got {n_pulses}")
    records = []
    beam = scenario.has_beam
    scenario.prepare(n_pulses)
    for index in range(n_pulses):
        record = run_pulse(scenario, station, index)
        records.append(record)
        if len(records) == chunk or index == n_pulses - 1:
            yield (records_to_batch(records, station.config, first_pulse_id, beam=beam or None),
                   Truth.from_records(records, station.config.quench_limit))
            records = []
