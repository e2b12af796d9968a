"""Truth files: what a simulator knew about every pulse it served, without the waveforms.

``socc ioc --truth FILE`` writes one (the waveforms went out over the network; socc serve's
``--archive`` records them). Layout: root attributes ``format = "socc-truth"``, ``version = 1``,
``cavities``, ``state`` (as an archive's); datasets ``pulse_id`` (int64), ``timestamp`` (float64),
``setpoint`` and ``field`` (float64, (n_pulses, n_cavities), MV/m: the set point and the mean
flattop field of each pulse) and the group ``/truth`` of the archive contract (docs/archive.md). ``socc evaluate ARCHIVE --truth FILE`` scores an archive against it,
matching pulses by ``pulse_id``.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from ..errors import ArchiveFormatError
from ..truth import Truth
from ._handle import FileOwner

__all__ = ["TruthWriter", "read_truth_file", "FORMAT"]

FORMAT = "socc-truth"
_PER_PULSE = ("label", "q0_min", "half_bandwidth_hz", "detuning_hz")


class TruthWriter(FileOwner):
    """Append the truth of served pulses, flushed pulse by pulse."""

    def __init__(self, path, cavities, quench_limit, *, overwrite=False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; pass overwrite=True (--overwrite) to replace it")
        n = len(cavities)
        self._file = f = h5py.File(self.path, "w")
        f.attrs["format"] = FORMAT
        f.attrs["version"] = np.int64(1)
        f.attrs["cavities"] = np.array([str(c) for c in cavities], dtype=h5py.string_dtype())
        f.attrs["state"] = "writing"
        f.create_dataset("pulse_id", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(1024,))
        f.create_dataset("timestamp", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(1024,))
        f.create_dataset("setpoint", shape=(0, n), maxshape=(None, n), dtype=np.float64, chunks=(256, n))
        f.create_dataset("field", shape=(0, n), maxshape=(None, n), dtype=np.float64, chunks=(256, n))
        g = f.create_group("truth")
        for name in _PER_PULSE:
            g.create_dataset(name, shape=(0, n), maxshape=(None, n), chunks=(256, n),
                             dtype=np.int8 if name == "label" else np.float64)
        g.create_dataset("fault", shape=(0, n), maxshape=(None, n), chunks=(256, n), dtype=h5py.string_dtype())
        g.create_dataset("external_q", shape=(0, n), maxshape=(None, n), chunks=(256, n), dtype=np.float64)
        g.create_dataset("beam_ma", shape=(0,), maxshape=(None,), chunks=(1024,), dtype=np.float64)
        g.create_dataset("quench_limit", data=np.asarray(quench_limit, float).reshape(n))
        self.n_pulses = 0

    def append(self, pulse_id, timestamp, setpoint, truth: Truth, field=None) -> None:
        f, start = self._file, self.n_pulses
        stop = start + truth.label.shape[0]
        field = np.full(truth.label.shape, np.nan) if field is None else np.atleast_2d(field)
        for name, data in (("pulse_id", np.atleast_1d(pulse_id)), ("timestamp", np.atleast_1d(timestamp)),
                           ("setpoint", np.atleast_2d(setpoint)), ("field", field)):
            f[name].resize(stop, axis=0)
            f[name][start:stop] = data
        g = f["truth"]
        for name in _PER_PULSE:
            g[name].resize(stop, axis=0)
            g[name][start:stop] = getattr(truth, name)
        g["fault"].resize(stop, axis=0)
        g["fault"][start:stop] = np.asarray(truth.fault if truth.fault is not None else
                                            np.full(truth.label.shape, ""), dtype=object)
        absent = {"external_q": truth.label.shape, "beam_ma": (stop - start,)}
        for name, shape in absent.items():
            data = getattr(truth, name)
            g[name].resize(stop, axis=0)
            g[name][start:stop] = np.full(shape, np.nan) if data is None else data
        self.n_pulses = stop
        f.flush()

    def close(self, complete: bool = True) -> None:
        if self._file is not None:
            self._file.attrs["state"] = "complete" if complete else "interrupted"
        super().close()


def read_truth_file(path, field=False):
    """``(pulse_id, timestamp, setpoint, Truth)`` of a truth file (with ``field``, the flattop
    field as a fifth item); ArchiveFormatError if it is not one."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as error:
        raise ArchiveFormatError(f"{path}: not a readable HDF5 file ({str(error).splitlines()[0]})") from None
    with f:
        if f.attrs.get("format") not in (FORMAT, FORMAT.encode()):
            raise ArchiveFormatError(f"{path}: root attribute 'format' is {f.attrs.get('format')!r}, "
                                     f"expected {FORMAT!r}")
        g = f["truth"]
        n = f["pulse_id"].shape[0]
        fault = np.array([[x.decode() if isinstance(x, bytes) else str(x) for x in row]
                          for row in g["fault"][:n]]).reshape(n, -1) if n else np.zeros((0, g["label"].shape[1]), str)
        truth = Truth(label=g["label"][:n].astype(np.int8), q0_min=g["q0_min"][:n],
                      half_bandwidth_hz=g["half_bandwidth_hz"][:n], detuning_hz=g["detuning_hz"][:n],
                      quench_limit=g["quench_limit"][()], fault=fault,
                      external_q=g["external_q"][:n] if "external_q" in g else None,
                      beam_ma=g["beam_ma"][:n] if "beam_ma" in g else None)
        out = (f["pulse_id"][:n], f["timestamp"][:n], f["setpoint"][:n], truth)
        return out + (f["field"][:n],) if field else out
