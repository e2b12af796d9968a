"""The SOCC set-point law (paper section V), a pure state machine: no clock, no I/O.

Rules, as the paper writes them:

1. Below the quench limit, raise the gradient, with steps that shrink as it nears the limit:
   ``step = clip(approach * (limit - setpoint), min_step, max_step)``, scaled by the current
   step factor. The limit is the limiter value at first; it is only a first reference (it may be
   wrong by several per cent), so above it the law keeps probing with ``min_step``.
2. On a detected quench, go back to the set point of two steps before.
3. After a quench, when no quench is detected, rise again with a smaller step (the step
   factor is multiplied by ``retry_factor`` at every quench).
4. After ``quenches_to_recover`` (3) quenches in a row, lower the gradient considerably
   (by ``recovery_drop`` of the limit estimate) and hold it for ``recovery_pulses`` so the
   cavity can recover.
5. Then reset (step factor back to 1) and rise again.

Safety that no rule can cross: a hard maximum; a floor; a maximum rise per pulse; holding
(never rising) on invalid or no-RF pulses; a watchdog that lowers the gradient by
``watchdog_drop`` per pulse once ``watchdog_pulses`` decisions in a row are missing
(``update(None)``), never below the floor.

Beyond the paper, a detector that alarms whether or not the gradient was raised (random
false alarms, a broken channel) must not walk the set point down: the set point at which the
cavity last ran ``clean_pulses`` valid pulses in a row without an alarm (at first, the set point
the law started from) is *proven*. An alarm at
or below the proven gradient, after backing off to it, is not the gradient's doing: the law
holds there (state ``suspect``, an audit entry saying so) until ``release_pulses`` pulses pass
without an alarm. Only alarms that come ``quenches_to_recover`` in a row, the signature of a
real quench (thermal runaway), still trigger the recovery of rule 4 there.

Memory is bounded for runs of months: the law keeps the last three set points, the last
``clean_pulses`` ones of the current clean run, and the last ``audit_size`` audit records
(a ring buffer; ``audit_sink`` receives every record as it is made, e.g. for a log file).

The limit estimate (``limit_estimate``) follows the evidence: it becomes the set point at which
the last quench was detected, and rises with the set point while no quench is seen above it.
The step factor never falls below 5 % of the initial steps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["SOCCController", "AuditRecord", "STATES"]

#: what the law is doing (``SOCCController.state``)
STATES = ("rising", "backing-off", "recovery", "suspect", "holding", "watchdog")


@dataclass(frozen=True)
class AuditRecord:
    """One decision of the law."""

    pulse: int
    setpoint_before: float
    setpoint_after: float
    quench: bool | None
    valid: bool
    reason: str
    state: str = "rising"


def _flag(name, value, allow_none=False):
    """A decision must be a boolean (numpy's included); anything else is refused, not read as
    truthy (``"no"``, NaN or 2 are not decisions)."""
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    kind = "True, False or None" if allow_none else "True or False"
    raise TypeError(f"{name} must be {kind}, got {value!r} ({type(value).__name__})")


class SOCCController:
    """Self-organized Critical Control of one cavity's gradient set point.

    Parameters
    ----------
    setpoint : float
        Starting set point, MV/m (below ``quench_limit``, at or above ``floor``).
    quench_limit : float
        The limiter value, MV/m: the first reference for the quench limit.
    approach : float
        Fraction of the remaining distance to the limit taken per step (rule 1). Default 0.1.
    max_step, min_step : float
        Bounds of a rising step, MV/m (defaults 0.5 and 0.01).
    retry_factor : float
        Step factor multiplier after each quench (rule 3), in (0, 1]. Default 0.5.
    quenches_to_recover : int
        Quenches in a row that trigger the recovery (rule 4). Default 3.
    recovery_drop : float
        Fraction of the limit estimate by which the recovery lowers the gradient. Default 0.05.
    recovery_pulses : int
        Pulses held low during the recovery. Default 20 (2 s at 10 Hz: four cryogenic recovery
        times of the wall around a defect).
    uncertainty : float
        Relative uncertainty of the limiter value (default 0.05): the rising steps are at their
        smallest (``min_step``) from ``(1 - uncertainty)`` of the limit estimate on, so a limiter
        value that is 5 % too high cannot lead the law into a hard quench.
    min_back_off : float
        A detected quench lowers the set point at least by this fraction (default 0.01), even
        when the set point of two steps before is closer: near the limit the steps are a few
        hundredths of a MV/m, and two of them would not stop the heating.
    hard_max : float, optional
        Absolute ceiling, MV/m. Default 1.1 x ``quench_limit``.
    max_rise : float
        Largest rise per pulse, MV/m. Default 0.5.
    watchdog_pulses : int
        Missing decisions in a row before the watchdog lowers the gradient. Default 3.
    watchdog_drop : float
        Fraction of the set point removed per pulse while the watchdog acts. Default 0.05.
    floor : float, optional
        Lowest set point the law ever produces, MV/m. Default half the limiter value (or the
        starting set point, if that is lower): false alarms, missing decisions and recoveries
        can never take the gradient below it.
    clean_pulses : int
        Valid pulses in a row without an alarm that make a set point *proven* (default 100,
        10 s at 10 Hz); see the module notes.
    release_pulses : int
        Pulses without an alarm that end the ``suspect`` hold (default 20).
    audit_size : int
        Audit records kept (a ring buffer, default 10,000: about 17 minutes at 10 Hz).
    audit_sink : callable, optional
        Called with every :class:`AuditRecord` as it is made (e.g. to append it to a log).
    proven : float or None, optional
        The proven gradient to start from, MV/m. Default: the starting set point (the cavity
        was running there before the law took over, and the detector learnt its nominal
        reference there); None to start with none.

    Attributes
    ----------
    state : str
        One of :data:`STATES`.
    proven : float or None
        The proven gradient, MV/m.
    audit : collections.deque of AuditRecord
        The last ``audit_size`` decisions.
    """

    def __init__(self, setpoint, quench_limit, *, approach=0.1, max_step=0.5, min_step=0.01, retry_factor=0.5,
                 quenches_to_recover=3, recovery_drop=0.05, recovery_pulses=20, hard_max=None, max_rise=0.5,
                 watchdog_pulses=3, watchdog_drop=0.05, floor=None, uncertainty=0.05, min_back_off=0.01,
                 clean_pulses=100, release_pulses=20, audit_size=10_000, audit_sink=None, proven="start"):
        values = dict(setpoint=setpoint, quench_limit=quench_limit, approach=approach, max_step=max_step,
                      min_step=min_step, retry_factor=retry_factor, recovery_drop=recovery_drop,
                      max_rise=max_rise, watchdog_drop=watchdog_drop, uncertainty=uncertainty,
                      min_back_off=min_back_off, hard_max=hard_max, floor=floor)
        for name, value in values.items():
            if value is None and name in ("hard_max", "floor"):
                continue
            if isinstance(value, (bool, np.bool_, str)) or not np.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        hard_max = 1.1 * quench_limit if hard_max is None else float(hard_max)
        floor = min(0.5 * quench_limit, setpoint) if floor is None else float(floor)
        problems = []
        if quench_limit <= 0:
            problems.append(f"quench_limit must be positive, got {quench_limit}")
        if floor < 0:
            problems.append(f"floor must be >= 0, got {floor}")
        if not floor <= setpoint < quench_limit:
            problems.append(f"setpoint {setpoint} must start at or above floor {floor} and below quench_limit {quench_limit}")
        if hard_max < quench_limit:
            problems.append(f"hard_max {hard_max} is below quench_limit {quench_limit}")
        if min_step <= 0 or max_step < min_step:
            problems.append(f"steps must satisfy 0 < min_step ({min_step}) <= max_step ({max_step})")
        if not 0 < approach <= 1:
            problems.append(f"approach must be in (0, 1], got {approach}")
        if not 0 < retry_factor <= 1:
            problems.append(f"retry_factor must be in (0, 1], got {retry_factor}")
        if not 0 < recovery_drop < 1 or not 0 < watchdog_drop < 1:
            problems.append(f"recovery_drop ({recovery_drop}) and watchdog_drop ({watchdog_drop}) must be in (0, 1)")
        if not 0 <= uncertainty < 0.5 or not 0 <= min_back_off < 0.5:
            problems.append(f"uncertainty ({uncertainty}) and min_back_off ({min_back_off}) must be in [0, 0.5)")
        if max_rise <= 0:
            problems.append(f"max_rise must be positive, got {max_rise}")
        for name, value in (("quenches_to_recover", quenches_to_recover), ("recovery_pulses", recovery_pulses),
                            ("watchdog_pulses", watchdog_pulses), ("clean_pulses", clean_pulses),
                            ("release_pulses", release_pulses), ("audit_size", audit_size)):
            if isinstance(value, (bool, np.bool_)) or int(value) != value or value < 1:
                problems.append(f"{name} must be a whole number >= 1, got {value!r}")
        if audit_sink is not None and not callable(audit_sink):
            problems.append(f"audit_sink must be callable, got {type(audit_sink).__name__}")
        if problems:
            raise ValueError("; ".join(problems))
        self.quench_limit = float(quench_limit)
        self.approach, self.max_step, self.min_step = float(approach), float(max_step), float(min_step)
        self.retry_factor = float(retry_factor)
        self.quenches_to_recover, self.recovery_pulses = int(quenches_to_recover), int(recovery_pulses)
        self.recovery_drop, self.hard_max, self.max_rise = float(recovery_drop), hard_max, float(max_rise)
        self.watchdog_pulses, self.watchdog_drop, self.floor = int(watchdog_pulses), float(watchdog_drop), floor
        self.uncertainty, self.min_back_off = float(uncertainty), float(min_back_off)
        self.clean_pulses, self.release_pulses = int(clean_pulses), int(release_pulses)
        self.audit_sink = audit_sink
        self._setpoint = float(setpoint)
        self.history = deque([float(setpoint)], maxlen=3)   # rule 2 needs the last three
        self._clean = deque(maxlen=self.clean_pulses)       # set points of the current clean run
        self._lowest = deque()    # (index in the run, set point), increasing: the window's minimum first
        self._run_length = 0
        if isinstance(proven, str) and proven == "start":
            proven = float(setpoint)
        elif proven is not None:
            if isinstance(proven, (bool, np.bool_, str)) or not np.isfinite(proven) or not 0 < proven <= hard_max:
                raise ValueError(f"proven must be None or a finite gradient in (0, hard_max], got {proven!r}")
            proven = float(proven)
        self.proven = proven
        self.limit_estimate = self.quench_limit
        self.step_factor = 1.0
        self.min_factor = 0.05
        self.quench_streak = 0
        self.missing = 0
        self.recovery_left = 0
        self.quiet = 0                                      # pulses without an alarm in the suspect hold
        self.state = "rising"
        self.pulse = 0
        self.quenches = 0
        self.audit: deque[AuditRecord] = deque(maxlen=int(audit_size))

    @property
    def setpoint(self) -> float:
        """Current set point, MV/m."""
        return self._setpoint

    def follow(self, setpoint: float, reason: str = "the set point was changed outside the law") -> float:
        """Take ``setpoint`` (MV/m) as the current set point: an operator or the station changed
        it. The law goes on from there (within its floor and hard maximum); audited."""
        if isinstance(setpoint, (bool, np.bool_, str)) or not np.isfinite(setpoint):
            raise ValueError(f"setpoint must be a finite number, got {setpoint!r}")
        before = self._setpoint
        target = min(max(float(setpoint), self.floor), self.hard_max)
        self._setpoint = target
        self.history.append(target)
        record = AuditRecord(self.pulse, before, target, None, True, f"{reason}: following it", self.state)
        self.audit.append(record)
        if self.audit_sink is not None:
            self.audit_sink(record)
        return target

    def _rise(self) -> float:
        # the limit estimate may be wrong by `uncertainty`: the steps are already at their
        # smallest from (1 - uncertainty) of it on
        distance = (1 - self.uncertainty) * self.limit_estimate - self._setpoint
        step = min(max(self.approach * distance, self.min_step), self.max_step) * self.step_factor
        return min(step, self.max_rise)

    def _note_clean(self, setpoint):
        """A valid pulse without an alarm at ``setpoint``: the clean run goes on. The lowest set
        point of its last ``clean_pulses`` pulses is kept by a monotone deque (O(1) a pulse)."""
        self._clean.append(setpoint)
        self._run_length += 1
        lowest = self._lowest
        while lowest and lowest[-1][1] >= setpoint:
            lowest.pop()
        lowest.append((self._run_length, setpoint))
        if lowest[0][0] <= self._run_length - self.clean_pulses:
            lowest.popleft()
        if self._run_length >= self.clean_pulses:
            proven = lowest[0][1]
            self.proven = proven if self.proven is None else max(self.proven, proven)

    def _end_clean_run(self):
        self._clean.clear()
        self._lowest.clear()
        self._run_length = 0

    def update(self, quench: bool | None, valid: bool = True) -> float:
        """Take the decision of the pulse just measured; return the next set point.

        ``quench`` is True, False (numpy booleans included) or None (no decision arrived: the
        watchdog counts it); ``valid`` is True or False (False for an invalid or no-RF pulse).
        Anything else is refused with a TypeError.
        """
        quench = _flag("quench", quench, allow_none=True)
        valid = _flag("valid", valid)
        before = self._setpoint
        self.pulse += 1
        if quench is None:
            self.missing += 1
            if self.missing >= self.watchdog_pulses:
                target, state = before * (1 - self.watchdog_drop), "watchdog"
                reason = f"watchdog: {self.missing} decisions missing, lowering"
            else:
                target, state, reason = before, "holding", "decision missing: hold"
        elif not valid:
            self.missing = 0
            target, state, reason = before, "holding", "invalid or no-RF pulse: hold"
        elif quench:
            target, state, reason = self._on_alarm(before)
        else:
            target, state, reason = self._on_quiet(before)
        if target < self.floor:
            reason += f" (held at the floor {self.floor:g} MV/m)"
        target = min(max(float(target), self.floor), self.hard_max)
        if target > before + self.max_rise:
            target = before + self.max_rise
        self._setpoint = target
        self.state = state
        self.history.append(target)
        record = AuditRecord(self.pulse, before, target, quench, valid, reason, state)
        self.audit.append(record)
        if self.audit_sink is not None:
            self.audit_sink(record)
        return target

    def _on_alarm(self, before):
        self.missing = 0
        self.quenches += 1
        self.quench_streak += 1
        self._end_clean_run()
        self.quiet = 0
        if self.quench_streak >= self.quenches_to_recover:
            self.limit_estimate = min(self.limit_estimate, before) if self.state == "suspect" else before
            self.recovery_left = self.recovery_pulses
            self.quench_streak = 0
            return (before - self.recovery_drop * self.limit_estimate, "recovery",
                    f"{self.quenches_to_recover} quenches in a row: recovery, lowering considerably")
        if self.proven is not None and before <= self.proven:
            # the cavity ran clean at this gradient or above for a long time: the alarm is not
            # the gradient's doing (a false alarm or a broken channel), backing off cannot help
            return (before, "suspect",
                    f"alarm at {before:.3f} MV/m, at or below {self.proven:.3f} MV/m that ran "
                    f"{self.clean_pulses} pulses clean: detector suspect, holding")
        self.limit_estimate = before
        target = self.history[-3] if len(self.history) >= 3 else self.history[0]
        target = min(target, before * (1 - self.min_back_off))
        if self.proven is not None:
            target = max(target, min(self.proven, before * (1 - self.min_back_off)))
        self.step_factor = max(self.step_factor * self.retry_factor, self.min_factor)
        return target, "backing-off", "quench detected: back to the set point of two steps before"

    def _on_quiet(self, before):
        self.missing = 0
        self.quench_streak = 0
        self._note_clean(before)
        if self.recovery_left > 0:
            self.recovery_left -= 1
            if self.recovery_left == 0:
                self.step_factor = 1.0
                return before, "rising", "recovery over: reset"
            return before, "recovery", f"recovery: holding ({self.recovery_left} pulses left)"
        if self.state == "suspect":
            self.quiet += 1
            if self.quiet < self.release_pulses:
                return before, "suspect", f"detector suspect: holding ({self.release_pulses - self.quiet} quiet pulses to go)"
            self.quiet = 0
        target = before + self._rise()
        # no quench seen up to here: the limit is at least this
        self.limit_estimate = max(self.limit_estimate, target)
        return target, "rising", "no quench: rising"
