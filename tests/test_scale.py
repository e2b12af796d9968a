"""Many archives: serial, on a local Dask cluster, with a broken archive, with a worker killed."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from socc.cli import main
from socc.pipelines import detect_archive, evaluate_archive
from socc.scale import detect_many, evaluate_many

distributed = pytest.importorskip("distributed", reason="Dask is the optional extra socc[dask]")


@pytest.fixture(scope="module")
def archives(tmp_path_factory):
    folder = tmp_path_factory.mktemp("many")
    paths = []
    for seed in range(4):
        path = folder / f"station{seed}.h5"
        assert main(["simulate", "--cavities", "2", "--pulses", "120", "--seed", str(seed), "--scenario",
                     "quench-ramp", "-o", str(path)]) == 0
        paths.append(str(path))
    single = folder / "single"
    single.mkdir()
    for path in paths:
        detect_archive(path, single / (os.path.basename(path)[:-3] + ".csv"))
    return folder, paths, single


def _same_tables(out, single, paths):
    for path in paths:
        name = os.path.basename(path)[:-3] + ".csv"
        assert (out / name).read_bytes() == (single / name).read_bytes(), name


def test_serial_many_archives_give_the_single_archive_tables_and_name_a_broken_one(archives, tmp_path, capsys):
    folder, paths, single = archives
    broken = tmp_path / "broken.h5"
    broken.write_bytes(b"not hdf5")
    out = tmp_path / "out"
    status = main(["detect", *paths, str(broken), "-o", str(out)])
    captured = capsys.readouterr()
    assert status == 2                                   # some failed: said by the exit status
    assert f"{broken}: " in captured.err and "not a readable HDF5 file" in captured.err
    assert "Traceback" not in captured.err
    _same_tables(out, single, paths)
    assert not list(out.glob("*.partial"))
    # the outputs exist now: refused up front without --overwrite, nothing started
    assert main(["detect", *paths, "-o", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    # two archives of one name would write one table: refused
    twin = tmp_path / "twin"
    twin.mkdir()
    (twin / os.path.basename(paths[0])).write_bytes(open(paths[0], "rb").read())
    assert main(["detect", paths[0], str(twin / os.path.basename(paths[0])), "-o", str(tmp_path / "o2")]) == 2
    assert "would both write" in capsys.readouterr().err


def test_a_local_cluster_of_two_workers_gives_identical_tables(archives, tmp_path):
    folder, paths, single = archives
    before = dict(os.environ)
    result = detect_many(paths, tmp_path / "out", workers=2)
    assert result.ok and len(result.done) == len(paths)
    _same_tables(tmp_path / "out", single, paths)
    # dask's nannies write their pre-spawn variables into this process: undone (numba refuses to
    # compile once NUMBA_NUM_THREADS changes under it)
    assert dict(os.environ) == before


def test_workers_run_one_kernel_thread_each():
    from socc.scale import _client

    with _client(1, None, False) as client:
        assert set(client.run(lambda: os.environ.get("NUMBA_NUM_THREADS")).values()) == {"1"}


def test_evaluate_many_sums_what_each_archive_scores(archives, tmp_path):
    folder, paths, _ = archives
    specs = ["physics:threshold", "loaded-q:threshold"]
    result = evaluate_many(paths[:3], tmp_path / "ev", specs)
    assert result.ok and result.summary.exists()
    text = result.summary.read_text()
    for spec in specs:
        singles = [evaluate_archive(p, [spec]).scores[spec] for p in paths[:3]]
        nominal = sum(s.nominal_pulses for s in singles)
        alarms = sum(s.false_alarms for s in singles)
        events = sum(s.quench_events for s in singles)
        detected = sum(s.detected for s in singles)
        row = next(line for line in text.splitlines() if line.startswith(f"| {spec} |"))
        assert f"| {alarms} / {nominal} |" in row and f"| {detected} / {events} |" in row
    assert all((tmp_path / "ev" / (os.path.basename(p)[:-3] + ".md")).exists() for p in paths[:3])
    assert "## Per cavity" in text and "C1.M1" in text


def test_without_dask_the_options_say_what_to_install(archives, tmp_path, monkeypatch, capsys):
    _, paths, _ = archives
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert main(["detect", *paths[:2], "-o", str(tmp_path / "o"), "--workers", "2"]) == 2
    assert 'pip install "socc[dask]"' in capsys.readouterr().err


def _start(args, env):
    return subprocess.Popen([sys.executable, "-m", *args], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def test_a_worker_killed_mid_run_costs_a_retry_not_the_run(archives, tmp_path):
    """A real scheduler and two real worker processes (no nanny: a killed worker stays dead);
    one is killed once the first table is written; every table still comes, identical."""
    folder, paths, single = archives
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    scheduler_file = tmp_path / "scheduler.json"
    scheduler = _start(["distributed.cli.dask_scheduler", "--scheduler-file", str(scheduler_file), "--port", "0",
                        "--host", "127.0.0.1", "--no-dashboard"], env)
    workers = []
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists():
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.2)
        import json

        address = json.loads(scheduler_file.read_text())["address"]
        workers = [_start(["distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny",
                           "--no-dashboard", "--host", "127.0.0.1"], env) for _ in range(2)]
        from distributed import Client

        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=60)
        many = paths * 1   # the four archives
        out = tmp_path / "out"
        outcome = {}
        runner = threading.Thread(target=lambda: outcome.update(r=detect_many(many, out, scheduler=address)))
        runner.start()
        deadline = time.monotonic() + 120
        while not list(out.glob("*.csv")) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.killpg(workers[0].pid, signal.SIGKILL)
        runner.join(240)
        assert not runner.is_alive()
        result = outcome["r"]
        assert result.ok, result.failed
        _same_tables(out, single, many)
    finally:
        for process in workers + [scheduler]:
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            process.wait(10)


def test_ctrl_c_stops_the_run_and_leaves_complete_tables_only(archives, tmp_path):
    _, paths, single = archives
    out = tmp_path / "out"
    process = subprocess.Popen([sys.executable, "-m", "socc.cli", "detect", *(paths * 1), "-o", str(out),
                                "--workers", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not list(out.glob("*.csv")) and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130, err.decode()
    assert b"archives were done" in err
    for table in out.glob("*.csv"):                         # whatever has its final name is whole
        assert table.read_bytes() == (single / table.name).read_bytes()
    assert b"Traceback" not in err
