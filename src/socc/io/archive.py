"""Pulse archives: HDF5 files following the contract `docs/archive.md` (format version 1).

The writer appends and flushes pulse by pulse (or chunk by chunk), so a recorder that is
killed leaves a file readable up to its last flush: after every flush it records the
number of complete pulses in the root attribute ``committed_pulses``, and its root attribute
``state`` says ``writing`` until it is closed, then ``complete`` (or ``interrupted`` when the
work that wrote it stopped early) — additions to the contract that readers ignoring them lose
nothing by. The reader accepts every file that follows the contract and refuses anything else
with one line naming the first problem; a read error part way names the file, the dataset and
the pulses.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..errors import ArchiveFormatError
from ..pulses import PulseBatch
from ._handle import FileOwner
from ..truth import Truth

__all__ = ["ArchiveWriter", "ArchiveInfo", "Truth", "open_archive", "read_archive", "iter_archive", "archive_info"]

FORMAT = "socc-pulse-archive"
VERSION = 1
_WAVEFORMS = ("probe", "forward", "reflected")
_TRUTH_PER_PULSE = ("label", "q0_min", "half_bandwidth_hz", "detuning_hz")


class ArchiveWriter(FileOwner):
    """Write a pulse archive, appending and flushing batch by batch.

    Parameters
    ----------
    path : str or Path
    cavities : sequence of str
    n_samples : int
    sample_rate_hz, f0_hz : float
    station : str, optional
    dtype : numpy dtype, complex64 or complex128
    truth : bool
        Create the `/truth` group (simulated archives); needs ``quench_limit``.
    quench_limit : array_like, shape (n_cavities,), MV/m
    overwrite : bool
        Replace an existing file; otherwise an existing file is an error.
    chunk_pulses : int
        Pulses per HDF5 chunk (1 to 64, the sample axis is never split).
    compression : str, optional
        ``"gzip"`` (level 4, byte shuffle: any HDF5 reader), ``"blosc"`` (Blosc LZ4, byte
        shuffle) or ``"zstd"`` (Blosc2 Zstandard, byte shuffle); the last two need hdf5plugin,
        imported, to write and to read. Ratios and speeds: docs/benchmarks.md (bench_archive).
    decisions : bool
        Create the optional group `/decisions` (socc's addition: ``alarm`` int8, ``score``
        float64, ``status`` str, per pulse and cavity), for closed-loop runs.
    beam : bool
        Create the optional dataset ``beam_current`` (float32, (n_pulses, n_samples), mA): the
        station has beam. A batch without beam current is then recorded with zero current.

    Examples
    --------
    >>> with ArchiveWriter("run.h5", ["C1"], 1820) as writer:   # doctest: +SKIP
    ...     writer.append(batch)
    """

    def __init__(self, path, cavities, n_samples, *, sample_rate_hz=1e6, f0_hz=1.3e9, station=None,
                 dtype=np.complex64, truth=False, quench_limit=None, overwrite=False, chunk_pulses=16,
                 compression=None, decisions=False, beam=False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; pass overwrite=True (--overwrite) to replace it")
        dtype = np.dtype(dtype)
        if dtype not in (np.complex64, np.complex128):
            raise ValueError(f"dtype must be complex64 or complex128, got {dtype}")
        if not 1 <= chunk_pulses <= 64:
            raise ValueError(f"chunk_pulses must be in 1..64, got {chunk_pulses}")
        self.cavities = tuple(str(c) for c in cavities)
        self.n_samples = int(n_samples)
        self._truth = bool(truth)
        if self._truth and quench_limit is None:
            raise ValueError("a truth group needs quench_limit")
        options = _compression(compression)
        self._file = h5py.File(self.path, "w")
        f = self._file
        f.attrs["format"] = FORMAT
        f.attrs["version"] = np.int64(VERSION)
        f.attrs["sample_rate_hz"] = float(sample_rate_hz)
        f.attrs["f0_hz"] = float(f0_hz)
        f.attrs["cavities"] = np.array(self.cavities, dtype=h5py.string_dtype())
        if station is not None:
            f.attrs["station"] = str(station)
        f.attrs["committed_pulses"] = np.int64(0)
        f.attrs["state"] = "writing"
        n_cav = len(self.cavities)
        wave = dict(shape=(0, n_cav, self.n_samples), maxshape=(None, n_cav, self.n_samples),
                    chunks=(chunk_pulses, n_cav, self.n_samples), dtype=dtype, **options)
        for name in _WAVEFORMS:
            f.create_dataset(name, **wave)
        f.create_dataset("pulse_id", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(1024,))
        f.create_dataset("timestamp", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(1024,))
        f.create_dataset("setpoint", shape=(0, n_cav), maxshape=(None, n_cav), dtype=np.float64,
                         chunks=(256, n_cav))
        self._beam = bool(beam)
        if self._beam:
            f.create_dataset("beam_current", shape=(0, self.n_samples), maxshape=(None, self.n_samples),
                             dtype=np.float32, chunks=(chunk_pulses, self.n_samples), **options)
        if self._truth:
            g = f.create_group("truth")
            per_pulse = dict(shape=(0, n_cav), maxshape=(None, n_cav), chunks=(256, n_cav))
            g.create_dataset("label", dtype=np.int8, **per_pulse)
            for name in ("q0_min", "half_bandwidth_hz", "detuning_hz"):
                g.create_dataset(name, dtype=np.float64, **per_pulse)
            g.create_dataset("fault", dtype=h5py.string_dtype(), **per_pulse)
            g.create_dataset("external_q", dtype=np.float64, **per_pulse)
            g.create_dataset("beam_ma", shape=(0,), maxshape=(None,), chunks=(1024,), dtype=np.float64)
            g.create_dataset("quench_limit", data=np.asarray(quench_limit, float).reshape(n_cav))
        self._decisions = bool(decisions)
        if self._decisions:
            g = f.create_group("decisions")
            per_pulse = dict(shape=(0, n_cav), maxshape=(None, n_cav), chunks=(256, n_cav))
            g.create_dataset("alarm", dtype=np.int8, **per_pulse)
            g.create_dataset("score", dtype=np.float64, **per_pulse)
            g.create_dataset("status", dtype=h5py.string_dtype(), **per_pulse)
        f.flush()
        # handles kept: a lookup by name costs more than a small write
        self._sets = {name: f[name] for name in (*_WAVEFORMS, "pulse_id", "timestamp", "setpoint")}
        if self._beam:
            self._sets["beam_current"] = f["beam_current"]
        for group in ("truth", "decisions"):
            if group in f:
                self._sets.update({f"{group}/{name}": f[group][name] for name in f[group] if name != "quench_limit"})
        self._dtype = dtype
        self.n_pulses = 0
        self._last_id = None

    def append(self, batch: PulseBatch, truth=None, decisions=None) -> None:
        """Append the pulses of ``batch`` (and their truth and decisions) and flush to disk.

        ``decisions`` is a dict of arrays (n_pulses, n_cavities): ``alarm``, ``score``, ``status``.
        """
        if self._file is None:
            raise ValueError(f"{self.path} is closed")
        if batch.cavities != self.cavities or batch.n_samples != self.n_samples:
            raise ValueError(
                f"batch of cavities {batch.cavities} x {batch.n_samples} samples does not fit the archive "
                f"({self.cavities} x {self.n_samples})"
            )
        if self._last_id is not None and batch.n_pulses and batch.pulse_id[0] <= self._last_id:
            raise ValueError(f"pulse_id {batch.pulse_id[0]} does not follow the last one written ({self._last_id})")
        if self._truth and truth is None:
            raise ValueError("this archive has a truth group: append(batch, truth) needs the truth")
        if batch.has_beam and not self._beam:
            raise ValueError(f"{self.path} was created without beam_current (beam=False) but the batch has beam")
        f, start, stop = self._file, self.n_pulses, self.n_pulses + batch.n_pulses
        sets = self._sets

        def put(name, data):
            sets[name].resize(stop, axis=0)
            sets[name][start:stop] = data

        reflected = batch.reflected if batch.reflected is not None else batch.probe - batch.forward
        for name, data in (("probe", batch.probe), ("forward", batch.forward), ("reflected", reflected)):
            put(name, data.astype(self._dtype, copy=False))  # numpy converts faster than HDF5
        setpoint = batch.setpoint_per_cavity()
        if setpoint is None:
            setpoint = np.full((batch.n_pulses, batch.n_cavities), np.nan)
        for name, data in (("pulse_id", batch.pulse_id), ("timestamp", batch.timestamp), ("setpoint", setpoint)):
            put(name, data)
        if self._beam:
            beam = batch.beam_current if batch.beam_current is not None else np.zeros((batch.n_pulses, batch.n_samples))
            put("beam_current", beam.astype(np.float32))
        if self._truth:
            for name in _TRUTH_PER_PULSE:
                put(f"truth/{name}", getattr(truth, name))
            fault = truth.fault if truth.fault is not None else np.full(truth.label.shape, "")
            put("truth/fault", np.asarray(fault, dtype=object))
            shape = truth.label.shape
            put("truth/external_q", np.full(shape, np.nan) if truth.external_q is None else truth.external_q)
            put("truth/beam_ma", np.full(shape[0], np.nan) if truth.beam_ma is None else truth.beam_ma)
        if self._decisions:
            shape = (batch.n_pulses, batch.n_cavities)
            d = decisions or {}
            put("decisions/alarm", np.asarray(d.get("alarm", np.zeros(shape)), np.int8))
            put("decisions/score", np.asarray(d.get("score", np.full(shape, np.nan)), float))
            put("decisions/status", np.asarray(d.get("status", np.full(shape, "")), dtype=object))
        self.n_pulses = stop
        if batch.n_pulses:
            self._last_id = int(batch.pulse_id[-1])
        f.flush()
        f.attrs["committed_pulses"] = np.int64(stop)
        f.flush()

    def add_events(self, events) -> None:
        """Record operator events, ``(pulse_id, cavity name, kind)`` each (group ``/events``)."""
        events = list(events)
        if not events or self._file is None:
            return
        f = self._file
        if "events" not in f:
            g = f.create_group("events")
            g.create_dataset("pulse_id", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
            g.create_dataset("cavity", shape=(0,), maxshape=(None,), dtype=h5py.string_dtype(), chunks=(256,))
            g.create_dataset("kind", shape=(0,), maxshape=(None,), dtype=h5py.string_dtype(), chunks=(256,))
        g = f["events"]
        start, stop = g["pulse_id"].shape[0], g["pulse_id"].shape[0] + len(events)
        for index, name in enumerate(("pulse_id", "cavity", "kind")):
            g[name].resize(stop, axis=0)
            g[name][start:stop] = np.array([e[index] for e in events], dtype=np.int64 if index == 0 else object)
        f.flush()

    def close(self, complete: bool = True) -> None:
        """Close the file, recording in ``state`` whether the work that wrote it finished
        (``complete``) or stopped early (``interrupted``)."""
        if self._file is not None:
            self._file.attrs["state"] = "complete" if complete else "interrupted"
            self._file.flush()
        super().close()

    def __exit__(self, exc_type, *exc):
        self.close(complete=exc_type is None)


_FILTER_NAMES = {1: "gzip", 2: "shuffle", 3: "fletcher32", 4: "szip", 32001: "Blosc", 32026: "Blosc2", 32015: "Zstandard", 32004: "LZ4", 307: "bzip2", 32008: "bitshuffle"}


def _load_filters() -> bool:
    """Register hdf5plugin's filters (Blosc, Blosc2, Zstandard, ...) if it is installed, so that
    archives compressed with them read like any other; False when it is not. Called only for an
    archive that needs a filter HDF5 lacks (the import costs some 30 ms)."""
    try:
        import hdf5plugin  # noqa: F401
    except ImportError:
        return False
    return True


def _missing_filter(dataset):
    """The name of a filter ``dataset`` needs that this HDF5 library cannot apply, or None."""
    plist = dataset.id.get_create_plist()
    for index in range(plist.get_nfilters()):
        code = plist.get_filter(index)[0]
        if not h5py.h5z.filter_avail(code):
            return f"{_FILTER_NAMES.get(code, 'filter')} (HDF5 filter {code})"
    return None


def _compression(name):
    if name is None:
        return {}
    if name == "gzip":
        return {"compression": "gzip", "compression_opts": 4, "shuffle": True}
    if name in ("blosc", "zstd"):
        try:
            import hdf5plugin
        except ImportError:
            from ..errors import MissingDependencyError

            raise MissingDependencyError(f"{name} compression needs hdf5plugin: pip install hdf5plugin") from None
        if name == "blosc":
            return dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
        return dict(hdf5plugin.Blosc2(cname="zstd", clevel=5, filters=hdf5plugin.Blosc2.SHUFFLE))
    raise ValueError(f"compression must be None, 'gzip', 'blosc' or 'zstd', got {name!r}")


# -- reading ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class ArchiveInfo:
    """What an archive holds (without reading the waveforms)."""

    path: Path
    n_pulses: int
    n_cavities: int
    n_samples: int
    sample_rate_hz: float
    f0_hz: float
    cavities: tuple[str, ...]
    station: str | None
    dtype: str
    has_reflected: bool
    has_setpoint: bool
    has_truth: bool
    first_pulse_id: int | None
    last_pulse_id: int | None
    state: str | None = None
    has_beam: bool = False
    has_events: bool = False


class _Archive(FileOwner):
    """An open, validated archive (use :func:`open_archive`)."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise ArchiveFormatError(f"{self.path}: no such file")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as error:
            self._file = None
            if "lock" in str(error).lower():
                raise ArchiveFormatError(
                    f"{self.path}: the file is open for writing in another process (HDF5 file lock); wait until "
                    "it is closed, or read the pulses committed so far with HDF5_USE_FILE_LOCKING=FALSE") from None
            raise ArchiveFormatError(f"{self.path}: not a readable HDF5 file ({_short(error)})") from None
        try:
            self.info = self._validate()
        except ArchiveFormatError:
            self.close()
            raise
        except (OSError, KeyError, ValueError, TypeError) as error:
            self.close()
            raise ArchiveFormatError(f"{self.path}: unreadable archive ({_short(error)})") from None

    def _fail(self, message):
        raise ArchiveFormatError(f"{self.path}: {message}")

    def _validate(self) -> ArchiveInfo:
        f = self._file
        for name in ("probe", "forward", "reflected", "beam_current"):
            if isinstance(f.get(name), h5py.Dataset):
                missing = _missing_filter(f[name])
                if missing is not None and _load_filters():
                    missing = _missing_filter(f[name])
                if missing is not None:
                    self._fail(f"dataset '{name}' is compressed with {missing}, which this installation cannot "
                               "read: pip install hdf5plugin")
        attrs = f.attrs
        fmt = _text(attrs.get("format"))
        if fmt != FORMAT:
            self._fail(f"root attribute 'format' is {fmt!r}, expected {FORMAT!r}")
        version = attrs.get("version")
        if version is None or np.ndim(version) != 0 or int(version) != VERSION:
            self._fail(f"root attribute 'version' is {version!r}, expected {VERSION}")
        for name in ("sample_rate_hz", "f0_hz"):
            value = attrs.get(name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                self._fail(f"root attribute {name!r} is missing or not a number ({value!r})")
            if not np.isfinite(value) or value <= 0:
                self._fail(f"root attribute {name!r} must be positive, got {value}")
        if "cavities" not in attrs:
            self._fail("root attribute 'cavities' is missing")
        cavities = tuple(_text(c) for c in np.atleast_1d(attrs["cavities"]))
        for name in ("probe", "forward"):
            if name not in f or not isinstance(f[name], h5py.Dataset):
                self._fail(f"dataset {name!r} is missing")
        probe = f["probe"]
        if probe.dtype not in (np.complex64, np.complex128):
            self._fail(f"dataset 'probe' has dtype {probe.dtype}, expected complex64 or complex128")
        if probe.ndim != 3:
            self._fail(f"dataset 'probe' has shape {probe.shape}, expected (n_pulses, n_cavities, n_samples)")
        n_pulses, n_cav, n_samples = probe.shape
        if n_cav != len(cavities):
            self._fail(f"'cavities' names {len(cavities)} cavities but 'probe' has {n_cav}")
        if len(set(cavities)) != len(cavities):
            self._fail(f"cavity names are not unique: {list(cavities)}")
        committed = attrs.get("committed_pulses")
        if committed is not None:
            n_pulses = min(n_pulses, int(committed))
        for name in ("forward", "reflected"):
            if name not in f:
                continue
            data = f[name]
            if data.dtype not in (np.complex64, np.complex128):
                self._fail(f"dataset {name!r} has dtype {data.dtype}, expected complex64 or complex128")
            if data.ndim != 3 or data.shape[1:] != (n_cav, n_samples) or data.shape[0] < n_pulses:
                self._fail(f"dataset {name!r} has shape {data.shape}, expected {probe.shape} like 'probe'")
        for name in ("pulse_id", "timestamp"):
            if name not in f:
                self._fail(f"dataset {name!r} is missing")
            if f[name].ndim != 1 or f[name].shape[0] < n_pulses:
                self._fail(f"dataset {name!r} has shape {f[name].shape}, expected ({n_pulses},)")
        if f["pulse_id"].dtype.kind not in "iu":
            self._fail(f"dataset 'pulse_id' has dtype {f['pulse_id'].dtype}, expected int64")
        if f["timestamp"].dtype.kind != "f":
            self._fail(f"dataset 'timestamp' has dtype {f['timestamp'].dtype}, expected float64")
        if committed is None and (f["pulse_id"].shape[0] != n_pulses or f["timestamp"].shape[0] != n_pulses):
            self._fail(f"datasets 'pulse_id'/'timestamp' have {f['pulse_id'].shape[0]} pulses, 'probe' {n_pulses}")
        ids = f["pulse_id"][:n_pulses]
        steps = np.diff(ids)
        if np.any(steps <= 0):
            bad = int(np.argmax(steps <= 0))
            what = "repeated" if steps[bad] == 0 else "decreasing"
            self._fail(f"pulse_id is not strictly increasing: {what} id {ids[bad + 1]} at pulse {bad + 1}")
        if "setpoint" in f:
            sp = f["setpoint"]
            if sp.dtype.kind != "f" or sp.shape[1:] not in ((), (n_cav,)) or sp.shape[0] < n_pulses:
                self._fail(f"dataset 'setpoint' has shape {sp.shape} dtype {sp.dtype}, expected float64 "
                           f"({n_pulses},) or ({n_pulses}, {n_cav})")
        has_beam = "beam_current" in f
        if has_beam:
            beam = f["beam_current"]
            if beam.dtype.kind != "f" or beam.ndim != 2 or beam.shape[1] != n_samples or beam.shape[0] < n_pulses:
                self._fail(f"dataset 'beam_current' has shape {beam.shape} dtype {beam.dtype}, expected float32 "
                           f"({n_pulses}, {n_samples}) (mA on the waveform time base)")
        has_events = "events" in f
        if has_events:
            g = f["events"]
            for name in ("pulse_id", "cavity", "kind"):
                if name not in g or g[name].ndim != 1 or g[name].shape != g["pulse_id"].shape:
                    self._fail(f"group 'events' needs 1-d datasets pulse_id, cavity and kind of one length")
        has_truth = "truth" in f
        if has_truth:
            g = f["truth"]
            for name in _TRUTH_PER_PULSE:
                if name not in g:
                    self._fail(f"dataset 'truth/{name}' is missing")
                if g[name].shape[1:] != (n_cav,) or g[name].shape[0] < n_pulses:
                    self._fail(f"dataset 'truth/{name}' has shape {g[name].shape}, expected ({n_pulses}, {n_cav})")
            if "quench_limit" not in g or g["quench_limit"].shape != (n_cav,):
                self._fail(f"dataset 'truth/quench_limit' is missing or not shaped ({n_cav},)")
        return ArchiveInfo(
            path=self.path, n_pulses=n_pulses, n_cavities=n_cav, n_samples=n_samples,
            sample_rate_hz=float(attrs["sample_rate_hz"]), f0_hz=float(attrs["f0_hz"]), cavities=cavities,
            station=_text(attrs["station"]) if "station" in attrs else None, dtype=str(probe.dtype),
            has_reflected="reflected" in f, has_setpoint="setpoint" in f, has_truth=has_truth,
            first_pulse_id=int(ids[0]) if n_pulses else None, last_pulse_id=int(ids[-1]) if n_pulses else None,
            state=_text(attrs["state"]) if "state" in attrs else None, has_beam=has_beam, has_events=has_events,
        )

    def _read(self, name, start, stop):
        """``name[start:stop]``; a read error (a corrupted compressed chunk, a truncated file)
        becomes an ArchiveFormatError naming the file, the dataset and the pulses."""
        try:
            return self._file[name][start:stop]
        except (OSError, ValueError, RuntimeError) as error:
            raise ArchiveFormatError(f"{self.path}: dataset {name!r}, pulses {start}..{stop - 1}: cannot be read "
                                     f"({_short(error)})") from None

    def batch(self, start=0, stop=None) -> PulseBatch:
        """Pulses ``start:stop`` as a PulseBatch."""
        info = self.info
        start, stop, _ = slice(start, stop).indices(info.n_pulses)
        setpoint = None
        if info.has_setpoint:
            setpoint = self._read("setpoint", start, stop)
            if np.all(np.isnan(setpoint)):
                setpoint = None
        return PulseBatch(
            forward=self._read("forward", start, stop), probe=self._read("probe", start, stop),
            reflected=self._read("reflected", start, stop) if info.has_reflected else None,
            sample_rate_hz=info.sample_rate_hz, pulse_id=self._read("pulse_id", start, stop),
            timestamp=self._read("timestamp", start, stop), setpoint=setpoint, cavities=info.cavities,
            f0_hz=info.f0_hz, station=info.station,
            beam_current=self._read("beam_current", start, stop) if info.has_beam else None,
        )

    def events(self):
        """The operator events of the archive (socc's optional group ``/events``): a list of
        ``(pulse_id, cavity name, kind)``, e.g. a coupler move (``qext-move``); [] without."""
        if not self.info.has_events:
            return []
        g = self._file["events"]
        return [(int(p), _text(c), _text(k)) for p, c, k in zip(g["pulse_id"][()], g["cavity"][()], g["kind"][()])]

    def truth(self, start=0, stop=None) -> Truth | None:
        if not self.info.has_truth:
            return None
        start, stop, _ = slice(start, stop).indices(self.info.n_pulses)
        read = lambda name: self._read(f"truth/{name}", start, stop)
        fault = None
        if "fault" in self._file["truth"]:
            fault = np.array([[_text(x) for x in row] for row in read("fault")], dtype=object)
            fault = fault.reshape(stop - start, self.info.n_cavities).astype(str)
        optional = lambda name: read(name) if name in self._file["truth"] else None
        return Truth(
            label=read("label").astype(np.int8), q0_min=read("q0_min"),
            half_bandwidth_hz=read("half_bandwidth_hz"), detuning_hz=read("detuning_hz"),
            quench_limit=self._file["truth/quench_limit"][()], fault=fault,
            external_q=optional("external_q"), beam_ma=optional("beam_ma"),
        )

    @property
    def file(self):
        """The open h5py.File (read-only use)."""
        return self._file


def open_archive(path) -> _Archive:
    """Open and validate an archive; use as a context manager. Raises ArchiveFormatError."""
    return _Archive(path)


def read_archive(path, start=0, stop=None):
    """Read pulses ``start:stop``: returns ``(PulseBatch, Truth or None)``."""
    with open_archive(path) as archive:
        return archive.batch(start, stop), archive.truth(start, stop)


def iter_archive(path, chunk=256):
    """Yield ``(PulseBatch, Truth or None)`` chunks of up to ``chunk`` pulses."""
    with open_archive(path) as archive:
        for start in range(0, archive.info.n_pulses, chunk):
            yield archive.batch(start, start + chunk), archive.truth(start, start + chunk)


def archive_info(path) -> ArchiveInfo:
    with open_archive(path) as archive:
        return archive.info


def _text(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return _text(value[()])
    return value if value is None or isinstance(value, str) else str(value)


def _short(error) -> str:
    return str(error).splitlines()[0][:200] if str(error) else type(error).__name__
