"""The closed loop: station simulator, detector, set-point law.

Per-cavity RF (``config.vector_sum`` False): pulse by pulse the station fires with the current
set points (individual gradients through the waveguide distribution, the vector sum following
their mean); the detector decides on every cavity; each controller takes its cavity's decision
and gives the next set point. The first ``reference_pulses`` pulses run at ``start_fraction`` of
the limiter values so the detector can learn its nominal reference.

Vector-sum station (``config.vector_sum`` True, the European XFEL arrangement): the one input is
the vector-sum set point; the policy is :class:`~socc.control.StationSOCC` (``"socc"``) or a
fixed set point at ``fraction`` of the weakest cavity's limiter value (``"limiter"``), with
the loaded-Q loop (:class:`~socc.control.LoadedQLoop`, ``coupler_loop``) on top. The reference
pulses run at ``start_fraction`` of the weakest cavity's limiter value, and they give each
cavity's measured field per unit set point. The detector follows its reference
(:meth:`~socc.detect.Detector.update`) and re-learns a cavity after each coupler move.
"""

from __future__ import annotations

from dataclasses import dataclass, field as _field

import numpy as np

from ..cavity import Station
from ..cavity.scenarios import records_to_batch
from ..detect import Detector
from ..truth import Truth
from .baselines import FixedLimiter, SlowWalk
from .limit_finder import LimitFinder
from .loaded_q import LoadedQLoop
from .socc import SOCCController
from .station_law import StationSOCC

__all__ = ["ClosedLoop", "LoopResult", "POLICIES"]

POLICIES = {"socc": SOCCController, "limiter": FixedLimiter, "walk": SlowWalk, "find-limit": LimitFinder}


@dataclass
class LoopResult:
    """What a run did, arrays (n_pulses, n_cavities) over the controlled pulses."""

    setpoint: list = _field(default_factory=list)
    field: list = _field(default_factory=list)
    label: list = _field(default_factory=list)
    alarm: list = _field(default_factory=list)
    status: list = _field(default_factory=list)
    station_setpoint: list = _field(default_factory=list)   # vector-sum stations: (n_pulses,)
    external_q: list = _field(default_factory=list)         # vector-sum stations: (n_pulses, n_cavities)

    def arrays(self):
        names = ("setpoint", "field", "label", "alarm", "status", "station_setpoint", "external_q")
        return {k: np.array(getattr(self, k)) for k in names if getattr(self, k) or k in names[:5]}


class ClosedLoop:
    """Run a station under a set-point policy.

    Parameters
    ----------
    config : StationConfig
    rng : numpy.random.Generator
    policy : {"socc", "limiter", "walk", "find-limit"}
    limiter : array_like, optional
        The limiter values (the "tested" quench limits), MV/m; default the true limits.
    start_fraction : float
        Set point during the reference pulses and at the start, fraction of the limiter value.
    reference_pulses : int
    method : str
        Detection method (default "physics").
    policy_options : dict
        Passed to every controller.
    false_alarm_rate : float
        Probability that a valid pulse's decision is turned into an alarm at random, whatever
        the cavity does (0 by default): how the set-point law copes with a detector that alarms
        whether or not the gradient was raised.
    false_alarm_rng : numpy.random.Generator, optional
        Source of those random alarms (needed when the rate is not 0).
    coupler_loop : {"off", "advise", "on"}
        Vector-sum stations: the loaded-Q loop's mode (default off).
    coupler_options : dict
        Passed to :class:`~socc.control.LoadedQLoop`.
    """

    def __init__(self, config, rng, *, policy="socc", limiter=None, start_fraction=0.85, reference_pulses=50,
                 method="physics", policy_options=None, false_alarm_rate=0.0, false_alarm_rng=None,
                 coupler_loop="off", coupler_options=None):
        if policy not in POLICIES:
            raise ValueError(f"unknown policy {policy!r}; expected one of {sorted(POLICIES)}")
        if config.vector_sum and policy not in ("socc", "limiter"):
            raise ValueError(f"a vector-sum station runs the policies 'socc' or 'limiter', not {policy!r}")
        if coupler_loop != "off" and not config.vector_sum:
            raise ValueError("the loaded-Q loop (coupler_loop) is for vector-sum stations")
        self.config, self.rng, self.policy = config, rng, policy
        self.limiter = np.asarray(config.quench_limit if limiter is None else limiter, float)
        if self.limiter.shape != (config.n_cavities,):
            raise ValueError(f"limiter needs {config.n_cavities} values, got shape {self.limiter.shape}")
        self.station = Station(config, rng)
        self.detector = Detector(method, reference_pulses=reference_pulses)
        options = dict(policy_options or {})
        self.station_law = self.coupler_loop = None
        if config.vector_sum:
            # the installed distribution's expected shares until the reference measures them
            self.start = np.array([start_fraction * float(np.min(self.limiter / self.station.field_share()))])
            self.controllers = []
            self._options = options
            self.coupler_loop = LoadedQLoop(self.station.couplers.external_q, mode=coupler_loop,
                                            coupler_range=config.couplers.q_range, **dict(coupler_options or {}))
        else:
            self.start = start_fraction * self.limiter
            self.controllers = [POLICIES[policy](s, q, **options) for s, q in zip(self.start, self.limiter)]
        self.reference_pulses = reference_pulses
        if not 0 <= false_alarm_rate < 1:
            raise ValueError(f"false_alarm_rate must be in [0, 1), got {false_alarm_rate!r}")
        if false_alarm_rate and not isinstance(false_alarm_rng, np.random.Generator):
            raise ValueError("false_alarm_rate needs false_alarm_rng, a numpy.random.Generator")
        self.false_alarm_rate, self.false_alarm_rng = float(false_alarm_rate), false_alarm_rng
        self.result = LoopResult()
        self.records = []

    def learn_reference(self):
        """Fire the reference pulses and fit the detector; returns their (batch, truth)."""
        records = [self.station.step(self.start) for _ in range(self.reference_pulses)]
        batch = records_to_batch(records, self.config)
        self.detector.fit(batch)
        if self.config.vector_sum:
            flat = slice(self.config.timing.fill_end, self.config.timing.flattop_end)
            share = np.mean([np.abs(r.probe[:, flat]).mean(axis=1) for r in records], axis=0) / self.start[0]
            if self.policy == "socc":
                self.station_law = StationSOCC(self.start[0], self.limiter, share, names=self.config.names,
                                               **self._options)
            else:
                fraction = self._options.get("fraction", 0.9)
                self.controllers = [FixedLimiter(self.start[0], float(np.min(self.limiter / share)), fraction=fraction)]
        return batch, Truth.from_records(records, self.config.quench_limit)

    def step(self, with_truth=True):
        """One controlled pulse; returns ``(PulseBatch of one pulse, Truth or None, decisions)``."""
        if self.config.vector_sum:
            return self._step_vector_sum(with_truth)
        setpoint = np.array([c.setpoint for c in self.controllers])
        record = self.station.step(setpoint)
        batch = records_to_batch([record], self.config)
        decisions = self.detector.decide(batch)
        alarm, status = decisions.alarm[0], decisions.status[0]
        if self.false_alarm_rate:
            alarm = alarm | ((self.false_alarm_rng.random(alarm.shape) < self.false_alarm_rate) & (status == "ok"))
        flat = slice(self.config.timing.fill_end, self.config.timing.flattop_end)
        field = np.abs(record.probe[:, flat]).mean(axis=1)
        for c, controller in enumerate(self.controllers):
            if isinstance(controller, LimitFinder):
                controller.update(bool(alarm[c]), valid=status[c] == "ok", field=field[c])
            else:
                controller.update(bool(alarm[c]), valid=status[c] == "ok")
        return self._record(record, setpoint, field, alarm, status, batch, decisions, with_truth)

    def _record(self, record, setpoint, field, alarm, status, batch, decisions, with_truth):
        """Keep one controlled pulse in the result; ``(batch, truth or None, decisions)``."""
        self.result.setpoint.append(setpoint)
        self.result.field.append(field)
        self.result.label.append(record.label)
        self.result.alarm.append(alarm)
        self.result.status.append(status)
        truth = Truth.from_records([record], self.config.quench_limit) if with_truth else None
        return batch, truth, decisions

    def _step_vector_sum(self, with_truth):
        law = self.station_law
        setpoint = law.setpoint if law is not None else self.controllers[0].setpoint
        record = self.station.step(setpoint)
        batch = records_to_batch([record], self.config)
        decisions = self.detector.update(batch, events=getattr(self, "_events", None))
        self._events = None
        alarm, status = decisions.alarm[0], decisions.status[0]
        if self.false_alarm_rate:
            alarm = alarm | ((self.false_alarm_rng.random(alarm.shape) < self.false_alarm_rate) & (status == "ok"))
        flat = slice(self.config.timing.fill_end, self.config.timing.flattop_end)
        field = np.abs(record.probe[:, flat]).mean(axis=1)
        if law is not None:
            # the shares are learnt from every measured field, also while a detector re-learns;
            # the vector sum of the next pulse is that of the cavities not interlocked
            usable = np.where(np.isin(status, ("ok", "reference")), field, np.nan)
            law.update(alarm.astype(bool), status == "ok", field=usable, in_service=self.station.state.interlock == 0,
                       setpoint=setpoint)
            moves = self.coupler_loop.update(law, alarm, moving=self.station.couplers.moving)
            made = [m for m in moves if m.made]
            for move in made:
                self.station.couplers.move(self.config.names.index(move.cavity), move.external_q_after)
            if made:  # the detector re-learns each moved cavity once its motor has settled
                self._events = [(record.pulse_index + 1, m.cavity, "coupler-move") for m in made]
        else:
            self.controllers[0].update(bool(alarm.any()), valid=bool(np.all(status == "ok")))
        self.result.station_setpoint.append(setpoint)
        self.result.external_q.append(record.external_q)
        return self._record(record, record.setpoint, field, alarm, status, batch, decisions, with_truth)

    def run(self, n_pulses, progress=None, sink=None):
        """Reference, then ``n_pulses`` controlled pulses; ``sink(batch, truth, decisions)`` sees each."""
        batch, truth = self.learn_reference()
        if sink is not None:
            sink(batch, truth, None)
        for _ in range(n_pulses):
            out = self.step(with_truth=sink is not None)
            if sink is not None:
                sink(*out)
            if progress is not None:
                progress(1)
            if self.policy == "find-limit" and all(c.done for c in self.controllers):
                break
        return self.result
