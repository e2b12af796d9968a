"""The decisions of ``socc serve`` for one station, without any I/O (the PV layer wires it).

Per pulse (:meth:`StationEngine.on_pulse`): the assembled waveforms become a one-pulse
:class:`~socc.PulseBatch` (cavities whose waveforms did not all arrive get NaN and the status
``missing``); while ``learning``, complete usable pulses are collected until the detector's
reference is fitted; then every pulse is decided by :meth:`socc.detect.Detector.update` (the
code ``socc detect`` runs on archives: the same decisions on the same pulses) and, in
``advise`` and ``control`` mode, each cavity's :class:`~socc.control.SOCCController` takes its
decision. In ``control`` mode the engine asks for a set-point write only when the safety rules
of the contract allow it: never above the cavity's hard maximum, never more than
``rise_limit`` above the station's read-back set point, never on a pulse whose status is not
``ok``, never while learning or ``holding`` (no complete pulse for ``stale_s``:
:meth:`StationEngine.on_tick`), and not again right after the station refused a write.

On a vector-sum station (``vector_sum=True``: it publishes ``{P}SP`` and no ``{P}{C}:SP``) the
law is :class:`~socc.control.StationSOCC` on the station's set point, driven by every cavity's
decision and flattop field (:func:`flattop_field`); the result carries the station set point
(``{P}SOCC:SETPOINT``) and each cavity's expected field at it (``{P}{C}:SOCC:SETPOINT``), and a
write of ``{P}SP`` follows the same rules, with every cavity of the vector sum ``ok``.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import UnrecordedBeamWarning
from ..pulses import PulseBatch

_log = logging.getLogger("socc.serve")

__all__ = ["StationEngine", "PulseResult", "MODES", "STATES", "STATUSES", "flattop_field"]

MODES = ("monitor", "advise", "control")
STATES = ("starting", "learning", "running", "holding", "stopped")
STATUSES = ("ok", "reference", "no-rf", "invalid", "missing")
RETRY_PULSES = 10  # a refused write is not retried for this many pulses


@dataclass
class PulseResult:
    """What the service publishes and does for one pulse (arrays over cavities)."""

    pulse_id: int
    timestamp: float
    alarm: np.ndarray
    status: np.ndarray
    score: np.ndarray
    half_bandwidth_hz: np.ndarray
    setpoint: np.ndarray                     # the law's set point (NaN in monitor mode)
    writes: dict = field(default_factory=dict)   # cavity index -> MV/m to write now
    reasons: dict = field(default_factory=dict)  # cavity index -> why (the law's audit reason)
    state: str = "running"
    batch: PulseBatch | None = None          # for the archive
    decided: bool = True                     # False: no cavity could be decided (counts as missed)
    unsure: np.ndarray | None = None         # judged on the decay alone (beam not published): never raised
    station_setpoint: float = float("nan")   # vector-sum stations: the law's station set point
    station_write: float | None = None       # vector-sum stations: MV/m to write to {P}SP now
    station_reason: str = ""


def flattop_field(probe, level=0.9) -> np.ndarray:
    """Flattop field of each cavity of one pulse, MV/m: the mean amplitude over the samples
    at or above ``level`` of the pulse's peak (the fill and the decay are below it). NaN for a
    cavity without a finite waveform."""
    amplitude = np.abs(np.asarray(probe))
    with np.errstate(invalid="ignore"):
        peak = np.max(np.where(np.isfinite(amplitude), amplitude, -np.inf), axis=-1, keepdims=True)
        top = np.isfinite(amplitude) & (amplitude >= level * peak) & (peak > 0)
        count = top.sum(axis=-1)
        total = np.where(top, amplitude, 0.0).sum(axis=-1)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _stack(batches) -> PulseBatch:
    """One batch of the learning pulses, stacked once."""
    first = batches[0]
    stack = lambda name: None if getattr(first, name) is None else np.concatenate([getattr(b, name) for b in batches])
    from ..pulses import concatenate

    if all(b.beam_current is None for b in batches):
        return PulseBatch(stack("forward"), stack("probe"), reflected=stack("reflected"),
                          sample_rate_hz=first.sample_rate_hz, pulse_id=stack("pulse_id"),
                          timestamp=stack("timestamp"), setpoint=stack("setpoint"), cavities=first.cavities,
                          f0_hz=first.f0_hz, station=first.station)
    return concatenate(batches)


class StationEngine:
    """Detector, reference and set-point laws of one station.

    Parameters
    ----------
    config : ServiceConfig
    sample_rate_hz, f0_hz : float
        Of the station's waveforms (its ``SAMPLE_RATE`` and ``RF_FREQ`` PVs).
    mode : str
        One of :data:`MODES`.
    detector : Detector, optional
        A fitted detector to start from (a restart with saved state); else one is learnt.
    vector_sum : bool
        The station's lever is the vector-sum set point ``{P}SP`` (see the module notes).
    """

    def __init__(self, config, sample_rate_hz, f0_hz=1.3e9, *, mode="monitor", detector=None, laws=None,
                 vector_sum=False):
        from ..detect import Detector

        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.config = config
        self.sample_rate_hz = float(sample_rate_hz)
        self.f0_hz = float(f0_hz)
        self.n = len(config.cavities)
        options = dict(config.detector)
        threshold = options.pop("threshold", None)
        if threshold is not None:
            options["evaluator_options"] = {"threshold": threshold}
        self._detector_options = options
        self.detector = detector if detector is not None else Detector(**options)
        self.state = "running" if detector is not None else "learning"
        self._reference = []
        self.mode = mode
        self.laws = list(laws) if laws is not None else [None] * self.n
        self.readback = np.full(self.n, np.nan)        # the station's set points, MV/m
        self.written = np.full(self.n, np.nan)         # what socc wrote last, MV/m
        self._in_flight = np.zeros(self.n, np.int64)   # pulses since that write, until the read-back shows it
        self._refused = np.zeros(self.n, np.int64)     # pulses to wait after a refused write
        self.last_complete = None                      # time of the last complete pulse
        self.shape_errors = 0
        self.vector_sum = bool(vector_sum)
        self.station_law = None                        # vector-sum stations: StationSOCC
        self.station_readback = float("nan")           # the station's {P}SP, MV/m
        self.station_written = float("nan")
        self._station_in_flight = 0
        self._station_refused = 0
        self.unrecorded_beam = 0                       # pulses marked beam-unrecorded
        self._beam_told = -np.inf                      # when that was last logged
        if mode != "monitor":
            self.set_mode(mode)

    # -- inputs besides pulses --------------------------------------------------------------
    def set_mode(self, mode) -> None:
        """Change the mode; entering ``advise`` or ``control`` starts each cavity's law from the
        station's read-back set point (bumpless)."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; allowed: {list(MODES)}")
        if mode != "monitor":
            missing = [c for c in self.config.cavities if c not in self.config.limits]
            if missing:
                raise ValueError(f"mode {mode!r} needs the tested limit of every cavity ([limits]); missing: {missing}")
            if self.mode == "monitor":
                self.laws = [None] * self.n  # made from the read-back set points at the next pulse
                self.station_law = None
        self.mode = mode

    def _new_law(self, c):
        from ..control import SOCCController

        name = self.config.cavities[c]
        limit = self.config.limits.get(name)
        if limit is None:
            raise ValueError(f"cavity {name} has no [limits] entry: advise and control need its tested limit")
        hard_max = self.config.hard_max_of(name)
        start = self.readback[c] if np.isfinite(self.readback[c]) else 0.85 * limit
        start = min(start, 0.999 * limit)
        options = dict(self.config.socc)
        options.setdefault("max_rise", self.config.rise_limit)
        # the service's audit log keeps every write on disk; in memory a short ring is enough
        # (32 laws x 10,000 records would be 320,000 objects for the garbage collector to scan)
        options.setdefault("audit_size", 200)
        return SOCCController(start, limit, hard_max=max(hard_max, limit), **options)

    def set_readback(self, c, value) -> None:
        """The station's set point of cavity ``c`` (its ``SP`` PV), MV/m."""
        self.readback[c] = float(value)
        if np.isfinite(self.written[c]) and abs(self.readback[c] - self.written[c]) <= 1e-6:
            self.written[c] = np.nan   # socc's write has been applied
            self._in_flight[c] = 0

    def refused(self, c) -> None:
        """The station refused the last write to cavity ``c`` (None: to ``{P}SP``): do not retry blindly."""
        if c is None:
            self._station_refused = RETRY_PULSES
        else:
            self._refused[c] = RETRY_PULSES

    def set_station_readback(self, value) -> None:
        """The station's vector-sum set point (its ``{P}SP`` PV), MV/m."""
        self.station_readback = float(value)
        if np.isfinite(self.station_written) and abs(self.station_readback - self.station_written) <= 1e-6:
            self.station_written = float("nan")
            self._station_in_flight = 0

    def relearn(self) -> None:
        """Learn the reference anew from the next pulses (after an intervention)."""
        self.state = "learning"
        self._reference = []

    def on_tick(self, now) -> str:
        """Called regularly: ``holding`` when no complete pulse came for ``stale_s``."""
        if self.state in ("running", "learning") and self.last_complete is not None:
            if now - self.last_complete > self.config.stale_s:
                self.state = "holding"
        return self.state

    # -- pulses ---------------------------------------------------------------------------
    def batch_of(self, pulse) -> PulseBatch:
        """The one-pulse batch of an assembled pulse (NaN waveforms for absent cavities)."""
        channels = self.config.channels
        present = np.flatnonzero(pulse.present)
        lengths = [v.shape[-1] for v in pulse.parts.values()]
        n_samples = max(lengths) if lengths else 2
        if present.size:
            n_samples = pulse.parts[(channels.waveforms[0], 0, present[0])].shape[-1]
        waves = {}
        for name in channels.waveforms:
            if present.size == self.n:  # one conversion per waveform for all cavities
                wave = channels.combine_rows([pulse.parts[(name, 0, c)] for c in range(self.n)],
                                             [pulse.parts[(name, 1, c)] for c in range(self.n)])
            else:
                wave = np.full((self.n, n_samples), np.nan + 0j)
                if present.size:
                    wave[present] = channels.combine_rows([pulse.parts[(name, 0, c)] for c in present],
                                                          [pulse.parts[(name, 1, c)] for c in present])
            waves[name] = wave
        setpoint = np.where(np.isfinite(self.readback), self.readback, np.nan)
        beam = pulse.station_parts.get("beam_current")
        if beam is not None:  # a current of another length than the waveforms is not this pulse's
            beam = np.asarray(beam, float)
            beam = beam[None] if beam.shape == (n_samples,) and np.all(np.isfinite(beam)) else None
            if beam is not None:
                beam = np.maximum(beam, 0.0)  # a monitor's offset below zero is no current
        return PulseBatch(waves["forward"][None], waves["probe"][None],
                          reflected=waves["reflected"][None] if "reflected" in waves else None,
                          sample_rate_hz=self.sample_rate_hz, pulse_id=[pulse.pulse_id],
                          timestamp=[pulse.timestamp], setpoint=setpoint[None], cavities=self.config.cavities,
                          f0_hz=self.f0_hz, station=self.config.name, beam_current=beam)

    def on_pulse(self, pulse, now) -> PulseResult:
        """Decide one assembled pulse (see the module notes)."""
        n = self.n
        nan = np.full(n, np.nan)
        batch = self.batch_of(pulse)
        present = pulse.present
        if present.any():
            self.last_complete = now if present.all() else self.last_complete
            if self.state == "holding" and present.all():
                self.state = "running" if hasattr(self.detector, "reference_") else "learning"
        self._refused = np.maximum(self._refused - 1, 0)
        self._station_refused = max(self._station_refused - 1, 0)
        if self.state == "learning" or not hasattr(self.detector, "reference_"):
            return self._learn(pulse, batch, nan)
        before = getattr(self.detector, "unrecorded_beam_pulses_", 0)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UnrecordedBeamWarning)  # said here, at most once a minute
                decisions = self.detector.update(batch)
        except ValueError:  # the station changed its waveforms (length): learn anew
            self.shape_errors += 1
            self.relearn()
            return self._learn(pulse, batch, nan)
        if getattr(self.detector, "unrecorded_beam_pulses_", 0) > before:
            self.unrecorded_beam += 1
            if now - self._beam_told >= 60.0:
                self._beam_told = now
                _log.warning("pulse %d looks beam-loaded on most cavities, but the station publishes no beam "
                             "current ({P}BEAM:CURRENT): its cavities are judged on the decay alone and their set "
                             "points held (%d such pulses so far); publish the beam current", pulse.pulse_id, self.unrecorded_beam)
        status = decisions.status[0].astype(object)
        status[~present] = "missing"
        alarm = decisions.alarm[0] & present
        score = np.where(present, decisions.score[0], np.nan)
        half_bw = np.where(present, decisions.half_bandwidth[0] / (2 * np.pi), np.nan)
        result = PulseResult(pulse.pulse_id, pulse.timestamp, alarm, status.astype(str), score, half_bw, nan.copy(),
                             state=self.state, batch=batch, decided=bool(present.any()),
                             unsure=decisions.fault[0] == "beam-unrecorded")
        if self.mode != "monitor":
            if self.vector_sum:
                self._station(result, batch)
            else:
                self._laws(result, present)
        return result

    def _new_station_law(self, field):
        from ..control import StationSOCC

        names = self.config.cavities
        limits = np.array([self.config.limits[name] for name in names], float)
        hard = np.array([self.config.hard_max_of(name) or 1.1 * limit for name, limit in zip(names, limits)])
        share = field / self.station_readback
        if not (np.all(np.isfinite(share)) and np.all(share > 0)):
            return None   # a cavity without a field: wait for a pulse where every cavity has one
        options = dict(self.config.socc)
        options.setdefault("max_rise", self.config.rise_limit)
        options.setdefault("audit_size", 200)   # the audit log on disk keeps every write
        return StationSOCC(self.station_readback, limits, share, names=names, hard_max=np.maximum(hard, limits),
                           station_hard_max=self.config.station_hard_max, **options)

    def _station(self, result, batch):
        """The station law on one decided pulse (vector-sum stations)."""
        status, seen = result.status, self.station_readback
        field = flattop_field(batch.probe[0])
        if not np.isfinite(seen) or seen <= 0:
            return
        if self.station_law is None:
            self.station_law = self._new_station_law(np.where(status == "ok", field, np.nan))
            if self.station_law is None:
                return
        law = self.station_law
        if self.mode == "control":
            if np.isfinite(self.station_written) and self._station_in_flight < 3:
                self._station_in_flight += 1
            else:
                self.station_written = float("nan")
                if abs(seen - law.setpoint) > 1e-6:
                    law.follow(seen)
        in_service = status != "no-rf"   # a cavity without RF is out of the vector sum
        unsure = np.zeros(self.n, bool) if result.unsure is None else result.unsure
        valid = (status == "ok") & ~(unsure & ~result.alarm)
        if np.all(status == "missing"):
            law.update(None)
        else:
            usable = np.where(np.isin(status, ("ok", "reference")), field, np.nan)
            law.update(result.alarm.astype(bool), valid, field=usable, in_service=in_service, setpoint=seen)
        result.station_setpoint = law.setpoint
        result.setpoint[:] = law.expected_field
        result.station_reason = law.audit[-1].reason if law.audit else ""
        if self.mode != "control" or self.state != "running" or self._station_refused:
            return
        if np.isfinite(self.station_written):
            return
        backing_off = bool(np.any(result.alarm & (status == "ok"))) and law.setpoint < seen
        if not (np.all(valid[in_service]) or backing_off):   # a cavity it cannot judge: no rise; a quench: back off
            return
        ceiling = self.config.station_hard_max if self.config.station_hard_max is not None else np.inf
        target = min(law.setpoint, ceiling, seen + self.config.rise_limit)
        if target < law.setpoint - 1e-9:
            law.follow(target, f"clamped by the rise limit or hard maximum to {target:.4f} MV/m")
        if abs(target - seen) > 1e-9:
            result.station_write = float(target)
            self.station_written = float(target)
            self._station_in_flight = 0

    def _learn(self, pulse, batch, nan):
        status = np.where(pulse.present, "reference", "missing")
        if self._reference and batch.n_samples != self._reference[0].n_samples:
            self._reference = []  # the station changed its waveforms: start the collection again
        if pulse.present.any():  # a cavity whose waveforms are missing is learnt later (partial fit)
            self._reference.append(batch)
        if len(self._reference) >= int(self._detector_options.get("reference_pulses", 50)):
            reference = _stack(self._reference)
            try:
                from .._params import clone

                self.detector = clone(self.detector).fit(reference, partial=True)
                self.state = "running"
            except ValueError:  # not enough usable pulses (RF off): keep learning on fresh ones
                pass
            self._reference = []
        return PulseResult(pulse.pulse_id, pulse.timestamp, np.zeros(self.n, bool), status.astype(str), nan.copy(),
                           nan.copy(), nan.copy(), state="learning", batch=batch, decided=bool(pulse.present.any()))

    def _laws(self, result, present):
        status = result.status
        for c in range(self.n):
            if self.laws[c] is None:
                self.laws[c] = self._new_law(c)
            law = self.laws[c]
            seen = self.readback[c]
            if self.mode != "control" or not np.isfinite(seen):
                continue
            if np.isfinite(self.written[c]):
                if self._in_flight[c] < 3:
                    self._in_flight[c] += 1    # still on its way: the read-back lags a pulse or two
                    continue
                else:
                    self.written[c] = np.nan   # never applied: the station keeps its own
            # someone else moved the set point (an operator, the station's clamp): follow it
            if abs(seen - law.setpoint) > 1e-6:
                law.follow(seen)
        unsure = np.zeros(self.n, bool) if result.unsure is None else result.unsure
        for c, law in enumerate(self.laws):
            if status[c] == "missing":
                law.update(None)
            elif status[c] in ("reference", "no-rf", "invalid") or (unsure[c] and not result.alarm[c]):
                law.update(False, valid=False)   # unsure: hold (an alarm still backs off)
            else:
                law.update(bool(result.alarm[c]), valid=True)
            result.setpoint[c] = law.setpoint
            result.reasons[c] = law.audit[-1].reason if law.audit else ""
        if self.mode != "control" or self.state != "running":
            return
        for c, law in enumerate(self.laws):
            if status[c] != "ok" or self._refused[c] or not np.isfinite(self.readback[c]):
                continue
            hard_max = self.config.hard_max_of(self.config.cavities[c])
            target = min(law.setpoint, hard_max, self.readback[c] + self.config.rise_limit)
            if target < law.setpoint - 1e-9:  # what the station will really run
                law.follow(target, f"clamped by the rise limit or hard maximum to {target:.4f} MV/m")
            if abs(target - self.readback[c]) > 1e-9:
                result.writes[c] = float(target)
                self.written[c] = float(target)
                self._in_flight[c] = 0
