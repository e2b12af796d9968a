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


def test_simulate_a_vector_sum_station(tmp_path, capsys):
    path = tmp_path / "vs.h5"
    assert main(["simulate", "--station", "vector-sum", "--cavities", "4", "--pulses", "12", "--seed", "4",
                 "--scenario", "quench-ramp", "-o", str(path)]) == 0
    batch, truth = read_archive(path)
    setpoint = batch.setpoint_per_cavity()
    # one vector-sum set point a pulse: each cavity's expected field is its fixed share of it
    share = setpoint / setpoint.mean(axis=1, keepdims=True)
    assert np.allclose(share, share[0], rtol=1e-9) and np.ptp(share[0]) > 0.02
    flat = np.abs(batch.probe[:, :, 600:1300]).mean(axis=(0, 2))
    assert np.allclose(flat / flat.mean(), share[0], rtol=0.03)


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
    (["simulate", "-o", "no-such-folder/x.h5"], "does not exist (no-such-folder); create it first"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_arguments_exit_2_with_one_line(argv, text, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1 and "Traceback" not in err


def test_demo_writes_archive_report_and_figures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--output", str(out), "--pulses", "120", "--cavities", "2"]) == 0
    for name in ("run.h5", "pulse.png", "trend.png", "fig8_setpoints_1.png", "summary.html", "summary.md",
                 "station_voltage.png", "vector-sum.h5", "vector-sum/summary.md"):
        assert (out / name).stat().st_size > 500, name
    text = capsys.readouterr().out
    assert "SOCC gains" in text and "of the true limits" in text
    assert "Both station types" in text and "vector sum, one klystron" in text


def test_detect_writes_the_contract_table(tmp_path, capsys):
    archive = tmp_path / "run.h5"
    assert main(["simulate", "--cavities", "2", "--pulses", "70", "--seed", "3", "-o", str(archive)]) == 0
    table = tmp_path / "d.csv"
    assert main(["detect", str(archive), "-o", str(table), "--reference-pulses", "50"]) == 0
    from socc.io import read_detections

    rows = read_detections(table)
    assert list(rows)[:5] == ["pulse_id", "cavity", "status", "alarm", "score"]
    assert len(rows["pulse_id"]) == 140
    assert set(rows["status"]) <= {"ok", "reference", "no-rf", "invalid"}
    assert (rows["status"] == "reference").sum() == 100
    assert set(rows["cavity"]) == {"C1.M1", "C2.M1"}
    assert main(["detect", str(archive), "-o", str(table)]) == 2  # refuses to overwrite
    assert "--overwrite" in capsys.readouterr().err


def test_detect_refuses_broken_archives_and_short_ones(tmp_path, capsys):
    bad = tmp_path / "bad.h5"
    import h5py

    with h5py.File(bad, "w") as f:
        f.attrs["format"] = "something-else"
    assert main(["detect", str(bad), "-o", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "root attribute 'format'" in err and err.count("\n") == 1
    short = tmp_path / "short.h5"
    assert main(["simulate", "--cavities", "1", "--pulses", "10", "-o", str(short)]) == 0
    assert main(["detect", str(short), "-o", str(tmp_path / "y.csv")]) == 2
    assert "the reference takes 50" in capsys.readouterr().err


def test_evaluate_prints_all_methods_and_writes_the_report(tmp_path, capsys):
    archive = tmp_path / "q.h5"
    assert main(["simulate", "--cavities", "2", "--pulses", "200", "--seed", "8", "--scenario", "quench-ramp",
                 "-o", str(archive)]) == 0
    capsys.readouterr()
    report = tmp_path / "report"
    assert main(["evaluate", str(archive), "--methods", "physics:threshold,physics:svm,loaded-q",
                 "--report", str(report)]) == 0
    out = capsys.readouterr().out
    for spec in ("physics:threshold", "physics:svm", "loaded-q"):
        assert f"| {spec} |" in out
    assert "false alarms" in out and " / " in out
    for name in ("fig3_quench_pulses.png", "fig4_artificial_stages.png", "fig6_score_vs_loaded_q.png", "summary.md"):
        assert (report / name).exists(), name
    nominal = tmp_path / "n.h5"
    assert main(["simulate", "--cavities", "1", "--pulses", "60", "-o", str(nominal)]) == 0
    with open(nominal, "rb"):
        pass
    import h5py

    with h5py.File(nominal, "a") as f:
        del f["truth"]
    assert main(["evaluate", str(nominal)]) == 2
    assert "no /truth" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["nan", "inf", "-3", "0", "eight"])
def test_detect_refuses_a_meaningless_threshold(tmp_path, capsys, value):
    """Regression: `--threshold nan` disabled every alarm and --fail-on-alarm exited 0."""
    assert main(["detect", "x.h5", "-o", str(tmp_path / "d.csv"), "--threshold", value]) == 2
    err = capsys.readouterr().err
    assert "--threshold" in err and err.count("\n") == 1


def test_detect_refuses_options_that_do_not_apply(tmp_path, capsys):
    archive = tmp_path / "a.h5"
    assert main(["simulate", "--cavities", "1", "--pulses", "60", "-o", str(archive)]) == 0
    capsys.readouterr()
    assert main(["detect", str(archive), "-o", str(tmp_path / "d.csv"), "--evaluator", "rule"]) == 2
    assert "does not apply" in capsys.readouterr().err
    assert main(["detect", str(archive), "-o", str(tmp_path / "d.csv"), "--evaluator", "svm", "--threshold", "5"]) == 2
    assert "--threshold applies" in capsys.readouterr().err
    assert main(["evaluate", str(archive), "--methods", "physics:rule"]) == 2
    assert "does not apply" in capsys.readouterr().err


def test_beam_archives_and_the_false_alarms_by_cause(tmp_path, capsys):
    recorded, blind = tmp_path / "beam.h5", tmp_path / "blind.h5"
    assert main(["simulate", "--scenario", "beam", "--cavities", "3", "--pulses", "240", "--seed", "5",
                 "-o", str(recorded)]) == 0
    assert main(["simulate", "--scenario", "beam", "--cavities", "3", "--pulses", "240", "--seed", "5",
                 "--no-beam-current", "-o", str(blind)]) == 0
    capsys.readouterr()
    assert main(["info", str(recorded)]) == 0
    assert "current recorded: beam on" in capsys.readouterr().out
    assert main(["info", str(blind)]) == 0
    assert "no beam current recorded" in capsys.readouterr().out
    assert main(["evaluate", str(recorded), "--methods", "physics,loaded-q"]) == 0
    out = capsys.readouterr().out
    assert "false alarms by cause" in out and "| physics | 0 / " in out
    assert main(["evaluate", str(blind), "--methods", "physics"]) == 0
    captured = capsys.readouterr()
    assert "socc: warning:" in captured.err and "no beam current is given" in captured.err
    assert captured.err.count("no beam current is given") == 1   # one for the archive, not one per chunk
    assert "Traceback" not in captured.err and "warnings.warn" not in captured.err
    row = next(line for line in captured.out.splitlines() if line.startswith("| physics |"))
    cells = [cell.strip() for cell in row.strip(" |").split("|")]
    assert cells[1].startswith("0 / ")                            # no alarm: beam-loaded pulses judged on the decay
    assert "judged on the decay alone" in captured.err


def test_the_day_scenario_logs_its_coupler_move(tmp_path, capsys):
    path = tmp_path / "day.h5"
    assert main(["simulate", "--scenario", "day", "--cavities", "3", "--pulses", "1000", "-o", str(path)]) == 0
    assert "1 operator events" in capsys.readouterr().out
    from socc.io import open_archive

    with open_archive(path) as archive:
        (pulse_id, cavity, kind), = archive.events()
        truth = archive.truth()
    assert kind == "qext-move" and pulse_id == 320
    c = archive.info.cavities.index(cavity)
    assert truth.external_q[pulse_id + 5, c] / truth.external_q[pulse_id - 1, c] > 1.04
    assert truth.beam_ma.max() > 0 and (truth.label >= 2).any()      # beam, and its quenches


def test_the_parser_names_match_the_library_and_import_nothing_heavy():
    import subprocess
    import sys

    from socc import _names
    from socc.cavity.scenarios import SCENARIOS
    from socc.detect import EVALUATORS, METHODS

    assert tuple(METHODS) == _names.METHODS
    assert tuple(sorted(EVALUATORS)) == _names.EVALUATORS
    assert tuple(sorted(SCENARIOS)) == _names.SCENARIOS
    code = ("import sys; from socc.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('numba', 'scipy', 'sklearn', 'h5py', 'matplotlib', 'p4p') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"      # socc --help stays well under a second
