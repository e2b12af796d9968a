"""``socc serve``: the quench detector and SOCC on a live station over EPICS PV Access.

Threads: p4p's client calls back with every waveform update (queued with its arrival time);
one engine thread assembles pulses (:mod:`.assembly`), decides them (:mod:`.engine`) and posts
socc's PVs (:mod:`.pvs`); a writer thread makes the set-point puts (a put that blocks or fails
never stalls the decisions; a refused one is reported and not retried blindly); a recorder
process appends to the rotating archives (:mod:`.recorder`; HDF5 holds the interpreter lock, so
it works outside the decisions' process). The compiled kernels run on one thread unless
``NUMBA_NUM_THREADS`` says otherwise: a station's service is budgeted one core, and kernels split
over threads wait for their slowest part when the other core is busy. Puts to socc's own PVs (MODE,
RELEARN) are validated, checked against the access-security file and written to the audit log,
then applied by the engine thread. The service survives restarts of the station IOC and of the
network (the client reconnects; a restarted pulse counter starts a fresh assembly; stale data
mean ``holding``) and its own (``--state FILE`` keeps the learnt reference).
"""

from __future__ import annotations

import logging
import pickle
import queue
import threading
import time
from pathlib import Path

import numpy as np

from .access import AccessControl
from .assembly import STATION, PulseAssembler
from .audit import AuditLog
from .engine import MODES, StationEngine
from .pvs import ServicePVs

__all__ = ["StationService", "StationUnreachable"]

_log = logging.getLogger("socc.service")
STATE_FORMAT = "socc-service-state"


def _freeze_long_lived():
    """Move what exists now (libraries, kernels, the reference) out of the garbage collector's
    reach: a full collection over them takes some 0.1 s, a pause the decisions would wait for."""
    import gc

    gc.collect()
    gc.freeze()


class StationUnreachable(RuntimeError):
    """The station's PVs did not answer in time."""


class StationService:
    """One station's ``socc serve``.

    Parameters
    ----------
    prefix : str
        The station prefix ``{P}`` (ends in ``:``).
    config : ServiceConfig
    mode : str
        Starting mode (:data:`~socc.service.engine.MODES`).
    acf : path, optional
        EPICS access-security file for the writable PVs.
    archive : path, optional
        Folder for the rotating pulse archives.
    state_file : path, optional
        Where the learnt reference and the laws' evidence are kept across restarts.
    audit : path, optional
        The audit log (JSON lines); default: the ``socc.audit`` logger.
    client_conf, server_conf : dict, optional
        p4p configuration (EPICS_PVA_* keys) of the client and the server; default: the
        process environment.
    isolate : bool
        socc's own PVs on loopback with a random port only (tests): see :attr:`conf` once
        :attr:`ready` is set.
    """

    def __init__(self, prefix, config, *, mode="monitor", acf=None, archive=None, state_file=None, audit=None,
                 client_conf=None, server_conf=None, discovery_timeout=None, isolate=False):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode != "monitor":
            missing = [c for c in config.cavities if c not in config.limits]
            if missing:
                raise ValueError(f"mode {mode!r} needs the tested limit of every cavity ([limits]); missing: {missing}")
        self.prefix = prefix
        self.config = config
        self.mode = mode
        self.access = AccessControl(acf, group=config.access_group)
        self.archive = None if archive is None else Path(archive)
        self.state_file = None if state_file is None else Path(state_file)
        self.audit = AuditLog(audit)
        self.client_conf, self.server_conf = client_conf, server_conf
        self.isolate = bool(isolate)
        self.discovery_timeout = discovery_timeout
        self.commands = queue.Queue()
        self.parts = queue.Queue()
        self.writes = queue.Queue()
        self.recorder = None
        self.stopping = threading.Event()
        self.ready = threading.Event()
        self.missed = 0
        self.latencies = []          # the last 10,000 latencies, ms (bounded)
        self.heartbeat = 0
        self.recorder_dropped = 0
        self.errors = 0
        self.vector_sum = False
        self.engine = None
        self._subscriptions = []
        self._threads = []
        self._fetching = threading.Event()   # a get of set points nobody has seen is under way
        self._unseen_since = None           # when cavities without a set-point readback were first noticed
        self._fetched_note = set()          # cavities already logged as fetched by a get

    # -- start-up ---------------------------------------------------------------------------
    def _get(self, name, timeout):
        return self.context.get(name, timeout=timeout)["value"]  # raw Values (nt=False): no unwrap per update

    def _discover(self):
        """Wait for the station: its sample rate, RF frequency, which set points it has, beam."""
        started = time.monotonic()
        channels = self.config.channels
        while not self.stopping.is_set():
            try:
                rate = float(self._get(channels.pv("sample_rate", self.prefix), 2.0))
                f0 = float(self._get(channels.pv("rf_frequency", self.prefix), 2.0))
                break
            except Exception as error:  # TimeoutError, Disconnected: the station is not (yet) there
                if self.discovery_timeout is not None and time.monotonic() - started > self.discovery_timeout:
                    raise StationUnreachable(f"station {self.prefix}: {channels.pv('sample_rate', self.prefix)} did "
                                             f"not answer within {self.discovery_timeout:g} s ({error})") from None
                _log.info("waiting for station %s (%s)", self.prefix, error)
        else:
            return None
        kind = self.config.station_type
        if kind == "auto":
            try:
                self._get(channels.pv("setpoint", self.prefix, self.config.cavities[0]), 1.0)
                kind = "per-cavity"
            except Exception:
                kind = "vector-sum"
        self.vector_sum = kind == "vector-sum"
        if self.vector_sum:
            _log.info("station %s is a vector-sum station: the SOCC law acts on %s", self.prefix,
                      channels.pv("station_setpoint", self.prefix))
        try:
            self._get(channels.pv("beam_current", self.prefix), 0.5)
            self.has_beam = True
        except Exception:
            self.has_beam = False
        return rate, f0

    def _load_state(self, rate):
        if self.state_file is None or not self.state_file.exists():
            return None
        try:
            with open(self.state_file, "rb") as handle:
                state = pickle.load(handle)
        except Exception as error:
            _log.warning("state file %s unreadable (%s): learning anew", self.state_file, error)
            return None
        if (state.get("format") != STATE_FORMAT or tuple(state.get("cavities", ())) != self.config.cavities
                or state.get("sample_rate_hz") != rate or state.get("prefix") != self.prefix):
            _log.warning("state file %s belongs to another station or rate: learning anew", self.state_file)
            return None
        return state

    def save_state(self):
        """Keep the learnt reference and the laws' evidence (atomically: a rename)."""
        if self.state_file is None or self.engine is None or not hasattr(self.engine.detector, "reference_"):
            return
        state = {"format": STATE_FORMAT, "version": 1, "prefix": self.prefix, "cavities": self.config.cavities,
                 "sample_rate_hz": self.engine.sample_rate_hz, "detector": self.engine.detector,
                 "proven": [None if law is None else law.proven for law in self.engine.laws], "saved": time.time()}
        temporary = self.state_file.with_name(self.state_file.name + ".partial")
        with open(temporary, "wb") as handle:
            pickle.dump(state, handle)
        temporary.replace(self.state_file)

    def _warm_up(self, rate):
        """Compile and exercise the detector's kernels before the first live pulse."""
        from ..cavity import PulseTiming, Station, StationConfig
        from ..cavity.scenarios import records_to_batch
        from ..detect import Detector

        rng = np.random.default_rng(0)
        config = StationConfig.tesla(2, rng, timing=PulseTiming(sample_rate_hz=rate))
        station = Station(config, rng)
        batch = records_to_batch([station.step(0.8 * config.quench_limit) for _ in range(12)], config)
        options = dict(self.engine._detector_options, reference_pulses=10)
        detector = Detector(**options).fit(batch)
        detector.update(batch.select(slice(10, 12)))
        detector.update(batch.select(11))

    def _make_pvs(self):
        pvs = ServicePVs(self.prefix, self.config.cavities, vector_sum=self.vector_sum, mode=self.mode,
                         put_mode=self._put_mode, put_relearn=self._put_relearn)
        from p4p.server import Server

        self.pvs = pvs
        kws = {"isolate": True} if self.isolate else (
            {} if self.server_conf is None else {"conf": self.server_conf, "useenv": False})
        self.server = Server(providers=[pvs.pvs], **kws)
        self.conf = self.server.conf()

    # -- puts to socc's PVs -------------------------------------------------------------------
    def _who(self, op):
        return f"{op.account()}@{op.peer()}"

    def _put_mode(self, pv, op):
        value = op.value()
        raw = value.raw if hasattr(value, "raw") else value
        index = raw["value.index"] if "value.index" in raw else None
        name = MODES[index] if isinstance(index, int) and 0 <= index < len(MODES) else str(value)
        if name not in MODES:
            op.done(error=f"unknown mode {name!r}; allowed: {list(MODES)}")
            return
        if not self.access.allows(op.account(), op.peer(), f"{self.prefix}SOCC:MODE"):
            self.audit.record(self._who(op), "mode refused", to=name, why="access security (ACF) denies this writer")
            op.done(error=f"access denied: {op.account()} at {op.peer()} may not change the mode")
            return
        if name != "monitor":
            missing = [c for c in self.config.cavities if c not in self.config.limits]
            if missing:
                op.done(error=f"mode {name!r} needs [limits] for every cavity; missing: {missing}")
                return
        self.audit.record(self._who(op), "mode", to=name, why=f"put to {self.prefix}SOCC:MODE")
        self.commands.put(("mode", name))
        self.pvs.post_mode(name)
        op.done()

    def _put_relearn(self, pv, op):
        if not self.access.allows(op.account(), op.peer(), f"{self.prefix}SOCC:RELEARN"):
            op.done(error=f"access denied: {op.account()} at {op.peer()} may not ask for a re-learn")
            return
        self.audit.record(self._who(op), "relearn", why=f"put to {self.prefix}SOCC:RELEARN")
        self.commands.put(("relearn", None))
        op.done()

    # -- subscriptions --------------------------------------------------------------------------
    def _subscribe(self):
        channels = self.config.channels
        for c, cavity in enumerate(self.config.cavities):
            for (name, part), pv in channels.waveform_pvs(self.prefix, cavity).items():
                self._subscriptions.append(self.context.monitor(
                    pv, self._on_part(name, part, c), notify_disconnect=True))
            if not self.vector_sum:
                self._subscriptions.append(self.context.monitor(
                    channels.pv("setpoint", self.prefix, cavity), self._on_readback(c), notify_disconnect=True))
        if self.vector_sum:
            self._subscriptions.append(self.context.monitor(
                channels.pv("station_setpoint", self.prefix), self._on_readback(None), notify_disconnect=True))
        if self.has_beam:
            self._subscriptions.append(self.context.monitor(
                channels.pv("beam_current", self.prefix), self._on_part("beam_current", 0, STATION),
                notify_disconnect=True))

    def _on_part(self, name, part, cavity):
        def callback(value):
            now = time.monotonic()
            if isinstance(value, Exception):  # Disconnected, RemoteError: the assembly's timeout handles it
                return
            if value["alarm.severity"] >= 3:  # INVALID: the value carries no data (e.g. an IOC's placeholder)
                return
            stamp = value["timeStamp"]
            seconds = stamp["secondsPastEpoch"] + stamp["nanoseconds"] * 1e-9
            self.parts.put((name, part, cavity, stamp["userTag"], seconds, value["value"], now))
        return callback

    def _check_readbacks(self, now, grace=2.0):
        """A cavity whose ``SP`` never sent a value is never controlled, silently: p4p's client
        can lose a subscription's first update (its ``Subscription._event`` runs before the
        subscription is stored: "Lost Subscription update"), and a set point that does not change
        sends no other. After ``grace`` seconds such set points are read with a get, in a thread,
        again every heartbeat until they come; each is logged once."""
        if self.engine is None:
            return
        if self.vector_sum:
            unseen = [None] if not np.isfinite(self.engine.station_readback) else []
        else:
            unseen = [c for c in range(self.engine.n) if not np.isfinite(self.engine.readback[c])]
        if not unseen:
            self._unseen_since = None
            return
        if self._unseen_since is None:
            self._unseen_since = now
        if now - self._unseen_since < grace or self._fetching.is_set():
            return
        self._fetching.set()
        names = ["station" if c is None else self.config.cavities[c] for c in unseen]
        pvs = [self.config.channels.pv("station_setpoint", self.prefix) if c is None else
               self.config.channels.pv("setpoint", self.prefix, name) for c, name in zip(unseen, names)]

        def fetch():
            try:
                values = self.context.get(pvs, timeout=2.0, throw=False)
                for c, name, pv, value in zip(unseen, names, pvs, values):
                    if isinstance(value, Exception) or value["alarm.severity"] >= 3:
                        continue
                    if name not in self._fetched_note:
                        self._fetched_note.add(name)
                        _log.warning("no update from %s since subscribing: its set point was read with a get", pv)
                    self.commands.put(("readback", (c, self.config.channels.setpoint_in(value["value"]))))
            except Exception:  # the station may be away: the next heartbeat tries again
                _log.debug("set-point get failed", exc_info=True)
            finally:
                self._fetching.clear()

        threading.Thread(target=fetch, name="socc-readback-get", daemon=True).start()

    def _on_readback(self, cavity):
        def callback(value):
            if not isinstance(value, Exception) and value["alarm.severity"] < 3:
                self.commands.put(("readback", (cavity, self.config.channels.setpoint_in(value["value"]))))
        return callback

    # -- threads ----------------------------------------------------------------------------
    def _writer(self):
        """The set-point puts of each pulse in one concurrent put (no get before it)."""
        while True:
            batch = [self.writes.get()]
            while True:
                try:
                    batch.append(self.writes.get_nowait())
                except queue.Empty:
                    break
            done = any(item is None for item in batch)
            batch = [item for item in batch if item is not None]
            if batch:
                names = [pv for _, pv, _, _, _ in batch]
                values = [{"value": self.config.channels.setpoint_out(v)} for _, _, v, _, _ in batch]
                results = self.context.put(names, values, timeout=2.0, throw=False, get=False)
                for (cavity, pv, value, reason, pulse_id), outcome in zip(batch, results):
                    name = "station" if cavity is None else self.config.cavities[cavity]
                    if isinstance(outcome, Exception):
                        self.commands.put(("refused", cavity))
                        self.audit.record("socc", "setpoint refused", cavity=name, pv=pv, to=value,
                                          pulse_id=pulse_id, why=reason, error=str(outcome))
                        _log.warning("the station refused %s = %.4f: %s", pv, value, outcome)
                    else:
                        self.audit.record("socc", "setpoint", cavity=name, pv=pv, to=value, pulse_id=pulse_id,
                                          why=reason)
            if done:
                return

    def _command(self, kind, payload):
        if kind == "mode":
            self.engine.set_mode(payload)
            self.mode = payload
        elif kind == "relearn":
            self.engine.relearn()
        elif kind == "readback":
            if payload[0] is None:
                self.engine.set_station_readback(payload[1])
            else:
                self.engine.set_readback(*payload)
        elif kind == "refused":
            self.engine.refused(payload)

    def _handle(self, pulse):
        learning = self.engine.state == "learning"
        result = self.engine.on_pulse(pulse, time.monotonic())
        if learning and self.engine.state == "running":
            _freeze_long_lived()  # the fitted reference joins the long-lived objects
        if not result.decided:
            self.missed += 1
        self.pvs.post_pulse(result, self.missed, station_setpoint=result.station_setpoint if self.vector_sum else None)
        latency = (time.monotonic() - pulse.last_arrival) * 1e3
        self.pvs.post_latency(latency, result.pulse_id, result.timestamp)
        self.latencies.append(latency)
        if len(self.latencies) > 10_000:
            del self.latencies[:5_000]
        for c, value in result.writes.items():
            pv = self.config.channels.pv("setpoint", self.prefix, self.config.cavities[c])
            self.writes.put((c, pv, value, result.reasons.get(c, ""), result.pulse_id))
        if result.station_write is not None:
            pv = self.config.channels.pv("station_setpoint", self.prefix)
            self.writes.put((None, pv, result.station_write, result.station_reason, result.pulse_id))
        if self.recorder is not None and result.batch is not None:
            self.recorder.append(result.batch, {"alarm": result.alarm.astype(np.int8)[None],
                                                "score": np.asarray(result.score, float)[None],
                                                "status": np.asarray(result.status, dtype=object)[None]})

    def _engine_loop(self):
        state = None
        beat = time.monotonic()
        saved = time.monotonic()
        assembler = self.assembler
        while not self.stopping.is_set():
            try:
                item = self.parts.get(timeout=0.005)
            except queue.Empty:
                item = None
            ready = []
            while item is not None:
                name, part, cavity, tag, seconds, value, arrival = item
                ready += assembler.add(name, part, cavity, tag, seconds, value, arrival)
                try:
                    item = self.parts.get_nowait()
                except queue.Empty:
                    item = None
            while True:
                try:
                    self._command(*self.commands.get_nowait())
                except queue.Empty:
                    break
            now = time.monotonic()
            ready += assembler.poll(now)
            for pulse in ready:
                try:
                    self._handle(pulse)
                except Exception:  # one bad pulse must not end the service: logged and counted
                    self.errors += 1
                    self.missed += 1
                    _log.exception("pulse %s could not be decided", pulse.pulse_id)
            if self.engine.on_tick(now) != state:
                state = self.engine.state
                self.pvs.post_state(state)
            if now - beat >= self.config.heartbeat_s:
                beat = now
                self.heartbeat += 1
                self.pvs.post_heartbeat(self.heartbeat)
                self._check_readbacks(now)
            if now - saved >= 60.0:
                saved = now
                self.save_state()

    # -- run --------------------------------------------------------------------------------
    def run(self):
        """Serve until :meth:`stop` (or a signal the caller turns into it)."""
        from p4p.client.thread import Context

        import os

        import numba

        if "NUMBA_NUM_THREADS" not in os.environ:
            numba.set_num_threads(1)  # this thread's kernels: one core per station (see the module notes)
        kws = {} if self.client_conf is None else {"conf": self.client_conf, "useenv": False}
        self.context = Context("pva", nt=False, **kws)
        try:
            found = self._discover()
            if found is None:
                return
            rate, f0 = found
            self._make_pvs()
            self.pvs.post_state("starting")
            state = self._load_state(rate)
            detector = None if state is None else state["detector"]
            self.engine = StationEngine(self.config, rate, f0, mode=self.mode, detector=detector,
                                        vector_sum=self.vector_sum)
            if state is not None and self.mode != "monitor":
                for law, proven in zip(self.engine.laws, state.get("proven", [])):
                    if law is not None and proven is not None:
                        law.proven = proven
            self._warm_up(rate)
            parts = [(name, part) for name in self.config.channels.waveforms for part in (0, 1)]
            self.assembler = PulseAssembler(len(self.config.cavities), parts,
                                            ("beam_current",) if self.has_beam else (),
                                            timeout_s=self.config.assembly_timeout_s)
            self._threads = [threading.Thread(target=self._writer, name="socc-writer", daemon=True)]
            if self.archive is not None:
                from .recorder import RecorderProcess

                station = self.config.name or self.prefix.strip(":").replace(":", "-")
                self.recorder = RecorderProcess(self.archive, station=station, rotate_mb=self.config.rotate_mb,
                                                rotate_minutes=self.config.rotate_minutes)
            for thread in self._threads:
                thread.start()
            self._subscribe()
            self.pvs.post_state(self.engine.state)
            _freeze_long_lived()
            self.ready.set()
            self._engine_loop()
        finally:
            self._shutdown()

    def stop(self):
        self.stopping.set()

    def _shutdown(self):
        # The subscriptions end with the context (closed last): p4p's Context.close stops its
        # callback workers first, then cancels every operation. Closing each Subscription while a
        # worker pops it can deadlock: the pop may drop the subscription's last reference with the
        # GIL held, and its destructor waits for the client's event thread, which waits for the
        # GIL (seen with p4p 4.3.0 / pvxs 1.5 in the test suite).
        self._subscriptions = []
        self.writes.put(None)
        for thread in self._threads:
            thread.join(timeout=10)
        if self.recorder is not None:
            self.recorder.close()
            self.archive_files = list(self.recorder.closed_files)
            self.recorder_dropped = self.recorder.dropped
        if self.engine is not None:
            try:
                self.save_state()
            except OSError as error:
                _log.warning("could not save the state to %s: %s", self.state_file, error)
            self.engine.state = "stopped"
            if hasattr(self, "pvs"):
                self.pvs.post_state("stopped")
        if hasattr(self, "server"):
            self.server.stop()
        self.context.close()
        self.audit.close()
