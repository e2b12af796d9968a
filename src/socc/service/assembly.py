"""Pulses assembled from their waveform updates, in any arrival order (pure: no clock, no I/O).

Every waveform update of one RF pulse carries the pulse number in ``timeStamp.userTag``
(docs/pv-interface.md). :class:`PulseAssembler` collects the parts of each pulse and hands a
pulse on as soon as every part has arrived, or, when some part is late, once ``timeout_s`` has
passed since its first part, or when a newer pulse completes first. A cavity whose parts did
not all arrive (or whose parts disagree in length) is not ``present``: the service gives it the
status ``missing`` for that pulse, never a stall. Memory is bounded: at most ``max_pending``
pulses wait at once. Counters say what was dropped: parts that came twice, parts of pulses
already handed on (``late``), and pulses handed on with no cavity complete.

The caller passes the arrival time (a monotonic clock in seconds) with every part and to
:meth:`PulseAssembler.poll`, so the assembly is deterministic and testable.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["PulseAssembler", "AssembledPulse", "STATION"]

STATION = -1  # the "cavity" of station-wide parts (the beam current)


@dataclass
class AssembledPulse:
    """One pulse's parts. ``parts`` maps ``(name, part, cavity)`` to an array; ``present``
    says per cavity whether all of its parts arrived with one length."""

    pulse_id: int
    timestamp: float
    parts: dict
    present: np.ndarray
    first_arrival: float
    last_arrival: float
    station_parts: dict = field(default_factory=dict)   # name -> array (station-wide parts)

    @property
    def complete(self) -> bool:
        return bool(self.present.all())


@dataclass
class _Pending:
    pulse_id: int
    timestamp: float
    first_arrival: float
    last_arrival: float
    parts: dict = field(default_factory=dict)


class PulseAssembler:
    """Assemble pulses of ``n_cavities`` cavities from parts ``(name, part)`` per cavity.

    Parameters
    ----------
    n_cavities : int
    parts : sequence of (name, part)
        The parts every cavity sends per pulse, e.g. ``[("probe", 0), ("probe", 1), ...]``.
    station_parts : sequence of str
        Station-wide parts every pulse carries (e.g. ``["beam_current"]``); a pulse without
        them is not complete for any cavity.
    timeout_s : float
        How long after a pulse's first part its missing parts are waited for.
    max_pending : int
        Pulses waiting at once; beyond, the oldest is handed on as it is.
    reset_after : int
        A pulse number this many below the last handed on means the station's counter was
        reset (an IOC restart): the assembly starts afresh (``resets`` counts them).
    """

    def __init__(self, n_cavities, parts, station_parts=(), *, timeout_s=0.05, max_pending=4, reset_after=10):
        if n_cavities < 1:
            raise ValueError(f"n_cavities must be >= 1, got {n_cavities}")
        self.n_cavities = int(n_cavities)
        self.parts = tuple(parts)
        self.station_parts = tuple(station_parts)
        self.timeout_s = float(timeout_s)
        self.max_pending = int(max_pending)
        self.reset_after = int(reset_after)
        self._pending: dict[int, _Pending] = {}
        self.last_id = None
        self.duplicates = 0
        self.late = 0
        self.empty = 0
        self.resets = 0
        self.handed = 0

    def add(self, name, part, cavity, pulse_id, timestamp, value, now) -> list[AssembledPulse]:
        """Store one part (``cavity`` an index, or :data:`STATION` for a station-wide part);
        returns the pulses that are now ready, oldest first."""
        pulse_id = int(pulse_id)
        if self.last_id is not None and pulse_id <= self.last_id:
            if pulse_id < self.last_id - self.reset_after:
                ready = self._flush_all()
                self.last_id = None
                self.resets += 1
                return ready + self.add(name, part, cavity, pulse_id, timestamp, value, now)
            self.late += 1
            return []
        pending = self._pending.get(pulse_id)
        if pending is None:
            pending = self._pending[pulse_id] = _Pending(pulse_id, float(timestamp), now, now)
        key = (name, part, cavity)
        if key in pending.parts:
            self.duplicates += 1
            return []
        pending.parts[key] = np.asarray(value)
        pending.last_arrival = now
        ready = []
        if self._is_complete(pending):
            ready = self._hand_on_through(pulse_id)
        while len(self._pending) > self.max_pending:
            ready += self._hand_on_through(min(self._pending))
        return ready

    def poll(self, now) -> list[AssembledPulse]:
        """The pulses whose wait is over at ``now``, oldest first."""
        ready = []
        for pulse_id in sorted(self._pending):
            if now - self._pending[pulse_id].first_arrival >= self.timeout_s:
                ready += self._hand_on_through(pulse_id)
        return ready

    def _is_complete(self, pending) -> bool:
        needed = self.n_cavities * len(self.parts) + len(self.station_parts)
        return len(pending.parts) >= needed and all(self._cavity_present(pending, c) for c in range(self.n_cavities)) \
            and all((s, 0, STATION) in pending.parts for s in self.station_parts)

    def _cavity_present(self, pending, cavity) -> bool:
        lengths = set()
        for name, part in self.parts:
            value = pending.parts.get((name, part, cavity))
            if value is None:
                return False
            lengths.add(value.shape)
        return len(lengths) == 1

    def _hand_on_through(self, pulse_id) -> list[AssembledPulse]:
        """Hand on every pending pulse up to and including ``pulse_id``, oldest first."""
        ready = []
        for older in sorted(p for p in self._pending if p <= pulse_id):
            ready.append(self._assemble(self._pending.pop(older)))
        return ready

    def _flush_all(self):
        return self._hand_on_through(max(self._pending)) if self._pending else []

    def _assemble(self, pending) -> AssembledPulse:
        station_ok = all((s, 0, STATION) in pending.parts for s in self.station_parts)
        present = np.array([station_ok and self._cavity_present(pending, c) for c in range(self.n_cavities)])
        if not present.any():
            self.empty += 1
        self.last_id = pending.pulse_id
        self.handed += 1
        parts = {k: v for k, v in pending.parts.items() if k[2] != STATION}
        station = {k[0]: v for k, v in pending.parts.items() if k[2] == STATION}
        return AssembledPulse(pending.pulse_id, pending.timestamp, parts, present, pending.first_arrival,
                              pending.last_arrival, station)

    @property
    def pending(self) -> int:
        return len(self._pending)
