"""socc ioc and socc serve as processes on loopback: SIGTERM stops them cleanly (exit 0)."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

pytest.importorskip("p4p", reason="p4p (PV Access) is needed for the service tests")


def _free_port(kind=socket.SOCK_STREAM):
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _environment(server_port, broadcast_port):
    env = {k: v for k, v in os.environ.items() if not k.startswith("EPICS_")}
    env.update({"EPICS_PVA_ADDR_LIST": "127.0.0.1", "EPICS_PVA_AUTO_ADDR_LIST": "NO",
                "EPICS_PVA_BROADCAST_PORT": str(broadcast_port), "EPICS_PVAS_BROADCAST_PORT": str(broadcast_port),
                "EPICS_PVAS_INTF_ADDR_LIST": "127.0.0.1", "EPICS_PVAS_SERVER_PORT": str(server_port),
                "EPICS_PVAS_BEACON_ADDR_LIST": "127.0.0.1", "EPICS_PVAS_AUTO_BEACON_ADDR_LIST": "NO"})
    return env


def test_sigterm_stops_serve_and_ioc_with_exit_0_and_closed_archives(tmp_path):
    broadcast = _free_port(socket.SOCK_DGRAM)
    ioc_env, serve_env = _environment(_free_port(), broadcast), _environment(_free_port(), broadcast)
    config = tmp_path / "station.toml"
    ioc = subprocess.Popen([sys.executable, "-m", "socc.cli", "ioc", "--prefix", "PROC:A1:", "--cavities", "2",
                            "--rate", "20", "--write-config", str(config), "--truth", str(tmp_path / "truth.h5")],
                           env=ioc_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    serve = None
    try:
        deadline = time.monotonic() + 60
        while not config.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert config.exists(), ioc.stderr.read() if ioc.poll() is not None else "no configuration written"
        archive = tmp_path / "archive"
        serve = subprocess.Popen([sys.executable, "-m", "socc.cli", "serve", "--prefix", "PROC:A1:", "--config",
                                  str(config), "--archive", str(archive), "--mode", "advise"],
                                 env=serve_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and not list(archive.glob("*.partial")):
            assert serve.poll() is None, serve.stderr.read()
            time.sleep(0.2)
        time.sleep(2.0)  # some pulses recorded
        started = time.monotonic()
        serve.send_signal(signal.SIGTERM)
        out, err = serve.communicate(timeout=30)
        assert serve.returncode == 0, err
        assert time.monotonic() - started < 10
        files = list(archive.glob("*.h5"))
        assert files and not list(archive.glob("*.partial"))
        from socc.io import archive_info

        info = archive_info(files[0])
        assert info.state == "complete" and info.n_pulses > 5
        ioc.send_signal(signal.SIGTERM)
        out, err = ioc.communicate(timeout=30)
        assert ioc.returncode == 0, err
        assert "served" in out
        from socc.io.truth_file import read_truth_file

        pulse_id, _, _, truth = read_truth_file(tmp_path / "truth.h5")
        assert len(pulse_id) > 5 and truth.label.shape == (len(pulse_id), 2)
    finally:
        for process in (serve, ioc):
            if process is not None and process.poll() is None:
                process.kill()
