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

__all__ = ["RotatingRecorder", "RecorderProcess"]


class RotatingRecorder:
    """Append one-pulse batches with their decisions; rotate and close files cleanly."""

    def __init__(self, directory, *, station=None, rotate_mb=1024.0, rotate_minutes=60.0, clock=time.time,
                 sync_pulses=10):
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
        self._unsynced = 0
        self.sync_pulses = int(sync_pulses)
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
        self._unsynced += batch.n_pulses
        if self.sync_pulses and self._unsynced >= self.sync_pulses:
            self._sync()

    def _sync(self):
        """Write the file's pages to disk now and drop them from the page cache: a recorder of
        14 MB/s would otherwise pile up gigabytes of dirty pages until the kernel's writeback
        competes with the decisions for the CPU."""
        self._unsynced = 0
        try:
            fd = self._writer._file.id.get_vfd_handle()
            os.fdatasync(fd)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        except (OSError, AttributeError, ValueError):
            pass  # another HDF5 driver, or a platform without fadvise: the kernel decides

    def _open(self, batch):
        stamp = datetime.fromtimestamp(self.clock(), tz=timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        self._name = self.directory / f"{self.station}-{int(batch.pulse_id[0]):010d}-{stamp}.h5"
        self._writer = ArchiveWriter(partial_path(self._name), batch.cavities, batch.n_samples,
                                     sample_rate_hz=batch.sample_rate_hz, f0_hz=batch.f0_hz, station=batch.station,
                                     overwrite=True, decisions=True, chunk_pulses=1,
                                     beam=batch.beam_current is not None)
        self._opened = self.clock()
        self._bytes = 0

    def rotate(self) -> Path | None:
        """Close the current file (renamed to its final name) and return its path."""
        if self._writer is None:
            return None
        self._writer.close(complete=True)
        try:  # the last pages of the file, out of the cache as well
            with open(partial_path(self._name), "rb") as handle:
                os.fdatasync(handle.fileno())
                os.posix_fadvise(handle.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)
        except (OSError, AttributeError):
            pass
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


def _record_loop(channel, directory, station, rotate_mb, rotate_minutes, closed):
    """The recorder process: append what arrives until None, then close the file cleanly."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the service decides when the recorder stops
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        os.nice(10)   # background work: the decisions' thread wins the core when a pulse comes
    except OSError:
        pass
    recorder = RotatingRecorder(directory, station=station, rotate_mb=rotate_mb, rotate_minutes=rotate_minutes)
    try:
        while True:
            item = channel.get()
            if item is None:
                break
            recorder.append(*item)
    finally:
        recorder.close()
        for path in recorder.closed_files:
            closed.put(str(path))


class RecorderProcess:
    """A :class:`RotatingRecorder` in a process of its own.

    HDF5 writes hold Python's interpreter lock (h5py does not release it): in the service's
    process, recording a 32-cavity station would take some 6 ms per pulse from the decisions.
    The pulses go to this process through a bounded queue; when it is full, a pulse is not
    recorded (counted in :attr:`dropped`), the decisions never wait for the disk.
    """

    def __init__(self, directory, *, station=None, rotate_mb=1024.0, rotate_minutes=60.0, capacity=100):
        import multiprocessing

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        if not os.access(directory, os.W_OK):
            raise PermissionError(f"archive folder {directory} is not writable")
        context = multiprocessing.get_context("spawn")  # no fork of a process with threads
        self._queue = context.Queue(maxsize=capacity)
        self._closed = context.Queue()
        self._process = context.Process(target=_record_loop, name="socc-recorder", daemon=True,
                                        args=(self._queue, str(directory), station, rotate_mb, rotate_minutes,
                                              self._closed))
        self._process.start()
        self.dropped = 0
        self.closed_files = []

    def append(self, batch, decisions) -> bool:
        """Hand one pulse (complex64 on the way) to the recorder; False if it was dropped."""
        import queue

        from ..pulses import PulseBatch

        narrow = lambda x: None if x is None else x.astype(np.complex64)
        compact = PulseBatch(narrow(batch.forward), narrow(batch.probe), reflected=narrow(batch.reflected),
                             sample_rate_hz=batch.sample_rate_hz, pulse_id=batch.pulse_id, timestamp=batch.timestamp,
                             setpoint=batch.setpoint, cavities=batch.cavities, f0_hz=batch.f0_hz, station=batch.station,
                             beam_current=batch.beam_current)
        try:
            self._queue.put_nowait((compact, decisions))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def close(self, timeout=60.0) -> None:
        """Stop after the queued pulses are written; the last file is closed and renamed."""
        import queue

        self._queue.put(None)
        self._process.join(timeout)
        if self._process.is_alive():
            self._process.terminate()
        while True:
            try:
                self.closed_files.append(Path(self._closed.get(timeout=0.1)))
            except queue.Empty:
                break
