"""The closed loop on the station simulator, `socc run`, and interruption."""

import numpy as np
import pytest

from socc.cavity import StationConfig
from socc.cli import main
from socc.control import ClosedLoop
from socc.io import open_archive
from socc.pipelines import run_station


def test_socc_reaches_the_limit_of_a_cavity_whose_limiter_is_off():
    rng = np.random.default_rng(31)
    config = StationConfig.tesla(2, rng, quench_limit=[24.0, 28.0])
    loop = ClosedLoop(config, rng, limiter=config.quench_limit * np.array([0.96, 1.04]))
    result = loop.run(450).arrays()
    assert not np.any(result["label"] == 3)
    field = result["field"][-100:].mean(axis=0)
    assert np.all(field >= 0.97 * config.quench_limit)
    assert np.all(field <= 1.03 * config.quench_limit)


def test_socc_run_writes_archive_with_decisions_and_report(tmp_path, capsys):
    out = tmp_path / "run.h5"
    assert main(["run", "--cavities", "2", "--pulses", "120", "--seed", "4", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "SOCC gains" in text and "Against limiter" in text
    with open_archive(out) as archive:
        assert archive.info.n_pulses == 170
        alarm = archive.file["decisions/alarm"][()]
        status = archive.file["decisions/status"][()].astype(str)
        assert alarm.shape == (170, 2) and np.all(status[:50] == "reference")
    report = tmp_path / "run-report"
    assert (report / "fig8_setpoints_1.png").exists() and (report / "summary.html").exists()


def test_an_interrupted_run_keeps_a_readable_archive_and_report(tmp_path):
    calls = {"n": 0}

    def progress(_):
        calls["n"] += 1
        if calls["n"] == 40:
            raise KeyboardInterrupt

    out, report = tmp_path / "cut.h5", tmp_path / "cut-report"
    with pytest.raises(KeyboardInterrupt) as caught:
        run_station(2, 500, seed=5, output=out, report=report, progress=progress)
    assert not out.exists()  # an incomplete run never gets the final name
    assert f"{out}.partial" in " ".join(caught.value.__notes__)
    with open_archive(f"{out}.partial") as archive:
        assert 50 + 39 <= archive.info.n_pulses <= 50 + 40
        assert archive.info.state == "interrupted"
    assert "interrupted" in (report / "summary.md").read_text()


def test_find_limit_mode_estimates_each_limit(tmp_path, capsys):
    lines = run_station(2, 600, seed=6, mode="find-limit", limiter_error=0.05)
    rows = [line for line in lines if line.startswith("| C")]
    errors = [float(row.split("|")[5].strip().rstrip("%")) for row in rows]
    assert len(errors) == 2 and max(abs(e) for e in errors) < 1.5


def test_socc_run_on_a_vector_sum_station_acts_on_the_station_set_point(tmp_path, capsys):
    out = tmp_path / "vs.h5"
    assert main(["run", "--station", "vector-sum", "--cavities", "4", "--pulses", "300", "--seed", "4",
                 "--coupler-loop", "advise", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "a vector-sum station" in text and "station voltage" in text and "Loaded-Q loop (advise)" in text
    assert "Against the limiter (90 % of the weakest" in text and "slow walk" not in text
    with open_archive(out) as archive:
        setpoint = archive.file["setpoint"][()]
        assert setpoint.shape == (350, 4)   # each cavity's expected field at the vector-sum set point
    for argv, message in ((["--mode", "find-limit"], "needs --station per-cavity"),
                          (["--station", "per-cavity", "--coupler-loop", "on"], "--coupler-loop is for")):
        assert main(["run", "--station", "vector-sum", *argv, "--pulses", "5", "-o", str(tmp_path / "x.h5")]) == 2
        assert message in capsys.readouterr().err


def test_a_closed_loop_vector_sum_station_reaches_the_weakest_limit_without_a_hard_quench():
    rng = np.random.default_rng(31)
    config = StationConfig.tesla(4, rng, station_type="vector-sum")
    limiter = config.quench_limit * (1 + rng.uniform(-0.05, 0.05, 4))
    loop = ClosedLoop(config, rng, limiter=limiter)
    result = loop.run(600).arrays()
    assert not np.any(result["label"] == 3)
    ratio = result["field"][-150:].mean(axis=0) / config.quench_limit
    assert ratio.max() >= 0.97 and ratio.max() <= 1.03
    assert result["station_setpoint"].shape == (600,) and loop.station_law.limiting == int(np.argmax(ratio))
    with pytest.raises(ValueError, match="vector-sum station runs the policies"):
        ClosedLoop(config, rng, policy="walk")
