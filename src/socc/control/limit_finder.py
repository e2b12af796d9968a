"""Maintenance mode: find a cavity's quench limit in few pulses, without a hard quench.

A bracketing search on the detector's decisions:

1. **approach**: rise like SOCC (steps shrinking toward ``1 - uncertainty`` of the limiter
   value, then ``min_step``) until the first detection; that set point is the upper bracket ``high``, the
   last quiet one the lower bracket ``low``.
2. **settle**: back off below ``low`` for ``settle_pulses`` so the wall heat of the detected
   pulse decays (the cryogenic recovery time is about 0.5 s = 5 pulses).
3. **bisect**: hold the midpoint for ``dwell_pulses``; a detection moves ``high`` down (and
   settles again), none moves ``low`` up.
4. stop when ``high - low <= tolerance * high``: the estimate is the midpoint, its
   uncertainty half the bracket.

The brackets are kept in measured flattop field (passed as ``field``), not in set point: the
limit is a field, and the field differs from the set point by the detuning loss and the
vector-sum sharing (about 1 %). The detector alarms when a normal-conducting zone has grown
enough to be measured, slightly above the field at which it starts to grow; ``onset_offset``
(default 1.1 %, the systematic offset measured on socc's simulator with the default detector,
benchmarks/bench_socc.py; on a real machine it must be calibrated against tested cavities) is
subtracted from the estimate, and half of it is added in quadrature to its uncertainty.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .socc import _flag

__all__ = ["LimitFinder"]


class LimitFinder:
    """Quench-limit search of one cavity (same ``update``/``setpoint`` interface as SOCC)."""

    def __init__(self, setpoint, quench_limit, *, approach=0.1, max_step=0.5, min_step=0.02, tolerance=0.003,
                 settle_pulses=15, dwell_pulses=6, back_off=0.02, onset_offset=0.011, hard_max=None,
                 uncertainty=0.05):
        if not 0 < setpoint < quench_limit:
            raise ValueError(f"setpoint {setpoint} must be positive and below quench_limit {quench_limit}")
        if not 0 < tolerance < 0.1 or min_step <= 0 or max_step < min_step:
            raise ValueError("need 0 < tolerance < 0.1 and 0 < min_step <= max_step")
        self.quench_limit = float(quench_limit)
        self.approach, self.max_step, self.min_step = float(approach), float(max_step), float(min_step)
        self.tolerance, self.settle_pulses, self.dwell_pulses = float(tolerance), int(settle_pulses), int(dwell_pulses)
        self.back_off, self.onset_offset = float(back_off), float(onset_offset)
        self.uncertainty = float(uncertainty)
        self.hard_max = 1.15 * self.quench_limit if hard_max is None else float(hard_max)
        self._setpoint = float(setpoint)
        self.low, self.high = float(setpoint), None
        # the measured flattop fields at the bracket set points (the limit is a field, and the
        # field differs from the set point by the detuning loss and the vector-sum sharing)
        self.low_field, self.high_field = None, None
        self._field = None
        self.phase = "approach"
        self.wait = 0
        self.dwell = 0
        self.pulses = 0
        self.detections = 0
        self.audit = deque(maxlen=10_000)  # (pulse, before, after, quench, valid, reason), bounded

    @property
    def setpoint(self) -> float:
        return self._setpoint

    @property
    def done(self) -> bool:
        return self.phase == "done"

    @property
    def estimate(self):
        """``(limit, uncertainty)`` in MV/m, or (nan, nan) before the search has converged."""
        if self.high is None:
            return float("nan"), float("nan")
        low = self.low if self.low_field is None else self.low_field
        high = self.high if self.high_field is None else self.high_field
        mid = 0.5 * (low + high)
        half = 0.5 * abs(high - low)
        limit = mid * (1 - self.onset_offset)
        return limit, float(np.hypot(half, 0.5 * self.onset_offset * mid))

    def _converged_or(self, next_setpoint, reason):
        """Stop when the bracket is narrow enough, else go on to ``next_setpoint``."""
        if self.high - self.low <= self.tolerance * self.high:
            self.phase = "done"
            self._setpoint = self.low * (1 - self.back_off)
            return "converged"
        self._setpoint = next_setpoint
        return reason

    def _settle(self):
        self.phase, self.wait = "settle", self.settle_pulses
        self._setpoint = self.low * (1 - self.back_off)

    def update(self, quench, valid=True, field=None) -> float:
        """Take the decision of the pulse just measured (``field``: its measured flattop
        amplitude, MV/m, if known) and return the next set point."""
        quench = _flag("quench", quench, allow_none=True)
        valid = _flag("valid", valid)
        self.pulses += 1
        before = self._setpoint
        measured = None if field is None or not np.isfinite(field) else float(field)
        if quench is None or not valid or self.phase == "done":
            reason = "hold"
        elif self.phase == "approach":
            if quench:
                self.detections += 1
                self.high, self.high_field = before, measured
                self._settle()
                reason = "first detection: upper bracket"
            else:
                self.low, self.low_field = before, measured
                # the limiter value may be `uncertainty` wrong: smallest steps from below it on
                distance = (1 - self.uncertainty) * self.quench_limit - before
                step = min(max(self.approach * distance, self.min_step), self.max_step)
                self._setpoint = min(before + step, self.hard_max)
                reason = "approach"
        elif self.phase == "settle":
            if quench:
                self.wait = self.settle_pulses  # still heating: keep waiting
            self.wait -= 1
            if self.wait <= 0:
                self.phase, self.dwell = "bisect", 0
                reason = self._converged_or(0.5 * (self.low + self.high), "bisect: testing the midpoint")
            else:
                reason = "settling"
        else:  # bisect
            if quench:
                self.detections += 1
                self.high, self.high_field = before, measured
                self._settle()
                reason = "detection: lower the upper bracket"
            else:
                self.dwell += 1
                if self.dwell >= self.dwell_pulses:
                    self.low, self.low_field = before, measured
                    self.dwell = 0
                    reason = self._converged_or(0.5 * (self.low + self.high), "quiet: raise the lower bracket")
                else:
                    reason = "dwelling"
        self.audit.append((self.pulses, before, self._setpoint, quench, valid, reason))
        return self._setpoint
