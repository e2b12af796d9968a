"""socc serve against socc ioc on isolated loopback servers (p4p), as the contract says."""

import contextlib
import json

import numpy as np
import pytest
from conftest import service_config

from socc.service.ioc import ReplayIOC, SimulatedIOC
from socc.service.serve import StationService

PREFIX = "TEST:A1:"


def _context(conf):
    from p4p.client.thread import Context

    return Context("pva", conf=conf, useenv=False)


@pytest.fixture
def station(running):
    ioc = SimulatedIOC(PREFIX, 3, seed=4, rate=40.0, isolate=True)
    with running(ioc):
        ioc.started.wait(10)
        yield ioc


def test_serve_publishes_the_contract_pvs_and_controls(station, running, until, tmp_path):
    audit = tmp_path / "audit.jsonl"
    service = StationService(PREFIX, service_config(station), mode="control", client_conf=station.conf, isolate=True,
                             audit=audit)
    with running(service):
        service.ready.wait(120)
        with _context(service.conf) as client:
            until(lambda: str(client.get(PREFIX + "SOCC:STATE")) == "running", what="state running")
            until(lambda: len(station.writes) > 5, what="set-point writes")
            alarm = client.get(PREFIX + "C1:SOCC:ALARM")
            status = client.get(PREFIX + "C1:SOCC:STATUS")
            half = client.get(PREFIX + "C2:SOCC:HALF_BW")
            pulse = client.get(PREFIX + "SOCC:PULSE_ID")
            assert int(alarm) in (0, 1) and alarm.raw.getID() == "epics:nt/NTScalar:1.0"
            assert status.raw.getID() == "epics:nt/NTEnum:1.0"
            assert list(status.raw["value.choices"]) == ["ok", "reference", "no-rf", "invalid", "missing"]
            assert str(status) == "ok"
            assert half.raw["display.units"] == "Hz" and 100 < float(half) < 200
            assert client.get(PREFIX + "C1:SOCC:SETPOINT").raw["display.units"] == "MV/m"
            assert client.get(PREFIX + "SOCC:LATENCY").raw["display.units"] == "ms"
            # every decision carries its pulse's number
            assert half.raw["timeStamp.userTag"] > 10 and int(pulse) >= half.raw["timeStamp.userTag"] - 5
            beat = int(client.get(PREFIX + "SOCC:HEARTBEAT"))
            until(lambda: int(client.get(PREFIX + "SOCC:HEARTBEAT")) > beat, what="a heartbeat")
            # at 4x the real rate on a test machine that compiles in its other worker, a pulse whose
            # parts arrive late may be missed (and counted); bench_service.py asks 0 of 6,000 at 10 Hz
            seen = int(client.get(PREFIX + "SOCC:PULSE_ID"))
            assert int(client.get(PREFIX + "SOCC:MISSED")) <= max(1, seen // 100)
    assert all(accepted for _, _, accepted in station.writes)
    assert max(v for c, v, _ in station.writes if c == 0) <= 1.1 * station.tested[0] + 1e-9
    lines = [json.loads(line) for line in audit.read_text().splitlines()]
    assert any(line["what"] == "setpoint" and line["who"] == "socc" and line["why"] for line in lines)


def test_mode_is_validated_access_checked_and_audited(station, running, until, tmp_path):
    acf = tmp_path / "socc.acf"
    import getpass

    me = getpass.getuser()
    acf.write_text(f"UAG(operators) {{{me}}}\nASG(DEFAULT) {{\n RULE(1, READ)\n RULE(1, WRITE) {{ UAG(operators) }}\n}}\n")
    audit = tmp_path / "audit.jsonl"
    service = StationService(PREFIX, service_config(station), mode="monitor", client_conf=station.conf, isolate=True,
                             acf=acf, audit=audit)
    with running(service):
        service.ready.wait(120)
        with _context(service.conf) as client:
            with pytest.raises(Exception, match="unknown mode|invalid|choice"):
                client.put(PREFIX + "SOCC:MODE", "autopilot")
            client.put(PREFIX + "SOCC:MODE", "advise")
            until(lambda: str(client.get(PREFIX + "SOCC:MODE")) == "advise", what="mode advise")
            until(lambda: np.isfinite(float(client.get(PREFIX + "C1:SOCC:SETPOINT"))), what="advice")
            for read_only in ("SOCC:STATE", "SOCC:PULSE_ID", "SOCC:HEARTBEAT", "C1:SOCC:ALARM"):
                with pytest.raises(Exception):
                    client.put(PREFIX + read_only, 1)
        # a user the ACF does not name is refused
        acf.write_text("UAG(operators) {nobody}\nASG(DEFAULT) {\n RULE(1, READ)\n RULE(1, WRITE) { UAG(operators) }\n}\n")
    denied = StationService(PREFIX, service_config(station), mode="monitor", client_conf=station.conf, isolate=True,
                            acf=acf, audit=audit)
    with running(denied):
        denied.ready.wait(120)
        with _context(denied.conf) as client:
            with pytest.raises(Exception, match="access denied"):
                client.put(PREFIX + "SOCC:MODE", "control")
            assert str(client.get(PREFIX + "SOCC:MODE")) == "monitor"
    lines = [json.loads(line) for line in audit.read_text().splitlines()]
    assert any(line["what"] == "mode" and line["to"] == "advise" and me in line["who"] for line in lines)
    assert any(line["what"] == "mode refused" for line in lines)


def test_a_restarted_ioc_is_followed_without_an_operator(running, until):
    first = SimulatedIOC(PREFIX, 2, seed=5, rate=40.0, isolate=True)
    with running(first):
        first.started.wait(10)
        conf = first.conf
        service = StationService(PREFIX, service_config(first), client_conf=conf, isolate=True)
        with running(service):
            service.ready.wait(120)
            until(lambda: service.engine.state == "running", what="running")
            running_before = service.engine.detector
    # the IOC is gone: stale data mean holding
            first.stop()
            until(lambda: service.engine.state == "holding", what="holding")
            second = SimulatedIOC(PREFIX, 2, seed=5, rate=40.0, server_conf=conf)  # same ports, counter from 1
            with running(second):
                until(lambda: service.engine.state == "running" and service.assembler.resets >= 1, timeout=60,
                      what="running again after the restart")
                seen = service.assembler.handed
                until(lambda: service.assembler.handed > seen + 20, what="pulses decided after the restart")
            assert service.engine.detector is running_before  # the reference was kept


class _MissingChannelIOC(SimulatedIOC):
    """A station whose C2 probe Q waveform never arrives."""

    def _fire(self, index):
        out = super()._fire(index)
        return out

    def _make_pvs(self):
        super()._make_pvs()
        self.waveforms[1].pop(("probe", 1))


def test_a_channel_that_never_arrives_gives_missing_for_its_cavity_only(running, until):
    ioc = _MissingChannelIOC(PREFIX, 3, seed=6, rate=40.0, isolate=True)
    with running(ioc):
        ioc.started.wait(10)
        service = StationService(PREFIX, service_config(ioc), client_conf=ioc.conf, isolate=True)
        with running(service):
            service.ready.wait(120)
            with _context(service.conf) as client:
                until(lambda: str(client.get(PREFIX + "C1:SOCC:STATUS")) == "ok", what="C1 ok")
                status = client.get(PREFIX + "C2:SOCC:STATUS")
                assert str(status) == "missing" and status.raw["alarm.severity"] == 3
                assert str(client.get(PREFIX + "C3:SOCC:STATUS")) == "ok"
                assert int(client.get(PREFIX + "SOCC:MISSED")) == 0  # the other cavities were decided


@contextlib.contextmanager
def _served_replay(running, source, recorded):
    """A paused replay of ``source`` and socc serve (monitor mode, 20 reference pulses) recording
    into ``recorded``, both running, the service ready: yields ``(replay, service)``."""
    replay = ReplayIOC(PREFIX, source, rate=40.0, isolate=True, paused=True)
    with running(replay):
        replay.started.wait(10)
        config = service_config(replay, limits={}, detector={"reference_pulses": 20})
        service = StationService(PREFIX, config, client_conf=replay.conf, isolate=True, archive=recorded)
        with running(service):
            service.ready.wait(120)
            yield replay, service


def test_replaying_an_archive_through_serve_decides_as_the_archive_tools(running, until, tmp_path):
    """Identical decisions on the same pulses: served (monitor mode, recorded with --archive)
    and judged from the file by Detector.update, as socc detect does."""
    from socc.cli import main
    from socc.detect import Detector
    from socc.io import open_archive, read_archive

    source = tmp_path / "source.h5"
    assert main(["simulate", "--cavities", "2", "--pulses", "90", "--seed", "12", "--scenario", "quench-ramp",
                 "-o", str(source)]) == 0
    recorded = tmp_path / "recorded"
    with _served_replay(running, source, recorded) as (replay, service):
        replay.resumed.set()
        until(lambda: replay.served >= 90, timeout=60, what="the replay")
        until(lambda: service.assembler.handed >= 90 - 1, timeout=10, what="every pulse decided")
    files = sorted(recorded.glob("*.h5"))
    assert files and not list(recorded.glob("*.partial"))
    batch, _ = read_archive(source)
    with open_archive(files[0]) as archive:
        ids = archive.file["pulse_id"][()]
        alarm, score, status = (archive.file["decisions"][k][()] for k in ("alarm", "score", "status"))
    first = int(np.searchsorted(batch.pulse_id, ids[0]))
    detector = Detector(reference_pulses=20).fit(batch.select(slice(first, first + 20)))
    expected = detector.update(batch.select(slice(first + 20, first + len(ids))))
    scored = slice(20, len(ids))
    assert np.array_equal(alarm[scored].astype(bool), expected.alarm)
    assert np.array_equal(score[scored], expected.score)
    assert list(np.char.decode(status[scored].astype("S"))) == list(expected.status.ravel()) or np.array_equal(
        status[scored].astype(str), expected.status)


@pytest.mark.parametrize("publish", [True, False])
def test_beam_current_is_subscribed_recorded_and_an_unpublished_beam_is_said(running, until, tmp_path, publish):
    """A station with beam: served with {P}BEAM:CURRENT, the decisions take it as a known input
    and the recorder keeps it; without it, the beam-loaded pulses are said and judged on their
    decays, never a storm of alarms."""
    from socc.cli import main
    from socc.io import open_archive

    source = tmp_path / "beam.h5"
    argv = ["simulate", "--cavities", "3", "--pulses", "130", "--seed", "21", "--scenario", "beam", "-o", str(source)]
    assert main(argv + ([] if publish else ["--no-beam-current"])) == 0
    recorded = tmp_path / "recorded"
    with _served_replay(running, source, recorded) as (replay, service):
        assert service.has_beam == publish
        replay.resumed.set()
        until(lambda: replay.served >= 130, timeout=60, what="the replay")
        until(lambda: service.assembler.handed >= 129, timeout=10, what="every pulse decided")
        unrecorded = service.engine.unrecorded_beam
    with open_archive(source) as archive:
        beam_ma = archive.truth().beam_ma
        pulse_ids = archive.file["pulse_id"][()]
    (file,) = sorted(recorded.glob("*.h5"))
    with open_archive(file) as archive:
        assert archive.info.has_beam == publish
        ids = archive.file["pulse_id"][()]
        alarm = archive.file["decisions"]["alarm"][()].astype(bool)
        status = archive.file["decisions"]["status"][()].astype(str)
        if publish:
            assert_beam = archive.batch().beam_current.max(axis=1)
            assert np.allclose(assert_beam, beam_ma[np.searchsorted(pulse_ids, ids)], atol=1e-6)
    assert not alarm.any()
    with_beam = beam_ma[np.searchsorted(pulse_ids, ids)] > 0
    if publish:
        assert unrecorded == 0 and np.all(status[with_beam] == "ok")
    else:
        assert unrecorded > 0 and np.all(status[with_beam] == "ok")   # judged on the decay alone


def test_a_lost_first_set_point_update_is_read_with_a_get_and_the_cavity_controlled(station, running, until,
                                                                                    monkeypatch, caplog):
    # p4p's client can lose a subscription's first update ("Lost Subscription update"); a set
    # point that does not change sends no other, and its cavity would never be controlled
    original = StationService._on_readback
    dropped = []

    def losing(self, cavity):
        callback = original(self, cavity)

        def first_lost(value):
            if cavity == 0 and not dropped and not isinstance(value, Exception):
                dropped.append(value)
                return
            callback(value)
        return first_lost

    monkeypatch.setattr(StationService, "_on_readback", losing)
    service = StationService(PREFIX, service_config(station), mode="control", client_conf=station.conf, isolate=True)
    with caplog.at_level("WARNING", logger="socc.service"), running(service):
        service.ready.wait(120)
        until(lambda: any(c == 0 for c, _, _ in station.writes), timeout=90, what="a write to the first cavity")
    assert dropped
    assert any("C1:SP" in r.getMessage() and "read with a get" in r.getMessage() for r in caplog.records)


def test_the_ioc_truth_file_has_every_served_pulse_the_last_included(tmp_path):
    """The IOC writes a pulse's truth just before firing the next (its bookkeeping stays out of
    the time in which a service decides the pulse); the last pulse's is written on stopping."""
    from socc.io.truth_file import read_truth_file

    ioc = SimulatedIOC(PREFIX, 2, seed=3, rate=100.0, pulses=7, truth=tmp_path / "truth.h5", isolate=True)
    ioc.run()
    pulse_id, _, setpoint, truth = read_truth_file(tmp_path / "truth.h5")
    assert ioc.served == 7
    assert list(pulse_id) == list(range(pulse_id[0], pulse_id[0] + 7))
    assert truth.label.shape == (7, 2) and np.isfinite(setpoint).all()
