"""``socc serve --archive DIR``: every pulse and its decisions into rotating pulse archives.

Files follow the archive contract (docs/archive.md) with the ``/decisions`` group, named
``<station>-<first pulse id>-<UTC start>.h5``; each is written as ``NAME.partial`` and renamed
when it is closed (:mod:`socc.io.outputs`): at ``rotate_mb`` megabytes or ``rotate_minutes``
minutes, when the station's pulse counter restarts or its waveforms change shape, and when the
service stops. So ``socc detect`` and ``socc evaluate`` can replay any period from the closed
files, and a file with its final name is always whole.
"""

from __future__ import annotations

import os
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..io import ArchiveWriter, partial_path

__all__ = ["RotatingRecorder"]


class RotatingRecorder:
    """Append one-pulse batches with their decisions; rotate and close files cleanly."""

    def __init__(self, directory, *, station=None, rotate_mb=1024.0, rotate_minutes=60.0, clock=time.time):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        if not os.access(self.directory, os.W_OK):
            raise PermissionError(f"archive folder {self.directory} is not writable")
        self.station = station or "socc"
        self.rotate_bytes = float(rotate_mb) * 1e6
        self.rotate_seconds = float(rotate_minutes) * 60.0
        self.clock = clock
        self._writer = None
        self._name = None
        self._opened = 0.0
        self._bytes = 0
        self._shape = None
        self.closed_files = []

    def append(self, batch, decisions: dict) -> None:
        """``batch``: one or more pulses; ``decisions``: ``alarm``, ``score``, ``status`` arrays."""
        shape = (batch.cavities, batch.n_samples, batch.sample_rate_hz, batch.probe.dtype)
        if self._writer is not None and (
                shape != self._shape or batch.pulse_id[0] <= (self._writer._last_id or -1)
                or self._bytes >= self.rotate_bytes or self.clock() - self._opened >= self.rotate_seconds):
            self.rotate()
        if self._writer is None:
            self._open(batch)
            self._shape = shape
        self._writer.append(batch, decisions=decisions)
        self._bytes += batch.probe.nbytes * 3

    def _open(self, batch):
        stamp = datetime.fromtimestamp(self.clock(), tz=timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        self._name = self.directory / f"{self.station}-{int(batch.pulse_id[0]):010d}-{stamp}.h5"
        self._writer = ArchiveWriter(partial_path(self._name), batch.cavities, batch.n_samples,
                                     sample_rate_hz=batch.sample_rate_hz, f0_hz=batch.f0_hz, station=batch.station,
                                     overwrite=True, decisions=True, chunk_pulses=1)
        self._opened = self.clock()
        self._bytes = 0

    def rotate(self) -> Path | None:
        """Close the current file (renamed to its final name) and return its path."""
        if self._writer is None:
            return None
        self._writer.close(complete=True)
        os.replace(partial_path(self._name), self._name)
        self._writer = None
        self.closed_files.append(self._name)
        return self._name

    def close(self) -> None:
        self.rotate()

    @staticmethod
    def decisions_of(result) -> dict:
        """The ``/decisions`` rows of an engine result (one pulse)."""
        return {"alarm": np.asarray(result.alarm, np.int8)[None], "score": np.asarray(result.score, float)[None],
                "status": np.asarray(result.status, dtype=object)[None]}
