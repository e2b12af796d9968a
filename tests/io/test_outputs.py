"""Nothing the user gave is lost, and partial outputs say so (regressions of the review)."""

import hashlib
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from socc.cli import main
from socc.io import archive_info, partial_path, read_detections


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    path = tmp_path_factory.mktemp("outputs") / "station.h5"
    assert main(["simulate", "--cavities", "2", "--pulses", "130", "--seed", "5", "-o", str(path)]) == 0
    return path


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink", "relative"])
def test_detect_never_writes_over_its_input_archive(archive, tmp_path, capsys, monkeypatch, how):
    """Regression: `socc detect A.h5 --overwrite -o A.h5` destroyed the archive."""
    before = _digest(archive)
    if how == "same":
        output = archive
    elif how == "relative":
        monkeypatch.chdir(archive.parent)
        output = "./" + archive.name
    else:
        output = tmp_path / "table.csv"
        (os.symlink if how == "symlink" else os.link)(archive, output)
    assert main(["detect", str(archive), "-o", str(output), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "is the input" in err and err.count("\n") == 1
    assert _digest(archive) == before
    assert not partial_path(output).exists()


def test_an_interrupted_detect_leaves_only_a_partial_table(archive, tmp_path, capsys, monkeypatch):
    from socc.detect import Detector

    calls = {"n": 0}
    original = Detector.update

    def interrupt_on_the_second_chunk(self, batch, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return original(self, batch, *args, **kwargs)

    monkeypatch.setattr(Detector, "update", interrupt_on_the_second_chunk)
    table = tmp_path / "d.csv"
    table.write_text("an older table the user keeps\n")
    assert main(["detect", str(archive), "-o", str(table), "--overwrite"]) == 130
    err = capsys.readouterr().err
    assert f"{table}.partial" in err and "incomplete" in err
    assert table.read_text() == "an older table the user keeps\n"  # untouched until a complete one exists
    rows = read_detections(partial_path(table))
    assert 0 < len(rows["pulse_id"]) < 260


def _corrupt_first_probe_chunk(source, target):
    """A gzip-compressed copy of ``source`` with garbage in the middle of one ``probe`` chunk."""
    from socc.io import ArchiveWriter, read_archive

    batch, truth = read_archive(source)
    with ArchiveWriter(target, batch.cavities, batch.n_samples, truth=True, quench_limit=truth.quench_limit,
                       compression="gzip", chunk_pulses=16) as writer:
        writer.append(batch, truth)
    with h5py.File(target, "r") as f:
        info = f["probe"].id.get_chunk_info(4)  # pulses 64..79
    with open(target, "r+b") as handle:
        handle.seek(info.byte_offset + info.size // 2)
        handle.write(b"\x00garbage\xff" * 64)


def test_a_corrupted_chunk_names_file_and_dataset_and_leaves_no_complete_table(archive, tmp_path, capsys):
    broken = tmp_path / "broken.h5"
    _corrupt_first_probe_chunk(archive, broken)
    table = tmp_path / "d.csv"
    assert main(["detect", str(broken), "-o", str(table)]) == 2
    err = capsys.readouterr().err
    assert str(broken) in err and "dataset 'probe'" in err and "pulses 64" in err and err.count("\n") == 1
    assert not table.exists()
    assert partial_path(table).exists() and "incomplete" in err


def test_a_failed_overwrite_keeps_the_old_file(archive, tmp_path, capsys):
    broken = tmp_path / "broken.h5"
    _corrupt_first_probe_chunk(archive, broken)
    table = tmp_path / "d.csv"
    assert main(["detect", str(archive), "-o", str(table)]) == 0
    complete = table.read_bytes()
    assert main(["detect", str(broken), "-o", str(table), "--overwrite"]) == 2
    assert table.read_bytes() == complete


SIMULATE = [sys.executable, "-m", "socc.cli", "simulate", "--cavities", "2", "--pulses", "100000", "--seed", "1"]


def _start_and_wait(command, partial, pulses=40, timeout=120):
    """Start ``command`` and wait until its partial archive holds ``pulses`` committed pulses."""
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if partial.exists():
            try:
                with h5py.File(partial, "r", locking=False) as f:
                    if int(f.attrs.get("committed_pulses", 0)) >= pulses:
                        return process
            except OSError:
                pass
        if process.poll() is not None:
            pytest.fail(f"the writer ended early: {process.stderr.read()}")
        time.sleep(0.2)
    process.kill()
    pytest.fail("the writer did not get going")


def test_sigterm_ends_simulate_like_ctrl_c_and_info_says_interrupted(tmp_path):
    output = tmp_path / "long.h5"
    process = _start_and_wait(SIMULATE + ["-o", str(output)], partial_path(output))
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130, err
    assert f"{output}.partial" in err
    assert not output.exists()
    info = archive_info(partial_path(output))
    assert info.state == "interrupted" and info.n_pulses >= 40
    result = subprocess.run([sys.executable, "-m", "socc.cli", "info", str(partial_path(output))],
                            capture_output=True, text=True, timeout=60)
    assert "interrupted" in result.stdout


def test_info_says_when_a_writer_was_killed(tmp_path):
    output = tmp_path / "killed.h5"
    process = _start_and_wait(SIMULATE + ["-o", str(output)], partial_path(output))
    process.kill()
    process.wait(timeout=30)
    info = archive_info(partial_path(output))
    assert info.state == "writing" and info.n_pulses >= 40
    result = subprocess.run([sys.executable, "-m", "socc.cli", "info", str(partial_path(output))],
                            capture_output=True, text=True, timeout=60)
    assert "NOT CLOSED CLEANLY" in result.stdout and result.returncode == 0


def test_a_file_being_written_is_named_as_such_and_readable_without_the_lock(tmp_path):
    output = tmp_path / "live.h5"
    process = _start_and_wait(SIMULATE + ["-o", str(output)], partial_path(output))
    try:
        result = subprocess.run([sys.executable, "-m", "socc.cli", "info", str(partial_path(output))],
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2
        assert "open for writing in another process" in result.stderr
        assert "HDF5_USE_FILE_LOCKING=FALSE" in result.stderr
        environment = {**os.environ, "HDF5_USE_FILE_LOCKING": "FALSE"}
        result = subprocess.run([sys.executable, "-m", "socc.cli", "info", str(partial_path(output))],
                                capture_output=True, text=True, timeout=60, env=environment)
        assert result.returncode == 0 and "NOT CLOSED CLEANLY" in result.stdout
    finally:
        process.kill()
        process.wait(timeout=30)


def test_complete_outputs_carry_their_final_name_and_state(archive):
    assert archive_info(archive).state == "complete"
    assert not partial_path(archive).exists()
    assert np.isfinite(archive_info(archive).sample_rate_hz)
