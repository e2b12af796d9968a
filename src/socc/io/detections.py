"""Detection tables (CSV): one row per (pulse, cavity), the contract's columns first.

Columns: ``pulse_id,cavity,status,alarm,score`` (contract), then ``fault``, ``half_bandwidth_hz``,
``detuning_hz``, ``eigenvalue_re``, ``eigenvalue_im`` (rad/s), ``r1``, ``r2`` (rad/s, eq. 6) and
``loaded_q``. Written chunk by chunk and flushed, so an interrupted run keeps its rows.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ._handle import FileOwner

__all__ = ["DetectionWriter", "read_detections", "COLUMNS"]

COLUMNS = ("pulse_id", "cavity", "status", "alarm", "score", "fault", "half_bandwidth_hz", "detuning_hz",
           "eigenvalue_re", "eigenvalue_im", "r1", "r2", "loaded_q")


def _fmt(x):
    return "" if not np.isfinite(x) else f"{x:.6g}"


class DetectionWriter(FileOwner):
    """Append Decisions to a CSV detection table."""

    def __init__(self, path, overwrite=False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; pass --overwrite to replace it")
        self._file = open(self.path, "w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(COLUMNS)
        self._file.flush()
        self.rows = 0

    def append(self, decisions) -> None:
        two_pi = 2 * np.pi
        for p, pulse_id in enumerate(decisions.pulse_id):
            for c, name in enumerate(decisions.cavities):
                lam = decisions.eigenvalue[p, c]
                self._writer.writerow([
                    int(pulse_id), name, decisions.status[p, c], int(decisions.alarm[p, c]),
                    _fmt(decisions.score[p, c]), decisions.fault[p, c],
                    _fmt(decisions.half_bandwidth[p, c] / two_pi), _fmt(decisions.detuning[p, c] / two_pi),
                    _fmt(lam.real), _fmt(lam.imag), _fmt(decisions.residuals["r1"][p, c]),
                    _fmt(decisions.residuals["r2"][p, c]), _fmt(decisions.loaded_q[p, c]),
                ])
                self.rows += 1
        self._file.flush()



def read_detections(path):
    """The table as a dict of numpy arrays (column name -> values)."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    out = {}
    for column in COLUMNS:
        values = [row.get(column, "") for row in rows]
        if column in ("cavity", "status", "fault"):
            out[column] = np.array(values, dtype=str)
        elif column in ("pulse_id", "alarm"):
            out[column] = np.array(values, dtype=np.int64)
        else:
            out[column] = np.array([float(v) if v else np.nan for v in values])
    return out
