"""socc serve on a vector-sum station (one klystron, {P}SP, no {P}{C}:SP) over PV Access."""

import json

import numpy as np
from conftest import service_config

from socc.service.ioc import SimulatedIOC
from socc.service.serve import StationService

PREFIX = "TEST:VS:"


def test_serve_runs_the_station_law_on_the_vector_sum_set_point(running, until, tmp_path):
    from p4p.client.thread import Context

    ioc = SimulatedIOC(PREFIX, 4, seed=5, rate=40.0, isolate=True, station_type="vector-sum")
    assert PREFIX + "SP" in ioc.pvs and PREFIX + "C1:SP" not in ioc.pvs
    audit = tmp_path / "audit.jsonl"
    with running(ioc):
        ioc.started.wait(10)
        start = float(ioc.setpoint[0])
        service = StationService(PREFIX, service_config(ioc, rise_limit=0.05), mode="control", client_conf=ioc.conf,
                                 isolate=True, audit=audit)
        with running(service):
            service.ready.wait(120)
            assert service.vector_sum
            with Context("pva", conf=service.conf, useenv=False) as client:
                until(lambda: str(client.get(PREFIX + "SOCC:STATE")) == "running", what="state running")
                until(lambda: len(ioc.writes) > 5, what="writes of the vector-sum set point")
                station_sp = float(client.get(PREFIX + "SOCC:SETPOINT"))
                expected = np.array([float(client.get(f"{PREFIX}C{i}:SOCC:SETPOINT")) for i in range(1, 5)])
    assert all(c == 0 and accepted for c, _, accepted in ioc.writes)   # only {P}SP was written
    written = np.array([v for _, v, _ in ioc.writes])
    assert written.max() > start                                        # the law raises the station
    assert np.all(np.diff(np.concatenate([[start], written])) <= 0.05 + 1e-9)   # never faster than the rise limit
    # each cavity's expected field at the station set point: their mean is the vector sum
    assert np.isfinite(station_sp) and abs(expected.mean() - station_sp) < 0.02 * station_sp
    share = ioc.station.field_share()
    assert np.allclose(expected / station_sp, share, rtol=0.03)
    lines = [json.loads(line) for line in audit.read_text().splitlines()]
    assert any(line["what"] == "setpoint" and line["pv"] == PREFIX + "SP" for line in lines)
