"""`PulseBatch`: the one data type that crosses every boundary of socc.

A batch holds complex baseband waveforms shaped ``(n_pulses, n_cavities, n_samples)``
(pulse axis first, time axis last) and the per-pulse metadata of the pulse-archive
contract. It is validated once, on construction; the core trusts it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import PulseShapeError, PulseValueError

__all__ = ["PulseBatch", "concatenate"]

DEFAULT_REPETITION_RATE_HZ = 10.0


def _as_waveform(name: str, value, shape=None) -> np.ndarray:
    array = np.asarray(value)
    if array.dtype.kind not in "biufc":
        raise PulseValueError(f"{name} must hold numbers, got dtype {array.dtype}")
    if array.ndim == 2:
        array = array[:, np.newaxis, :]
    if array.ndim != 3:
        raise PulseShapeError(
            f"{name} must be shaped (n_pulses, n_cavities, n_samples) "
            f"or (n_pulses, n_samples), got shape {np.shape(value)}"
        )
    if array.dtype.kind != "c":
        array = array.astype(np.complex128)
    elif array.dtype not in (np.complex64, np.complex128):
        array = array.astype(np.complex128)
    array = np.ascontiguousarray(array)  # time axis last and contiguous: the core's fast path
    if shape is not None and array.shape != shape:
        raise PulseShapeError(f"{name} has shape {array.shape}, expected {shape} like probe")
    if array.shape[-1] < 2:
        raise PulseShapeError(f"{name} needs at least 2 samples per pulse, got {array.shape[-1]}")
    return array


@dataclass(frozen=True, eq=False)
class PulseBatch:
    """RF pulses of one station: forward and probe (and reflected) waveforms.

    Parameters
    ----------
    forward : array_like, complex, shape (n_pulses, n_cavities, n_samples) or (n_pulses, n_samples)
        Calibrated forward wave, MV/m. Convention: ``dV/dt = (-w12 + j dw) V + 2 w12ext F``
        (see ``docs/conventions.md``).
    probe : array_like, complex, same shape
        Calibrated cavity field (probe), MV/m.
    sample_rate_hz : float
        Sample rate of the waveforms, Hz. Sample k is at ``t = k / sample_rate_hz``.
    reflected : array_like, complex, same shape, optional
        Calibrated reflected wave, MV/m (``reflected = probe - forward`` when calibrated).
    pulse_id : array_like of int, shape (n_pulses,), optional
        Macropulse numbers, strictly increasing (gaps allowed). Default ``0 .. n_pulses-1``.
    timestamp : array_like of float, shape (n_pulses,), optional
        Seconds since the Unix epoch. Default: pulse ids at 10 Hz.
    setpoint : array_like of float, shape (n_pulses,) or (n_pulses, n_cavities), optional
        Flattop amplitude set point, MV/m.
    cavities : sequence of str, optional
        One unique name per cavity. Default ``C1 .. Cn``.
    f0_hz : float
        RF frequency, Hz (1.3e9 for TESLA cavities).
    station : str, optional
        RF station name.
    beam_current : array_like of float, shape (n_pulses, n_samples), optional
        Beam current through the station, mA, on the waveforms' time base (one beam through
        all cavities, on crest); None means no beam.

    Examples
    --------
    >>> import numpy as np
    >>> from socc import PulseBatch
    >>> batch = PulseBatch(np.ones((3, 100)), np.ones((3, 100)), sample_rate_hz=1e6)
    >>> batch.shape
    (3, 1, 100)
    """

    forward: np.ndarray
    probe: np.ndarray
    sample_rate_hz: float
    reflected: np.ndarray | None = None
    pulse_id: np.ndarray | None = None
    timestamp: np.ndarray | None = None
    setpoint: np.ndarray | None = None
    cavities: tuple[str, ...] | None = None
    f0_hz: float = 1.3e9
    station: str | None = None
    beam_current: np.ndarray | None = None
    _validated: bool = field(default=False, repr=False)

    def __post_init__(self):
        probe = _as_waveform("probe", self.probe)
        forward = _as_waveform("forward", self.forward, probe.shape)
        reflected = None
        if self.reflected is not None:
            reflected = _as_waveform("reflected", self.reflected, probe.shape)
        n_pulses, n_cavities, _ = probe.shape
        rate = _positive_float("sample_rate_hz", self.sample_rate_hz)
        f0 = _positive_float("f0_hz", self.f0_hz)

        if self.pulse_id is None:
            pulse_id = np.arange(n_pulses, dtype=np.int64)
        else:
            pulse_id = np.asarray(self.pulse_id)
            if pulse_id.shape != (n_pulses,):
                raise PulseShapeError(f"pulse_id has shape {pulse_id.shape}, expected ({n_pulses},)")
            if pulse_id.size and pulse_id.dtype.kind not in "iu":
                if not np.all(np.isfinite(pulse_id)) or np.any(pulse_id != np.round(pulse_id)):
                    raise PulseValueError("pulse_id must be integers")
            pulse_id = pulse_id.astype(np.int64)
            steps = np.diff(pulse_id)
            if np.any(steps <= 0):
                bad = int(np.argmax(steps <= 0))
                raise PulseValueError(
                    "pulse_id must be strictly increasing, but pulse_id[%d] = %d is followed by %d"
                    % (bad, pulse_id[bad], pulse_id[bad + 1])
                )
        if self.timestamp is None:
            timestamp = pulse_id / DEFAULT_REPETITION_RATE_HZ
        else:
            timestamp = np.asarray(self.timestamp, dtype=np.float64)
            if timestamp.shape != (n_pulses,):
                raise PulseShapeError(f"timestamp has shape {timestamp.shape}, expected ({n_pulses},)")
        setpoint = None
        if self.setpoint is not None:
            setpoint = np.asarray(self.setpoint, dtype=np.float64)
            if setpoint.shape not in ((n_pulses,), (n_pulses, n_cavities)):
                raise PulseShapeError(
                    f"setpoint has shape {setpoint.shape}, expected ({n_pulses},) "
                    f"or ({n_pulses}, {n_cavities})"
                )
        beam = None
        if self.beam_current is not None:
            beam = np.asarray(self.beam_current)
            if beam.ndim == 1 and n_pulses == 1:
                beam = beam[None]
            if beam.shape != (n_pulses, probe.shape[2]):
                raise PulseShapeError(f"beam_current has shape {beam.shape}, expected ({n_pulses}, {probe.shape[2]}) "
                                      "(one current waveform per pulse)")
            if beam.dtype.kind not in "biuf":
                raise PulseValueError(f"beam_current must hold numbers (mA), got dtype {beam.dtype}")
            beam = np.ascontiguousarray(beam, dtype=np.float64)
            if not np.all(np.isfinite(beam)) or np.any(beam < 0):
                raise PulseValueError("beam_current must be finite and >= 0 mA")
        if self.cavities is None:
            cavities = tuple(f"C{i + 1}" for i in range(n_cavities))
        else:
            if isinstance(self.cavities, str):
                raise PulseValueError("cavities must be a sequence of names, got a single string")
            cavities = tuple(str(name) for name in self.cavities)
            if len(cavities) != n_cavities:
                raise PulseShapeError(
                    f"cavities has {len(cavities)} names, expected {n_cavities} (one per cavity)"
                )
            if len(set(cavities)) != n_cavities:
                raise PulseValueError(f"cavity names must be unique, got {list(cavities)}")
        for name, value in (
            ("probe", probe), ("forward", forward), ("reflected", reflected),
            ("pulse_id", pulse_id), ("timestamp", timestamp), ("setpoint", setpoint),
            ("cavities", cavities), ("sample_rate_hz", rate), ("f0_hz", f0), ("beam_current", beam),
        ):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_validated", True)

    # -- shape ---------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        """``(n_pulses, n_cavities, n_samples)``."""
        return self.probe.shape

    @property
    def n_pulses(self) -> int:
        return self.probe.shape[0]

    @property
    def n_cavities(self) -> int:
        return self.probe.shape[1]

    @property
    def n_samples(self) -> int:
        return self.probe.shape[2]

    @property
    def sample_time(self) -> float:
        """Sampling interval, s."""
        return 1.0 / self.sample_rate_hz

    @property
    def time(self) -> np.ndarray:
        """Sample times ``k / sample_rate_hz``, s, shape (n_samples,)."""
        return np.arange(self.n_samples) / self.sample_rate_hz

    def setpoint_per_cavity(self) -> np.ndarray | None:
        """Set point broadcast to (n_pulses, n_cavities), MV/m, or None."""
        if self.setpoint is None:
            return None
        if self.setpoint.ndim == 1:
            return np.repeat(self.setpoint[:, None], self.n_cavities, axis=1)
        return self.setpoint

    # -- selection -----------------------------------------------------------------------
    def select(self, pulses=slice(None), cavities=slice(None)) -> "PulseBatch":
        """A new batch with a subset of pulses (index, slice or mask) and cavities."""
        pulses = _as_index(pulses)
        cavities = _as_index(cavities)
        setpoint = self.setpoint
        if setpoint is not None:
            setpoint = setpoint[pulses] if setpoint.ndim == 1 else setpoint[pulses][:, cavities]
        return PulseBatch(
            forward=self.forward[pulses][:, cavities],
            probe=self.probe[pulses][:, cavities],
            reflected=None if self.reflected is None else self.reflected[pulses][:, cavities],
            sample_rate_hz=self.sample_rate_hz,
            pulse_id=self.pulse_id[pulses],
            timestamp=self.timestamp[pulses],
            setpoint=setpoint,
            cavities=np.asarray(self.cavities, dtype=object)[cavities].tolist(),
            f0_hz=self.f0_hz,
            station=self.station,
            beam_current=None if self.beam_current is None else self.beam_current[pulses],
        )

    @property
    def has_beam(self) -> bool:
        """Whether any pulse of the batch carries beam current."""
        return self.beam_current is not None and bool(np.any(self.beam_current > 0))

    def replace(self, **changes) -> "PulseBatch":
        """A new batch with some fields changed (validated again)."""
        fields = {name: getattr(self, name) for name in (
            "forward", "probe", "sample_rate_hz", "reflected", "pulse_id", "timestamp", "setpoint", "cavities",
            "f0_hz", "station", "beam_current")}
        fields.update(changes)
        return PulseBatch(**fields)

    def __len__(self) -> int:
        return self.n_pulses

    def __repr__(self) -> str:
        return (
            f"PulseBatch(n_pulses={self.n_pulses}, n_cavities={self.n_cavities}, "
            f"n_samples={self.n_samples}, sample_rate_hz={self.sample_rate_hz:g}, "
            f"pulse_id={_span(self.pulse_id)})"
        )


def _as_index(index):
    if isinstance(index, (int, np.integer)):
        return slice(int(index), int(index) + 1 if index != -1 else None)
    return index


def _span(ids: np.ndarray) -> str:
    if ids.size == 0:
        return "[]"
    return f"{ids[0]}..{ids[-1]}"


def _positive_float(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise PulseValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise PulseValueError(f"{name} must be positive and finite, got {value!r}")
    return value


def concatenate(batches) -> PulseBatch:
    """Join batches of the same station along the pulse axis."""
    batches = list(batches)
    if not batches:
        raise PulseValueError("concatenate needs at least one PulseBatch")
    first = batches[0]
    for other in batches[1:]:
        if other.cavities != first.cavities or other.sample_rate_hz != first.sample_rate_hz:
            raise PulseValueError("batches to concatenate must share cavities and sample_rate_hz")
    has_reflected = all(b.reflected is not None for b in batches)
    has_setpoint = all(b.setpoint is not None for b in batches)
    beam = None
    if any(b.beam_current is not None for b in batches):  # a batch without beam has zero current
        beam = np.concatenate([b.beam_current if b.beam_current is not None else np.zeros((b.n_pulses, b.n_samples))
                               for b in batches])
    setpoint = None
    if has_setpoint:
        setpoint = np.concatenate([b.setpoint_per_cavity() for b in batches])
    return PulseBatch(
        forward=np.concatenate([b.forward for b in batches]),
        probe=np.concatenate([b.probe for b in batches]),
        reflected=np.concatenate([b.reflected for b in batches]) if has_reflected else None,
        sample_rate_hz=first.sample_rate_hz,
        pulse_id=np.concatenate([b.pulse_id for b in batches]),
        timestamp=np.concatenate([b.timestamp for b in batches]),
        setpoint=setpoint,
        cavities=first.cavities,
        f0_hz=first.f0_hz,
        station=first.station,
        beam_current=beam,
    )
