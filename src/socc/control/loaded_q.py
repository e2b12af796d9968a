"""The slow outer loop of a vector-sum station: move loaded Q to flatten the margins.

On a vector-sum station the weakest cavity, relative to its own limit, decides the set point;
the others run below their limits. At a fixed power ratio a cavity's steady-state field goes
with ``sqrt(Qext)`` (docs/model.md), so moving the couplers can even out the margins
``limit_c / share_c``: when all are equal, every cavity runs at its own limit at the same set
point and the station's total voltage (``n * S``) is as high as the distribution allows. In
pulsed operation the flattop is reached before steady state and the field per unit set point
moves with ``Qext ** sensitivity``, ``sensitivity`` well below 1/2 (a higher Qext also fills
more slowly; on socc's XFEL-like pulse it is close to 0: loaded Q tilts the flattop more than
it moves it). The loop therefore learns the sensitivity from its own moves (the shares the
station law measures before and after, common-mode removed, least squares over the moved
cavities) and stands still, saying so in the audit, where it is below ``min_sensitivity``.

:class:`LoadedQLoop` proposes, every ``period`` pulses, one move per cavity toward equal
margins (the limit estimates of :class:`~socc.control.StationSOCC`), each at most ``step``
(relative Qext) and within ``q_range`` (relative to the configured Qext) and the couplers'
own range. It never proposes while a detection is active: no alarm for ``quiet_pulses``, the
law rising or holding quietly (not backing off, recovering, suspect or in its watchdog), no
coupler still moving. A set of moves is kept only if the predicted lowest margin does not
fall. ``mode``: ``off`` (default), ``advise`` (moves proposed and audited, not made) or ``on``
(the caller makes them: :meth:`~socc.cavity.Couplers.move`, or the coupler PVs, and the law is
told of the predicted change at once, :meth:`StationSOCC.rescale`). Every proposal is audited.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["LoadedQLoop", "CouplerMove", "LOOP_MODES"]

LOOP_MODES = ("off", "advise", "on")
_QUIET_STATES = ("rising", "holding")


@dataclass(frozen=True)
class CouplerMove:
    """A proposed (advise) or commanded (on) move of one coupler."""

    pulse: int
    cavity: str
    external_q_before: float
    external_q_after: float
    margin_before: float     # MV/m of vector-sum set point: the station's lowest margin now
    margin_after: float      # ... predicted after the moves
    made: bool
    reason: str


class LoadedQLoop:
    """Loaded-Q outer loop of a vector-sum station (see the module notes).

    Parameters
    ----------
    external_q : array_like, shape (n_cavities,)
        The configured Qext of every cavity (the centre of ``q_range``).
    mode : {"off", "advise", "on"}
    period : int
        Pulses between proposals (default 300, 30 s at 10 Hz).
    quiet_pulses : int
        Pulses without any alarm before a move (default 100).
    step : float
        Largest relative Qext change per move (default 0.03).
    q_range : (float, float)
        Reachable Qext relative to the configured one (default 0.7 .. 1.3: the bandwidth, and
        with it the flattop's tilt and the power needed, must stay near the design).
    coupler_range : (float, float)
        Absolute Qext range of the couplers (default 1e6 .. 1e7).
    deadband : float
        Relative margin difference below which a cavity is left alone (default 0.005).
    sensitivity : float
        First estimate of ``d ln(share) / d ln(Qext)`` (default 0.5, steady state); learnt.
    min_sensitivity : float
        Below it the loop proposes nothing (default 0.1).
    measure_pulses : int
        Pulses after a set of moves before their effect is measured (default 150).
    audit_size : int
    audit_sink : callable, optional
    """

    def __init__(self, external_q, *, mode="off", period=300, quiet_pulses=100, step=0.03, q_range=(0.7, 1.3),
                 coupler_range=(1e6, 1e7), deadband=0.005, sensitivity=0.5, min_sensitivity=0.1,
                 measure_pulses=150, audit_size=10_000, audit_sink=None):
        if mode not in LOOP_MODES:
            raise ValueError(f"mode must be one of {LOOP_MODES}, got {mode!r}")
        external_q = np.atleast_1d(np.asarray(external_q, float))
        if not (np.all(np.isfinite(external_q)) and np.all(external_q > 0)):
            raise ValueError("external_q must be positive and finite")
        for name, value in (("period", period), ("quiet_pulses", quiet_pulses), ("audit_size", audit_size)):
            if isinstance(value, (bool, np.bool_)) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a whole number >= 1, got {value!r}")
        if not 0 < step < 0.5 or not 0 <= deadband < 0.5:
            raise ValueError(f"step ({step}) must be in (0, 0.5) and deadband ({deadband}) in [0, 0.5)")
        low, high = q_range
        if not 0 < low <= 1 <= high:
            raise ValueError(f"q_range must be relative, low <= 1 <= high, got {q_range}")
        if audit_sink is not None and not callable(audit_sink):
            raise ValueError(f"audit_sink must be callable, got {type(audit_sink).__name__}")
        self.mode = mode
        self.nominal = external_q.copy()
        self.external_q = external_q.copy()     # the loop's view of each coupler (its own moves)
        self.period, self.quiet_pulses, self.step = int(period), int(quiet_pulses), float(step)
        self.bounds = (np.maximum(low * external_q, coupler_range[0]), np.minimum(high * external_q, coupler_range[1]))
        self.deadband = float(deadband)
        self.sensitivity, self.min_sensitivity = float(sensitivity), float(min_sensitivity)
        self.measure_pulses = int(measure_pulses)
        self.measured = []          # learnt sensitivities, one per measured set of moves (last 20)
        self._pending = None        # (pulse, ln Qext factors, ln gains before) of the last moves
        self.standing_still = False
        self.audit: deque[CouplerMove] = deque(maxlen=int(audit_size))
        self.audit_sink = audit_sink
        self.pulse = 0
        self.since_alarm = 0
        self.moves = 0

    def update(self, law, alarm=None, moving=None, external_q=None) -> list[CouplerMove]:
        """After the station law's update: the moves to make now (an empty list when none).

        ``alarm``: this pulse's detections (any True resets the quiet count); ``moving``:
        which couplers are still moving; ``external_q``: the couplers' Qext as read back
        (default: what the loop last commanded).
        """
        self.pulse += 1
        if external_q is not None:
            self.external_q = np.asarray(external_q, float).copy()
        if alarm is None or np.any(alarm) or law.state not in _QUIET_STATES:
            self.since_alarm = 0
        else:
            self.since_alarm += 1
        if self._pending is not None and self.pulse - self._pending[0] >= self.measure_pulses:
            self._measure(law)
        if self.mode == "off" or self.pulse % self.period or self.since_alarm < self.quiet_pulses:
            return []
        if self.sensitivity < self.min_sensitivity:
            if not self.standing_still:
                self.standing_still = True
                self._audit(CouplerMove(self.pulse, "", float("nan"), float("nan"), float(np.min(law.margins)),
                                        float(np.min(law.margins)), False,
                                        f"loaded Q moves the flattop field as Qext^{self.sensitivity:.3f} here (below "
                                        f"{self.min_sensitivity:g}): no move can flatten the margins, standing still"))
            return []
        if moving is not None and np.any(moving):
            return []
        factors = self._plan(law)
        if factors is None:
            return []
        before = float(np.min(law.margins))
        after = float(np.min(self._margins_after(law, factors)))
        made = self.mode == "on"
        proposals = []
        for c in np.flatnonzero(np.abs(factors - 1.0) > 1e-9):
            target = float(self.external_q[c] * factors[c])
            move = CouplerMove(self.pulse, law.names[c], float(self.external_q[c]), target, before, after, made,
                               f"flatten the margins: {law.names[c]} at {law.margins[c]:.3f} MV/m of set point, "
                               f"station limited at {before:.3f} by {law.names[law.limiting]}")
            proposals.append(move)
            self._audit(move)
            if made:
                self.external_q[c] = target
                self.moves += 1
        if made and proposals:
            self._pending = (self.pulse, np.log(factors), np.log(law.gains))
            law.rescale(factors ** self.sensitivity, f"{len(proposals)} couplers moved")
        return proposals

    def _audit(self, move):
        self.audit.append(move)
        if self.audit_sink is not None:
            self.audit_sink(move)

    def _measure(self, law):
        """The sensitivity the last moves showed: least squares of the gains' change on the
        Qext change, both without their mean (the shares' normalisation)."""
        _, log_q, log_gain = self._pending
        self._pending = None
        moved = np.abs(log_q) > 1e-9
        if moved.sum() < 2:
            return
        # the gains after, without the rescale's prediction (measured since, fast): what the fields did
        dq = log_q - log_q.mean()
        dg = np.log(law.gains) - log_gain
        dg = dg - dg.mean()
        denominator = float(np.sum(dq * dq))
        if denominator <= 0:
            return
        value = float(np.sum(dq * dg) / denominator)
        self.measured = (self.measured + [value])[-20:]
        self.sensitivity = float(np.clip(np.mean(self.measured), -1.0, 1.0))

    def _margins_after(self, law, factors):
        gain = law.gains * factors ** self.sensitivity
        active = law.in_service
        share = np.where(active, gain / gain[active].mean(), 0.0)
        with np.errstate(divide="ignore"):
            return np.where(share > 0, law.field_limit / np.where(share > 0, share, 1.0), np.inf)

    def _plan(self, law):
        """Qext factors toward equal margins, each within ``step`` and the range; None if none
        helps. Field per unit set point goes with sqrt(Qext): equal margins need
        ``share_c = limit_c / mean(limit)``."""
        active = law.in_service
        if active.sum() < 2:
            return None
        share = law.share
        wanted = np.where(active, law.field_limit / law.field_limit[active].mean(), 1.0)
        ratio = np.where(active, wanted / np.where(share > 0, share, 1.0), 1.0)
        ratio[np.abs(ratio - 1.0) < self.deadband] = 1.0
        factors = np.clip(ratio ** (1.0 / self.sensitivity), 1.0 - self.step, 1.0 + self.step)
        low, high = self.bounds
        factors = np.clip(self.external_q * factors, low, high) / self.external_q
        before = float(np.min(law.margins))
        for _ in range(6):   # a set of moves that would lower the lowest margin is shrunk, then dropped
            if np.all(np.abs(factors - 1.0) < 1e-9):
                return None
            if float(np.min(self._margins_after(law, factors))) > before * (1 + 1e-6):
                return factors
            factors = 1.0 + 0.5 * (factors - 1.0)
        return None
