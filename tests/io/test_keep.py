"""Which pulses' waveforms a long run keeps, and the table of every pulse."""

import numpy as np

from socc.cavity import PulseTiming
from socc.io import open_archive, read_detections
from socc.io.keep import PulseTable, WaveformBudget, read_pulse_table
from socc.pipelines import run_station


def test_budget_keeps_every_first_alarm_and_stays_within_budget():
    n, m, pulse = 1000, 4, 1000.0
    rng = np.random.default_rng(1)
    alarm = rng.random((n, m)) < 0.05
    alarm[900, 3] = True
    alarm[:900, 3] = False                      # cavity 3 alarms first at pulse 900, after the budget is used
    budget = WaveformBudget(100 * pulse, n, pulse, m)
    kept = np.array([budget.keep(alarm[k], np.zeros(m)) for k in range(n)])
    assert kept[900]
    first = [int(np.argmax(alarm[:, j])) for j in range(m)]
    assert kept[first].all()
    assert kept.sum() <= 100 + m                # over only by first alarms, at most one per cavity
    assert kept[::budget.stride][: int(0.25 * 100)].all()   # the periodic context pulses from the start


def test_no_budget_keeps_all():
    budget = WaveformBudget(None, 10, 1.0, 2)
    assert all(budget.keep(np.zeros(2, bool)) for _ in range(10))


def test_pulse_table_round_trip(tmp_path):
    path = tmp_path / "p.csv"
    table = PulseTable(path, ["A", "B"])
    status = np.array([["ok", "reference"], ["ok", "ok"]], object)
    table.append([7, 9], status, np.array([[0, 1], [1, 0]]), np.array([[0.5, np.nan], [2.0, 1.0]]),
                 np.full((2, 2), 20.0), np.array([[19.9, 20.1], [20.0, 20.2]]), np.array([[0, 1], [2, 0]]),
                 np.full((2, 2), 1e10))
    table.close()
    ids, names, rows = read_pulse_table(path)
    assert ids.tolist() == [7, 9] and names == ["A", "B"]
    assert rows["alarm"].tolist() == [[0, 1], [1, 0]] and rows["label"][1, 0] == 2
    assert np.isnan(rows["score"][0, 1]) and rows["field_mv_m"][1, 1] == 20.2
    contract = read_detections(path)               # the detection table's columns come first
    assert list(contract)[:5] == ["pulse_id", "cavity", "status", "alarm", "score"]


def test_run_with_a_budget_keeps_the_table_whole_and_the_archive_small(tmp_path):
    archive, table = tmp_path / "run.h5", tmp_path / "pulses.csv"
    pulse_bytes = 3 * 2 * PulseTiming().n_samples * 8     # probe, forward, reflected as complex64
    run_station(2, 300, seed=5, output=archive, baselines=(), table=table, waveform_budget=40 * pulse_bytes)
    ids, _, rows = read_pulse_table(table)
    assert len(ids) == 350 and np.all(np.diff(ids) > 0)   # 50 reference + 300 controlled pulses
    with open_archive(archive) as run:
        kept_ids = run.file["pulse_id"][()]
        alarm = run.file["decisions"]["alarm"][()]
    assert 10 < len(kept_ids) <= 40 + 2 and set(kept_ids) <= set(ids)
    first = [ids[np.argmax(rows["alarm"][:, j])] for j in range(2) if rows["alarm"][:, j].any()]
    assert set(first) <= set(kept_ids)
    # the archive's decisions are the table's rows of the kept pulses
    where = np.searchsorted(ids, kept_ids)
    assert np.array_equal(alarm, rows["alarm"][where])
