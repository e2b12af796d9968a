"""Which pulses a closed-loop run keeps the waveforms of, within a disk budget.

A long simulated run writes ~0.35 MB of waveforms per pulse of an 8-cavity station; the demo's
2,000 pulses would be 700 MB. :class:`WaveformBudget` decides, pulse by pulse as they come, which
pulses' waveforms go into the archive (pulse ids with gaps, as the archive contract allows), while
:class:`PulseTable` keeps every pulse's decision, set point, flattop field and truth in a CSV (the
detection table's columns first, so ``read_detections`` reads it).
"""

from __future__ import annotations

import csv
import math

import numpy as np

TABLE_COLUMNS = ("pulse_id", "cavity", "status", "alarm", "score", "setpoint_mv_m", "field_mv_m", "label", "q0_min")


class WaveformBudget:
    """Keep pulses' waveforms within ``budget_bytes``.

    Kept, in this order of priority: the first alarm of every cavity (always, so the pulse a
    report shows is there), every pulse with an alarm or a non-nominal truth label while events
    have used less than 3/4 of the budget, and one pulse in ``stride`` (chosen so that these
    take at most 1/4 of the budget over ``n_pulses``) for context. ``budget_bytes=None`` keeps all.
    """

    def __init__(self, budget_bytes, n_pulses, pulse_bytes, n_cavities):
        self.budget = None if budget_bytes is None else float(budget_bytes)
        self.pulse_bytes = float(pulse_bytes)
        periodic = 1 if self.budget is None else max(1, int(0.25 * self.budget // self.pulse_bytes))
        self.stride = max(1, math.ceil(n_pulses / periodic))
        self.alarmed = np.zeros(n_cavities, bool)
        self.kept = self.seen = 0

    @property
    def kept_bytes(self):
        return self.kept * self.pulse_bytes

    def keep(self, alarm, label=None) -> bool:
        """Decide for the next pulse (``alarm``, ``label``: (n_cavities,)); True keeps it."""
        alarm = np.asarray(alarm, bool)
        index, self.seen = self.seen, self.seen + 1
        first = bool((alarm & ~self.alarmed).any())
        self.alarmed |= alarm
        if self.budget is None:
            keep = True
        elif first:
            keep = True
        else:
            room = self.budget - self.kept_bytes - self.pulse_bytes
            event = bool(alarm.any()) or (label is not None and bool((np.asarray(label) != 0).any()))
            keep = room >= 0 and ((event and self.kept_bytes < 0.75 * self.budget) or index % self.stride == 0)
        self.kept += keep
        return keep


class PulseTable:
    """Every pulse's decisions of a run as CSV: one row per (pulse, cavity)."""

    def __init__(self, path, cavities):
        self.path = path
        self.cavities = list(cavities)
        self._file = open(path, "w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(TABLE_COLUMNS)

    def append(self, pulse_id, status, alarm, score, setpoint, field, label=None, q0_min=None):
        """Rows for pulses ``pulse_id`` (n,); every other argument (n, n_cavities)."""
        n, m = np.shape(alarm)
        label = np.full((n, m), -1) if label is None else label
        q0_min = np.full((n, m), np.nan) if q0_min is None else q0_min
        for i in range(n):
            for j in range(m):
                self._writer.writerow((int(pulse_id[i]), self.cavities[j], status[i][j], int(alarm[i][j]),
                                       f"{score[i][j]:.6g}", f"{setpoint[i][j]:.6g}", f"{field[i][j]:.6g}",
                                       int(label[i][j]), f"{q0_min[i][j]:.4g}"))

    def close(self):
        if self._file is not None:
            self._file.close()
            self._file = None


def read_pulse_table(path):
    """Read a :class:`PulseTable` CSV into ``{column: array (n_pulses, n_cavities)}`` and the
    pulse ids (n_pulses,) and cavity names, in file order."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    cavities = list(dict.fromkeys(r["cavity"] for r in rows))
    m = len(cavities)
    if not rows or len(rows) % m:
        raise ValueError(f"{path}: not a whole number of pulses of {m} cavities")
    out = {}
    for name in TABLE_COLUMNS[2:]:
        values = [r[name] for r in rows]
        kind = object if name == "status" else (int if name in ("alarm", "label") else float)
        out[name] = np.array(values, dtype=kind).reshape(-1, m)
    pulse_id = np.array([int(r["pulse_id"]) for r in rows[::m]], np.int64)
    return pulse_id, cavities, out
