"""Motorised input couplers: each cavity's external Q, moved and drifting (docs/model.md).

The antenna of a TESLA input coupler is moved by a stepper motor to set the external quality
factor: a move takes seconds (``rate``, relative change per second), within a range
(``q_range``), and a reversal first takes up the mechanical ``backlash`` (relative) before Qext
changes again. As the coupler warms with RF power its Qext drifts slowly (``drift_per_hour``
at first, relaxing over ``drift_time`` to ``drift_per_hour * drift_time`` in all). Moves are
asked for with :meth:`Couplers.move` (an operator, the loaded-Q loop) and carried out by
:meth:`Couplers.advance`, pulse by pulse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import PulseValueError

__all__ = ["CouplerParameters", "Couplers"]


@dataclass(frozen=True)
class CouplerParameters:
    """Coupler motor and heating.

    Parameters
    ----------
    rate : float
        Largest relative change of Qext per second (motor speed). Default 0.02 (2 %/s).
    q_range : (float, float)
        Reachable Qext, default 1e6 .. 1e7 (XFEL couplers: about 1e6 .. 2e7).
    backlash : float
        Relative Qext change taken up by a reversal before Qext moves again (default 0.002).
    drift_per_hour : float
        Relative Qext drift per hour of a coupler warming up (default 0; ~0.01 observed).
    drift_time : float
        Time constant of that warm-up, s (default 5 h): the drift relaxes to
        ``drift_per_hour * drift_time / 3600`` in all.
    """

    rate: float = 0.02
    q_range: tuple = (1e6, 1e7)
    backlash: float = 0.002
    drift_per_hour: float = 0.0
    drift_time: float = 5 * 3600.0

    def __post_init__(self):
        low, high = self.q_range
        if not (np.isfinite(low) and np.isfinite(high) and 0 < low < high):
            raise PulseValueError(f"CouplerParameters.q_range must be 0 < low < high, got {self.q_range}")
        for name in ("rate", "drift_time"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise PulseValueError(f"CouplerParameters.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("backlash", "drift_per_hour"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0 and name == "backlash":
                raise PulseValueError(f"CouplerParameters.{name} must be finite (backlash >= 0), got "
                                      f"{getattr(self, name)!r}")


class Couplers:
    """The couplers of a station: set Qext (motor position), its target, the heating drift."""

    def __init__(self, external_q, parameters: CouplerParameters = CouplerParameters()):
        self.parameters = parameters
        low, high = parameters.q_range
        self.position = np.clip(np.asarray(external_q, float).copy(), low, high)   # Qext the motor sets
        self.target = self.position.copy()
        self._direction = np.zeros(self.position.size)      # last direction of motion (+1, -1, 0)
        self._slack = np.zeros(self.position.size)          # backlash still to take up
        self.heat = np.zeros(self.position.size)            # relative drift from warming
        self.moving = np.zeros(self.position.size, bool)

    @property
    def external_q(self) -> np.ndarray:
        """The effective Qext of every cavity: the motor's position times the heating drift."""
        return self.position * (1.0 + self.heat)

    def move(self, cavity: int, external_q: float) -> None:
        """Ask cavity ``cavity``'s motor to go to ``external_q`` (clipped to the range)."""
        low, high = self.parameters.q_range
        if not np.isfinite(external_q) or external_q <= 0:
            raise PulseValueError(f"external_q must be positive and finite, got {external_q!r}")
        self.target[cavity] = float(np.clip(external_q, low, high))

    def advance(self, dt: float) -> np.ndarray:
        """Move every motor for ``dt`` seconds and let the couplers warm; returns whether each
        cavity's Qext changed by its motor."""
        p = self.parameters
        want = np.sign(self.target - self.position)
        reverse = (want != 0) & (self._direction != 0) & (want != self._direction)
        self._slack[reverse] = p.backlash
        self._direction = np.where(want != 0, want, self._direction)
        budget = p.rate * dt * np.ones(self.position.size)             # relative motion this step
        taken = np.minimum(self._slack, budget)
        self._slack -= taken
        budget -= taken
        gap = np.abs(np.log(self.target / self.position))
        step = np.minimum(budget, gap)
        self.position *= np.exp(want * step)
        self.moving = (want != 0) & (step > 0)
        settled = gap - step <= 1e-12
        self.position[settled & (want != 0)] = self.target[settled & (want != 0)]
        rate = p.drift_per_hour / 3600.0
        self.heat += dt * (rate - self.heat / p.drift_time) if rate else 0.0
        return self.moving
