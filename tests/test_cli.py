"""The socc command, in-process."""

import numpy as np
import pytest

from socc.cli import main
from socc.io import read_archive


def test_simulate_then_info(tmp_path, capsys):
    path = tmp_path / "run.h5"
    assert main(["simulate", "--cavities", "3", "--pulses", "20", "--seed", "4", "--scenario", "faults",
                 "-o", str(path)]) == 0
    assert "wrote 20 pulses x 3 cavities" in capsys.readouterr().out
    batch, truth = read_archive(path)
    assert batch.shape == (20, 3, 1820) and truth.label.shape == (20, 3)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "pulses      20" in out and "limits" in out


def test_same_seed_same_archive(tmp_path):
    for name in ("a.h5", "b.h5"):
        assert main(["simulate", "--cavities", "2", "--pulses", "5", "--seed", "9", "-o", str(tmp_path / name)]) == 0
    a, _ = read_archive(tmp_path / "a.h5")
    b, _ = read_archive(tmp_path / "b.h5")
    assert np.array_equal(a.probe, b.probe)


def test_refuses_to_overwrite(tmp_path, capsys):
    path = tmp_path / "run.h5"
    path.write_text("precious")
    assert main(["simulate", "--pulses", "2", "-o", str(path)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert path.read_text() == "precious"


@pytest.mark.parametrize("argv, text", [
    (["simulate", "--cavities", "0", "-o", "x.h5"], "--cavities"),
    (["simulate", "--pulses", "many", "-o", "x.h5"], "--pulses"),
    (["simulate", "--scenario", "storm", "-o", "x.h5"], "invalid choice"),
    (["simulate", "--sample-rate", "5", "-o", "x.h5"], "sample rate"),
    (["simulate"], "required"),
    (["info", "no-such-file.h5"], "no such file"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_arguments_exit_2_with_one_line(argv, text, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1 and "Traceback" not in err


def test_demo_writes_archive_and_figures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--output", str(out), "--pulses", "120", "--cavities", "4"]) == 0
    for name in ("demo.h5", "pulse.png", "trend.png"):
        assert (out / name).stat().st_size > 1000, name
    assert "labels:" in capsys.readouterr().out
