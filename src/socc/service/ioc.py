"""``socc ioc``: socc's simulated station served over PV Access as the contract says.

At ``rate`` pulses per second the station simulator (:mod:`socc.cavity`) fires one pulse with
the current set points and posts every waveform (``{P}{C}:PROBE:I/Q``, ``FWD``, ``REFL``,
float64 MV/m) with the pulse's time and its number in ``timeStamp.userTag``. A write to
``{P}{C}:SP`` takes effect from the next pulse; the station keeps its own hard limit and refuses
writes above it (a put error). Scenarios (``--scenario``) bring quench limits, faults and an
operator's set-point moves; ``--truth FILE`` records what the simulator knew of every pulse it
served (:mod:`socc.io.truth_file`), ``write_config`` a station configuration for ``socc serve``
with the tested limits (the true ones off by up to ``limiter_error``).
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from .channels import ChannelMap
from .config import ServiceConfig, dump_config
from .pvs import INVALID, NO_ALARM, stamp

__all__ = ["SimulatedIOC", "ReplayIOC"]

_log = logging.getLogger("socc.ioc")


class SimulatedIOC:
    """A simulated RF station on PV Access (see the module notes).

    Parameters
    ----------
    prefix : str
    n_cavities : int
    seed : int
    scenario : str
        A scenario of :mod:`socc.cavity.scenarios`.
    rate : float
        Pulses per second.
    pulses : int, optional
        Stop after this many pulses.
    truth : path, optional
        Write the truth file of the served pulses.
    hard_max : float, optional
        The station's own ceiling of a set point, MV/m (default 1.2 x the highest true limit).
    limiter_error : float
        How far the tested limits written by :meth:`write_config` are off the true ones.
    first_pulse_id : int
        The pulse number of the first pulse (a restarted IOC starts again from it).
    server_conf : dict, optional
        p4p server configuration (default: the process environment).
    isolate : bool
        Serve on loopback with a random port only (tests); the configuration a client needs
        is then :attr:`conf`, once :attr:`started` is set.
    beam_pv : bool, optional
        Publish ``{P}BEAM:CURRENT`` (default: when the scenario has beam). False serves a
        station with beam that does not publish its current (what socc must then say).
    station_type : {"per-cavity", "vector-sum"}
        ``vector-sum``: one klystron and a fixed distribution (European XFEL); the station
        publishes ``{P}SP`` (the vector-sum set point) instead of ``{P}{C}:SP``.
    """

    def __init__(self, prefix, n_cavities, seed=0, *, scenario="nominal", rate=10.0, pulses=None, truth=None,
                 hard_max=None, limiter_error=0.05, first_pulse_id=1, server_conf=None, channels=None, isolate=False,
                 beam_pv=None, station_type="per-cavity"):
        from ..cavity import Station
        from ..cavity.scenarios import make_scenario

        if not rate > 0:
            raise ValueError(f"rate must be > 0 pulses per second, got {rate!r}")
        self.prefix = prefix
        self.rate = float(rate)
        self.pulses = pulses
        self.rng = np.random.default_rng(seed)
        from ..cavity.scenarios import station_plan

        self.config, self.scenario = make_scenario(scenario, n_cavities, self.rng, station_type=station_type,
                                                   names=tuple(f"C{i + 1}" for i in range(n_cavities)))
        self.station = Station(self.config, self.rng)
        self.channels = channels or ChannelMap()
        limits = self.config.quench_limit
        self.tested = limits * (1 + np.random.default_rng(seed + 1).uniform(-limiter_error, limiter_error, len(limits)))
        self.hard_max = 1.2 * float(limits.max()) if hard_max is None else float(hard_max)
        self.setpoint = station_plan(self.scenario.base, self.config).copy()
        self._planned = self.setpoint.copy()
        self.first_pulse_id = int(first_pulse_id)
        self.served = 0
        self.stopping = threading.Event()
        self.truth_path = truth
        self.server_conf = server_conf
        self.isolate = bool(isolate)
        self.started = threading.Event()
        self.resumed = threading.Event()
        self.resumed.set()
        self.writes = []  # (cavity, value, accepted) of every put, for tests and logs
        self._lock = threading.Lock()
        has_beam = getattr(self.scenario, "has_beam", False)
        self.publishes_beam = has_beam if beam_pv is None else bool(beam_pv)
        self._make_pvs()

    @property
    def names(self):
        return self.config.names

    @property
    def vector_sum(self) -> bool:
        return self.config.vector_sum

    def _make_pvs(self):
        from p4p.nt import NTScalar
        from p4p.server.thread import SharedPV

        now = stamp(time.time())
        self._wave_nt = NTScalar("ad", display=True)
        self._scalar_nt = NTScalar("d", display=True)
        self.pvs, self.waveforms, self.sp = {}, [], []
        for c, name in enumerate(self.names):
            entry = {}
            for (wave, part), pv_name in self.channels.waveform_pvs(self.prefix, name).items():
                pv = SharedPV(nt=self._wave_nt, initial={"value": np.zeros(2), "display.units": "MV/m",
                                                          "timeStamp": now, "alarm.severity": INVALID})
                entry[(wave, part)] = pv
                self.pvs[pv_name] = pv
            self.waveforms.append(entry)
        # the set points: one per cavity, or the vector sum's ({P}SP)
        names = [None] if self.vector_sum else self.names
        for c, name in enumerate(names):
            sp = SharedPV(nt=self._scalar_nt, initial={"value": float(self.setpoint[c]), "display.units": "MV/m",
                                                       "timeStamp": now})
            sp.put(self._put_setpoint(c))
            self.sp.append(sp)
            key = self.channels.pv("station_setpoint", self.prefix) if name is None else \
                self.channels.pv("setpoint", self.prefix, name)
            self.pvs[key] = sp
        self.beam_pv = None
        if self.publishes_beam:
            self.beam_pv = SharedPV(nt=self._wave_nt, initial={"value": np.zeros(2), "display.units": "mA",
                                                                "timeStamp": now, "alarm.severity": INVALID})
            self.pvs[self.channels.pv("beam_current", self.prefix)] = self.beam_pv
        for key, value, units in zip(("sample_rate", "rf_frequency"), self._station_values(), ("Hz", "Hz")):
            self.pvs[self.channels.pv(key, self.prefix)] = SharedPV(
                nt=self._scalar_nt, initial={"value": float(value), "display.units": units, "timeStamp": now})

    def _station_values(self):
        return self.config.timing.sample_rate_hz, self.config.cavity.f0_hz

    def _put_setpoint(self, c):
        def handler(pv, op):
            try:
                value = float(op.value())
            except (TypeError, ValueError):
                op.done(error="the set point must be a number")
                return
            if not (np.isfinite(value) and 0 <= value <= self.hard_max):
                self.writes.append((c, value, False))
                op.done(error=f"refused: {value:g} MV/m is outside the station's limits [0, {self.hard_max:g}] MV/m")
                return
            with self._lock:
                self.setpoint[c] = value
            self.writes.append((c, value, True))
            pv.post({"value": value, "timeStamp": stamp(time.time())})
            op.done()
        return handler

    def write_config(self, path) -> None:
        """A station configuration for ``socc serve``: names, tested limits, hard maxima."""
        config = ServiceConfig(cavities=self.names, limits={n: round(float(v), 3) for n, v in zip(self.names, self.tested)},
                               hard_max={n: round(1.1 * float(v), 3) for n, v in zip(self.names, self.tested)},
                               station_type=self.config.station_type)
        with open(path, "w") as handle:
            handle.write(f"# written by socc ioc for prefix {self.prefix!r}\n" + dump_config(config))

    # -- serving ---------------------------------------------------------------------------
    def _fire(self, index):
        """Simulate pulse ``index`` and post its waveforms; returns the record."""
        from ..cavity.scenarios import run_pulse

        used = {}

        def setpoint_of(planned):
            with self._lock:
                moved = np.abs(planned - self._planned) > 1e-9  # the scenario's operator moved a set point
                self._planned = planned.copy()
                self.setpoint[moved] = planned[moved]
                used["setpoint"], used["moved"] = self.setpoint.copy(), moved
            return used["setpoint"]

        record = run_pulse(self.scenario, self.station, index, setpoint=setpoint_of)
        setpoint = used["setpoint"]
        for c in np.flatnonzero(used["moved"]):
            self.sp[c].post({"value": float(setpoint[c]), "timeStamp": stamp(time.time())})
        pulse_id = self.first_pulse_id + index
        when = stamp(time.time(), pulse_id)
        self._post_waveforms({"probe": record.probe, "forward": record.forward, "reflected": record.reflected}, when)
        self._post_beam(record.beam_current, when)
        return pulse_id, when, setpoint, record

    def _post_beam(self, current, when):
        if self.beam_pv is not None:
            current = np.zeros(self.config.timing.n_samples) if current is None else current
            self.beam_pv.post({"value": np.asarray(current, float), "timeStamp": when, "alarm.severity": NO_ALARM})

    def _post_waveforms(self, waves, when):
        """Every waveform of one pulse, each split into its two PVs once for all cavities."""
        split = {name: self.channels.split(wave) for name, wave in waves.items()}
        for c, entry in enumerate(self.waveforms):
            for (wave, part), pv in entry.items():
                pv.post({"value": split[wave][part][c], "timeStamp": when, "alarm.severity": NO_ALARM})

    def run(self):
        """Serve until ``pulses`` are done or :meth:`stop`."""
        from p4p.server import Server

        truth = None
        if self.truth_path is not None:
            from ..io.truth_file import TruthWriter

            truth = TruthWriter(self.truth_path, self.names, self.config.quench_limit, overwrite=True)
        kws = {"isolate": True} if self.isolate else (
            {} if self.server_conf is None else {"conf": self.server_conf, "useenv": False})
        complete = False
        pending = None   # the last pulse fired, its truth written before the next fires
        try:
            with Server(providers=[self.pvs], **kws) as server:
                self.server = server
                self.conf = server.conf()
                self.started.set()
                while not self.resumed.wait(0.05):  # paused (tests): serve the PVs, fire no pulse yet
                    if self.stopping.is_set():
                        return
                start = time.monotonic()
                index = 0
                while not self.stopping.is_set() and (self.pulses is None or index < self.pulses):
                    delay = start + index / self.rate - time.monotonic()
                    if delay > 0 and self.stopping.wait(delay):
                        break
                    if truth is not None and pending is not None:
                        self._write_truth(truth, *pending)  # the last pulse's, before this one fires
                    pending = self._fire(index)
                    index += 1
                    self.served = index
                complete = self.pulses is not None and index >= self.pulses
        finally:
            if truth is not None:
                if pending is not None:
                    self._write_truth(truth, *pending)
                truth.close(complete=complete)

    def _write_truth(self, truth, pulse_id, when, _setpoint, record):  # (a _fire result)
        from ..truth import Truth

        if record is None:
            return
        seconds = when["secondsPastEpoch"] + when["nanoseconds"] * 1e-9
        timing = self.config.timing
        field = np.abs(record.probe[:, timing.fill_end:timing.flattop_end]).mean(axis=1)
        truth.append(pulse_id, seconds, record.setpoint, Truth.from_records([record], self.config.quench_limit), field)

    def stop(self):
        self.stopping.set()


class ReplayIOC(SimulatedIOC):
    """A recorded archive served as a live station: each pulse with its own number and time.

    Set-point writes are accepted (and recorded in :attr:`writes`) but cannot change recorded
    pulses. The waveforms are those of the archive, so ``socc serve`` decides what ``socc
    detect`` decides on the file.
    """

    def __init__(self, prefix, archive, *, rate=10.0, pulses=None, server_conf=None, isolate=False, hard_max=None,
                 paused=False):
        from ..io import open_archive

        self.archive = open_archive(archive)
        info = self.archive.info
        self.prefix = prefix
        self.rate = float(rate)
        self.pulses = info.n_pulses if pulses is None else min(int(pulses), info.n_pulses)
        self.channels = ChannelMap()
        self._names = tuple(info.cavities)
        self._sample_rate_hz, self._f0_hz = info.sample_rate_hz, info.f0_hz
        self.hard_max = float("inf") if hard_max is None else float(hard_max)
        first = self.archive.batch(0, 1)
        sp = first.setpoint_per_cavity()
        self.setpoint = np.nan_to_num(sp[0]) if sp is not None else np.zeros(info.n_cavities)
        self.served = 0
        self.stopping = threading.Event()
        self.truth_path = None
        self.server_conf = server_conf
        self.isolate = bool(isolate)
        self.started = threading.Event()
        self.resumed = threading.Event()
        if not paused:
            self.resumed.set()
        self.writes = []
        self._lock = threading.Lock()
        self.publishes_beam = info.has_beam
        self._make_pvs()

    @property
    def names(self):
        return self._names

    vector_sum = False   # a replayed archive is served with per-cavity set points

    def _station_values(self):
        return self._sample_rate_hz, self._f0_hz

    def _fire(self, index):
        batch = self.archive.batch(index, index + 1)
        pulse_id = int(batch.pulse_id[0])
        when = stamp(float(batch.timestamp[0]), pulse_id)
        reflected = batch.reflected if batch.reflected is not None else batch.probe - batch.forward
        self._post_waveforms({"probe": batch.probe[0], "forward": batch.forward[0], "reflected": reflected[0]}, when)
        self._post_beam(None if batch.beam_current is None else batch.beam_current[0], when)
        return pulse_id, when, None, None

    def run(self):
        try:
            super().run()
        finally:
            self.archive.close()
