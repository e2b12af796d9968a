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

Safety that no rule can cross: a hard maximum; a maximum rise per pulse; holding (never
rising) on invalid or no-RF pulses; a watchdog that lowers the gradient by
``watchdog_drop`` per pulse once ``watchdog_pulses`` decisions in a row are missing
(``update(None)``). Every decision is recorded with its reason (``audit``).

The limit estimate (``limit_estimate``) follows the evidence: it becomes the set point at which
the last quench was detected, and rises with the set point while no quench is seen above it.
The step factor never falls below 5 % of the initial steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SOCCController", "AuditRecord"]


@dataclass(frozen=True)
class AuditRecord:
    """One decision of the law."""

    pulse: int
    setpoint_before: float
    setpoint_after: float
    quench: bool | None
    valid: bool
    reason: str


class SOCCController:
    """Self-organized Critical Control of one cavity's gradient set point.

    Parameters
    ----------
    setpoint : float
        Starting set point, MV/m (below ``quench_limit``).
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
    floor : float
        Lowest set point the law produces, MV/m. Default 0.
    """

    def __init__(self, setpoint, quench_limit, *, approach=0.1, max_step=0.5, min_step=0.01, retry_factor=0.5,
                 quenches_to_recover=3, recovery_drop=0.05, recovery_pulses=20, hard_max=None, max_rise=0.5,
                 watchdog_pulses=3, watchdog_drop=0.05, floor=0.0, uncertainty=0.05, min_back_off=0.01):
        values = dict(setpoint=setpoint, quench_limit=quench_limit, approach=approach, max_step=max_step,
                      min_step=min_step, retry_factor=retry_factor, recovery_drop=recovery_drop,
                      max_rise=max_rise, watchdog_drop=watchdog_drop, floor=floor, uncertainty=uncertainty,
                      min_back_off=min_back_off)
        for name, value in values.items():
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        hard_max = 1.1 * quench_limit if hard_max is None else float(hard_max)
        problems = []
        if quench_limit <= 0:
            problems.append(f"quench_limit must be positive, got {quench_limit}")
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
                            ("watchdog_pulses", watchdog_pulses)):
            if int(value) != value or value < 1:
                problems.append(f"{name} must be a whole number >= 1, got {value!r}")
        if problems:
            raise ValueError("; ".join(problems))
        self.quench_limit = float(quench_limit)
        self.approach, self.max_step, self.min_step = float(approach), float(max_step), float(min_step)
        self.retry_factor = float(retry_factor)
        self.quenches_to_recover, self.recovery_pulses = int(quenches_to_recover), int(recovery_pulses)
        self.recovery_drop, self.hard_max, self.max_rise = float(recovery_drop), hard_max, float(max_rise)
        self.watchdog_pulses, self.watchdog_drop, self.floor = int(watchdog_pulses), float(watchdog_drop), float(floor)
        self.uncertainty, self.min_back_off = float(uncertainty), float(min_back_off)
        self._setpoint = float(setpoint)
        self.history = [float(setpoint)]
        self.limit_estimate = self.quench_limit
        self.step_factor = 1.0
        self.min_factor = 0.05
        self.quench_streak = 0
        self.missing = 0
        self.recovery_left = 0
        self.pulse = 0
        self.quenches = 0
        self.audit: list[AuditRecord] = []

    @property
    def setpoint(self) -> float:
        """Current set point, MV/m."""
        return self._setpoint

    def _rise(self) -> float:
        # the limit estimate may be wrong by `uncertainty`: the steps are already at their
        # smallest from (1 - uncertainty) of it on
        distance = (1 - self.uncertainty) * self.limit_estimate - self._setpoint
        step = min(max(self.approach * distance, self.min_step), self.max_step) * self.step_factor
        return min(step, self.max_rise)

    def update(self, quench: bool | None, valid: bool = True) -> float:
        """Take the decision of the pulse just measured; return the next set point.

        ``quench=None`` means no decision arrived (the watchdog counts it).
        """
        before = self._setpoint
        self.pulse += 1
        if quench is None:
            self.missing += 1
            if self.missing >= self.watchdog_pulses:
                target = before * (1 - self.watchdog_drop)
                reason = f"watchdog: {self.missing} decisions missing, lowering"
            else:
                target, reason = before, "decision missing: hold"
        elif not valid:
            self.missing = 0
            target, reason = before, "invalid or no-RF pulse: hold"
        elif quench:
            self.missing = 0
            self.quenches += 1
            self.quench_streak += 1
            self.limit_estimate = before
            if self.quench_streak >= self.quenches_to_recover:
                target = before - self.recovery_drop * self.limit_estimate
                self.recovery_left = self.recovery_pulses
                self.quench_streak = 0
                reason = f"{self.quenches_to_recover} quenches in a row: recovery, lowering considerably"
            else:
                target = self.history[-3] if len(self.history) >= 3 else self.history[0]
                target = min(target, before * (1 - self.min_back_off))
                self.step_factor = max(self.step_factor * self.retry_factor, self.min_factor)
                reason = "quench detected: back to the set point of two steps before"
        else:
            self.missing = 0
            self.quench_streak = 0
            if self.recovery_left > 0:
                self.recovery_left -= 1
                target, reason = before, f"recovery: holding ({self.recovery_left} pulses left)"
                if self.recovery_left == 0:
                    self.step_factor = 1.0
                    reason = "recovery over: reset"
            else:
                target = before + self._rise()
                # no quench seen up to here: the limit is at least this
                self.limit_estimate = max(self.limit_estimate, target)
                reason = "no quench: rising"
        target = min(max(float(target), self.floor), self.hard_max)
        if target > before + self.max_rise:
            target = before + self.max_rise
        self._setpoint = target
        self.history.append(target)
        self.audit.append(AuditRecord(self.pulse, before, target, quench, bool(valid), reason))
        return target
