"""SOCC on a vector-sum station: one set point (the vector sum's), every cavity's detections.

At European XFEL and FLASH one klystron drives up to 32 cavities through a fixed waveguide
distribution: the only fast lever is the vector-sum set point ``S``. Cavity ``c`` runs at the
field ``share_c * S`` (its share of the vector sum: the distribution's power ratio and its
loaded Q), so the cavity that limits the station is the one with the smallest ``limit_c /
share_c``, the set point at which it reaches its own limit. :class:`StationSOCC` runs the
paper's rules (:class:`~socc.control.SOCCController`, with all its safety: hard maximum, rise
limit, hold on invalid pulses, watchdog, proven gradient, bounded audit) on ``S``:

* the station alarms when any cavity in the vector sum alarms on a valid pulse; it holds (never
  rises) while any of them cannot be judged (an invalid, missing or no-RF pulse), because a
  rise would reach that cavity unseen;
* each cavity's limit estimate follows the evidence in field (MV/m), as the per-cavity law's:
  the field at which it alarmed, raised while it runs quiet above it; the station's limit
  estimate is ``min_c limit_c / share_c`` over the cavities in the vector sum, its hard maximum
  ``min_c hard_max_c / share_c`` (and the station's own ceiling);
* the shares are learnt from the measured flattop fields of quiet valid pulses (``field_c / S``,
  an exponential average over ``share_pulses`` pulses), so they follow slow drifts of the loaded
  Q, and are renormalised when a cavity leaves or rejoins the vector sum (the vector sum is the
  mean of the cavities in it: taking one out raises the others, so the set point is lowered at
  once by what keeps every remaining cavity's field from rising);
* a coupler move (:meth:`rescale`) changes shares the measurement has not confirmed yet: the set
  point first backs off by ``move_back_off`` (the moved cavities' detector re-learns, blind,
  meanwhile), the shares are then learnt fast for ``fast_pulses`` pulses, and the proven set
  point is forgotten (it was proven with other shares).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .socc import SOCCController

__all__ = ["StationSOCC", "StationAuditRecord"]


@dataclass(frozen=True)
class StationAuditRecord:
    """One decision of the station law."""

    pulse: int
    setpoint_before: float
    setpoint_after: float
    alarmed: tuple          # names of the cavities that alarmed
    limiting: str           # the cavity that limits the station
    reason: str
    state: str


def _as_flags(name, value, n):
    array = np.asarray(value)
    if array.shape != (n,) or array.dtype != bool:
        raise TypeError(f"{name} must be {n} booleans, got {value!r}")
    return array


class StationSOCC:
    """Self-organized Critical Control of a vector-sum station's set point.

    Parameters
    ----------
    setpoint : float
        The vector-sum set point to start from, MV/m.
    limits : array_like, shape (n_cavities,)
        Tested (limiter) quench limits of the cavities, MV/m of field: first estimates.
    share : array_like, shape (n_cavities,)
        Each cavity's flattop field per unit vector-sum set point, as measured on the reference
        pulses (``field / S``); learnt further as it drifts.
    names : sequence of str, optional
        Cavity names for the audit (default C1 .. Cn).
    hard_max : array_like or float, optional
        Per-cavity field ceilings, MV/m (default 1.1 x ``limits``).
    station_hard_max : float, optional
        The station's own ceiling of the vector-sum set point, MV/m.
    share_pulses : int
        Pulses over which the shares are averaged (default 200, 20 s at 10 Hz).
    move_back_off : float
        Fraction by which the set point is lowered when couplers move (default 0.03).
    fast_pulses : int
        Pulses after a coupler move during which that cavity's share is learnt fast (4 pulses'
        average) (default 50).
    audit_size : int
        Station audit records kept (a ring buffer, default 10,000).
    audit_sink : callable, optional
        Called with every :class:`StationAuditRecord` as it is made.
    **options
        Passed to the :class:`~socc.control.SOCCController` on the vector-sum set point
        (``approach``, ``max_step``, ``min_step``, ``max_rise``, ``watchdog_pulses``,
        ``clean_pulses``, ``floor``, ...).

    Attributes
    ----------
    law : SOCCController
        The paper's rules on the vector-sum set point.
    field_limit : numpy.ndarray
        Each cavity's limit estimate, MV/m of field.
    in_service : numpy.ndarray
        The cavities in the vector sum at the last pulse.
    """

    def __init__(self, setpoint, limits, share, *, names=None, hard_max=None, station_hard_max=None,
                 share_pulses=200, move_back_off=0.03, fast_pulses=50, audit_size=10_000, audit_sink=None, **options):
        limits = np.atleast_1d(np.asarray(limits, float))
        share = np.atleast_1d(np.asarray(share, float))
        n = limits.size
        if n < 1 or share.shape != (n,):
            raise ValueError(f"limits and share need one value per cavity, got shapes {limits.shape} and {share.shape}")
        if not (np.all(np.isfinite(limits)) and np.all(limits > 0) and np.all(np.isfinite(share)) and np.all(share > 0)):
            raise ValueError("limits and share must be positive and finite")
        hard = 1.1 * limits if hard_max is None else np.broadcast_to(np.asarray(hard_max, float), (n,)).copy()
        if not np.all(hard >= limits):
            raise ValueError(f"hard_max {hard} is below the limits {limits}")
        if isinstance(share_pulses, (bool, np.bool_)) or int(share_pulses) != share_pulses or share_pulses < 1:
            raise ValueError(f"share_pulses must be a whole number >= 1, got {share_pulses!r}")
        if audit_sink is not None and not callable(audit_sink):
            raise ValueError(f"audit_sink must be callable, got {type(audit_sink).__name__}")
        if not 0 <= move_back_off < 0.5:
            raise ValueError(f"move_back_off must be in [0, 0.5), got {move_back_off!r}")
        self.move_back_off, self.fast_pulses = float(move_back_off), int(fast_pulses)
        self._since_move = np.full(n, self.fast_pulses)
        self.names = tuple(names) if names is not None else tuple(f"C{i + 1}" for i in range(n))
        if len(self.names) != n:
            raise ValueError(f"names needs {n} entries, got {len(self.names)}")
        self.n = n
        self.limits = limits
        self.field_hard_max = hard
        self.station_hard_max = np.inf if station_hard_max is None else float(station_hard_max)
        self.field_limit = limits.copy()
        self.in_service = np.ones(n, bool)
        self._gain = share / share.mean()   # relative gains: share = gain / mean(gain of those in service)
        self.share_pulses = int(share_pulses)
        limit, ceiling = self._station_limit(), self._station_ceiling()
        options.setdefault("hard_max", max(ceiling, limit))
        options.setdefault("audit_size", 1)   # the station's own audit says more (names, limiting cavity)
        self.law = SOCCController(min(float(setpoint), 0.999 * limit), limit, **options)
        self.law.hard_max = min(self.law.hard_max, max(ceiling, self.law.floor))
        self.audit: deque[StationAuditRecord] = deque(maxlen=int(audit_size))
        self.audit_sink = audit_sink
        self.pulse = 0

    # -- what the law knows ------------------------------------------------------------------
    @property
    def share(self) -> np.ndarray:
        """Field per unit vector-sum set point of each cavity in the vector sum (0 for the others)."""
        active = self.in_service
        if not active.any():
            return np.zeros(self.n)
        return np.where(active, self._gain / self._gain[active].mean(), 0.0)

    @property
    def gains(self) -> np.ndarray:
        """Each cavity's relative field per unit drive (the shares before their normalisation
        over the vector sum), as learnt; a copy."""
        return self._gain.copy()

    @property
    def setpoint(self) -> float:
        """The vector-sum set point, MV/m."""
        return self.law.setpoint

    @property
    def state(self) -> str:
        return self.law.state

    @property
    def expected_field(self) -> np.ndarray:
        """Each cavity's flattop field at the present set point, MV/m (0 out of the vector sum)."""
        return self.share * self.setpoint

    @property
    def margins(self) -> np.ndarray:
        """Vector-sum set point at which each cavity reaches its limit estimate, MV/m (inf out)."""
        share = self.share
        with np.errstate(divide="ignore"):
            return np.where(share > 0, self.field_limit / np.where(share > 0, share, 1.0), np.inf)

    @property
    def limiting(self) -> int:
        """Index of the cavity that limits the station."""
        return int(np.argmin(self.margins))

    def _station_limit(self):
        return float(np.min(self.margins))

    def _station_ceiling(self):
        share = self.share
        with np.errstate(divide="ignore"):
            per_cavity = np.where(share > 0, self.field_hard_max / np.where(share > 0, share, 1.0), np.inf)
        return float(min(np.min(per_cavity), self.station_hard_max))

    def voltage_without(self) -> np.ndarray:
        """For each cavity in the vector sum, the station's voltage at its limit estimate with that
        cavity taken out (detuned, out of the vector sum: the paper's practice with a quenching
        cavity), relative to the voltage with all in (``n S``, n the cavities in it); NaN for
        cavities already out. Above 1: the station would gain by running without it."""
        active = self.in_service
        n = int(active.sum())
        out = np.full(self.n, np.nan)
        if n < 2:
            return out
        now = n * float(np.min(self.margins))
        for c in np.flatnonzero(active):
            rest = active.copy()
            rest[c] = False
            share = self._gain[rest] / self._gain[rest].mean()
            out[c] = (n - 1) * float(np.min(self.field_limit[rest] / share)) / now
        return out

    def rescale(self, factors, reason="couplers moved") -> None:
        """The cavities' fields per unit set point change by ``factors`` (array over cavities;
        coupler moves the caller made): taken at once, the set point backs off by
        ``move_back_off``, the moved shares are learnt fast from the next pulses, the proven set
        point is forgotten (see the module notes)."""
        factors = np.broadcast_to(np.asarray(factors, float), (self.n,))
        if not (np.all(np.isfinite(factors)) and np.all(factors > 0)):
            raise ValueError(f"factors must be positive, got {factors!r}")
        moved = np.abs(factors - 1.0) > 1e-12
        if not moved.any():
            return
        self._gain = self._gain * factors
        self._since_move[moved] = 0
        self.law.proven = None
        self._reconcile()
        self._follow(min(self.law.setpoint * (1 - self.move_back_off), self.law.hard_max),
                     f"{reason}: backing off {self.move_back_off:.0%} while their detectors re-learn")

    def follow(self, setpoint: float, reason: str = "the set point was changed outside the law") -> float:
        """The station's set point was moved by someone else: go on from there (audited)."""
        self._follow(setpoint, reason)
        return self.law.setpoint

    def _reconcile(self):
        """The inner law's limit estimate and ceiling from the cavities' evidence and shares."""
        self.law.limit_estimate = self._station_limit()
        self.law.hard_max = max(min(self._station_ceiling(), self.station_hard_max), self.law.floor)

    # -- one pulse ---------------------------------------------------------------------------
    def update(self, alarm, valid, field=None, in_service=None, setpoint=None) -> float:
        """Take the decisions of the pulse just measured; return the next vector-sum set point.

        Parameters
        ----------
        alarm : array of bool (n_cavities,), or None
            Each cavity's detection (None: no decision arrived; the watchdog counts it).
        valid : array of bool (n_cavities,)
            Whether each cavity's pulse could be judged (``ok``).
        field : array (n_cavities,), optional
            Measured flattop fields, MV/m: the shares are learnt from them.
        in_service : array of bool (n_cavities,), optional
            Cavities in the vector sum (default all); the others neither alarm nor limit.
        setpoint : float, optional
            The vector-sum set point the pulse ran at (default the law's).
        """
        self.pulse += 1
        ran = self.law.setpoint if setpoint is None else float(setpoint)
        share_ran, ran_set = self.share, self.in_service.copy()
        if alarm is None:
            if in_service is not None:
                self._take_service(_as_flags("in_service", in_service, self.n))
            before = self.law.setpoint
            self.law.update(None)
            return self._record(before, (), "decision missing")
        alarm = _as_flags("alarm", alarm, self.n)
        valid = _as_flags("valid", valid, self.n)
        measured = None if field is None else np.asarray(field, float).reshape(self.n)
        if measured is not None and ran > 0:
            self._learn_shares(measured, ran, ran_set & ~alarm, share_ran)
        if in_service is not None:
            self._take_service(_as_flags("in_service", in_service, self.n))
        before = self.law.setpoint
        active = self.in_service
        alarmed = valid & alarm   # a cavity that quenched and is leaving the vector sum still alarms
        fields = share_ran * ran if measured is None else np.where(np.isfinite(measured), measured, share_ran * ran)
        if alarmed.any():
            self.law.update(True, valid=True)
            if self.law.state != "suspect":   # an alarm where the station ran clean long is no evidence
                # each alarmed cavity's limit is the field it alarmed at
                self.field_limit[alarmed] = fields[alarmed]
            why = "alarm"
        elif not np.all(valid[active]):
            self.law.update(False, valid=False)
            blind = [self.names[c] for c in np.flatnonzero(active & ~valid)]
            why = f"cannot judge {', '.join(blind[:4])}{' ...' if len(blind) > 4 else ''}: hold"
        else:
            quiet = ran_set & valid
            self.field_limit[quiet] = np.maximum(self.field_limit[quiet], fields[quiet])
            self._reconcile()
            self.law.update(False, valid=True)
            why = "quiet"
        self._reconcile()
        if self.law.setpoint > self.law.hard_max:
            self._follow(self.law.hard_max, "above the cavities' ceiling after a share update")
        return self._record(before, tuple(self.names[c] for c in np.flatnonzero(alarmed)), why)

    def _follow(self, setpoint, reason):
        """Move the set point outside the rules (a cavity left, couplers moved): audited."""
        before = self.law.setpoint
        self.law.follow(setpoint, reason)
        record = StationAuditRecord(self.pulse, before, self.law.setpoint, (), self.names[self.limiting], reason,
                                    self.law.state)
        self.audit.append(record)
        if self.audit_sink is not None:
            self.audit_sink(record)

    def _take_service(self, in_service):
        """Cavities leave or rejoin the vector sum: if the others' shares rise, the set point is
        lowered at once so that no cavity's field rises."""
        if np.array_equal(in_service, self.in_service):
            return
        old = self.share
        left = [self.names[c] for c in np.flatnonzero(self.in_service & ~in_service)]
        self.in_service = in_service.copy()
        new = self.share
        both = (old > 0) & (new > 0)
        self._reconcile()
        if both.any() and np.max(new[both] / old[both]) > 1.0:
            factor = float(np.min(old[both] / new[both]))
            self._follow(self.law.setpoint * factor,
                         f"{', '.join(left) or 'a cavity'} left the vector sum: lowered so no field rises")

    def _learn_shares(self, measured, ran, usable, share_ran):
        """Shares from the measured fields (NaN: not usable) of cavities in the vector sum that
        did not alarm: ``field / S`` against the shares the pulse ran with."""
        ok = usable & np.isfinite(measured) & (measured > 0) & (share_ran > 0)
        if not ok.any():
            return
        scale = self._gain[share_ran > 0].mean()   # share = gain / scale, for the cavities that ran
        observed = measured[ok] / ran * scale
        weight = np.where(self._since_move[ok] < self.fast_pulses, 0.25, 1.0 / self.share_pulses)
        self._gain[ok] += weight * (observed - self._gain[ok])
        self._since_move[ok] += 1

    def _record(self, before, alarmed, why):
        inner = self.law.audit[-1].reason if self.law.audit else ""
        record = StationAuditRecord(self.pulse, before, self.law.setpoint, alarmed, self.names[self.limiting],
                                    f"{why}: {inner}" if alarmed == () else f"{', '.join(alarmed)} alarmed: {inner}",
                                    self.law.state)
        self.audit.append(record)
        if self.audit_sink is not None:
            self.audit_sink(record)
        return self.law.setpoint
