"""socc ioc and socc serve as processes on loopback: SIGTERM stops them cleanly (exit 0)."""

import signal
import socket
import subprocess
import sys
import time

import pytest

from socc.service.loopback import free_port, loopback_environment

pytest.importorskip("p4p", reason="p4p (PV Access) is needed for the service tests")


def test_sigterm_stops_serve_and_ioc_with_exit_0_and_closed_archives(tmp_path):
    broadcast = free_port(socket.SOCK_DGRAM)
    ioc_env, serve_env = loopback_environment(free_port(), broadcast), loopback_environment(free_port(), broadcast)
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
