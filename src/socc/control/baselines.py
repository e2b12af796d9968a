"""Set-point policies SOCC is compared with, behind the same ``update``/``setpoint`` interface."""

from __future__ import annotations

from .socc import _flag

__all__ = ["FixedLimiter", "SlowWalk"]


class FixedLimiter:
    """A fixed gradient at ``fraction`` (90 %) of the tested (limiter) value."""

    def __init__(self, setpoint, quench_limit, *, fraction=0.9):
        if not 0 < fraction <= 1:
            raise ValueError(f"fraction must be in (0, 1], got {fraction}")
        self.quench_limit = float(quench_limit)
        self._setpoint = fraction * self.quench_limit
        self.audit = ()  # a fixed policy has nothing to record

    @property
    def setpoint(self):
        return self._setpoint

    def update(self, quench, valid=True):
        _flag("quench", quench, allow_none=True)
        _flag("valid", valid)
        return self._setpoint


class SlowWalk:
    """LCLS-II-style quench processing: +``step`` MV/m every ``every`` pulses, back off on a quench.

    Defaults: 0.2 MV/m every 300 pulses (30 s at 10 Hz); a detected quench lowers the gradient by
    ``back_off`` steps and the walk continues from there.
    """

    def __init__(self, setpoint, quench_limit, *, step=0.2, every=300, back_off=2, hard_max=None):
        self.quench_limit = float(quench_limit)
        self._setpoint = float(setpoint)
        self.step, self.every, self.back_off = float(step), int(every), int(back_off)
        self.hard_max = 1.1 * self.quench_limit if hard_max is None else float(hard_max)
        self.count = 0
        self.audit = ()  # a fixed policy has nothing to record

    @property
    def setpoint(self):
        return self._setpoint

    def update(self, quench, valid=True):
        quench = _flag("quench", quench, allow_none=True)
        valid = _flag("valid", valid)
        if quench:
            self._setpoint -= self.back_off * self.step
            self.count = 0
        elif quench is not None and valid:
            self.count += 1
            if self.count >= self.every:
                self._setpoint = min(self._setpoint + self.step, self.hard_max)
                self.count = 0
        return self._setpoint
