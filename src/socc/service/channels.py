"""Which PV carries what: the contract's names by default, a facility's through ``[channels]``.

Names are templates with ``{P}`` (the station prefix) and ``{C}`` (a cavity name). A waveform is
a pair of PVs, in-phase and quadrature (``form = "iq"``, the contract) or amplitude and phase
(``form = "amplitude-phase"``, e.g. LCLS-II's ``ACCL:L1B:0210:CAV:AWF`` / ``...:PWF``), turned
into the complex MV/m waveform socc works on with ``amplitude_scale`` (MV/m per unit of the
waveform) and ``phase_units`` (``deg`` or ``rad``)::

    [channels]
    form = "amplitude-phase"
    probe = ["ACCL:{C}:CAV:AWF", "ACCL:{C}:CAV:PWF"]
    forward = ["ACCL:{C}:FWD:AWF", "ACCL:{C}:FWD:PWF"]
    reflected = ["ACCL:{C}:REV:AWF", "ACCL:{C}:REV:PWF"]   # [] when the station has none
    setpoint = "ACCL:{C}:ADES"
    phase_units = "deg"
    amplitude_scale = 0.963                                 # MV/m per unit (MV / 1.038 m)
    setpoint_scale = 0.963                                  # the same for a set point in MV

Set points are read as ``value * setpoint_scale`` MV/m and written as ``MV/m / setpoint_scale``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["ChannelMap", "WAVEFORMS"]

WAVEFORMS = ("probe", "forward", "reflected")


@dataclass(frozen=True)
class ChannelMap:
    """PV name templates and the conversion of their values to complex MV/m waveforms."""

    form: str = "iq"
    probe: tuple = ("{P}{C}:PROBE:I", "{P}{C}:PROBE:Q")
    forward: tuple = ("{P}{C}:FWD:I", "{P}{C}:FWD:Q")
    reflected: tuple = ("{P}{C}:REFL:I", "{P}{C}:REFL:Q")
    setpoint: str = "{P}{C}:SP"
    station_setpoint: str = "{P}SP"
    beam_current: str = "{P}BEAM:CURRENT"
    sample_rate: str = "{P}SAMPLE_RATE"
    rf_frequency: str = "{P}RF_FREQ"
    phase_units: str = "deg"
    amplitude_scale: float = 1.0
    setpoint_scale: float = 1.0

    def __post_init__(self):
        from .config import ConfigError

        if self.form not in ("iq", "amplitude-phase"):
            raise ConfigError(f"channels.form must be 'iq' or 'amplitude-phase', got {self.form!r}")
        if self.phase_units not in ("deg", "rad"):
            raise ConfigError(f"channels.phase_units must be 'deg' or 'rad', got {self.phase_units!r}")
        for name in ("amplitude_scale", "setpoint_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value > 0):
                raise ConfigError(f"channels.{name} must be a number > 0, got {value!r}")
        for name in WAVEFORMS:
            pair = tuple(getattr(self, name))
            if not (len(pair) == 2 or (name == "reflected" and len(pair) == 0)) or not all(
                    isinstance(p, str) and p for p in pair):
                raise ConfigError(f"channels.{name} must be a pair of PV names" + (" or []" if name == "reflected" else "")
                                  + f", got {list(pair)}")
            if any("{C}" not in p for p in pair):
                raise ConfigError(f"channels.{name} names must contain {{C}} (the cavity), got {list(pair)}")
            object.__setattr__(self, name, pair)
        for name in ("setpoint", "station_setpoint", "beam_current", "sample_rate", "rf_frequency"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"channels.{name} must be a PV name, got {getattr(self, name)!r}")

    @classmethod
    def from_table(cls, table: dict) -> "ChannelMap":
        from .config import ConfigError

        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise ConfigError(f"[channels] has no key(s) {unknown}; known: {sorted(known)}")
        values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in table.items()}
        return cls(**values)

    @property
    def waveforms(self) -> tuple:
        """The waveforms the station publishes: probe, forward (and reflected if mapped)."""
        return WAVEFORMS if self.reflected else WAVEFORMS[:2]

    def waveform_pvs(self, prefix: str, cavity: str) -> dict:
        """``{(waveform, part): PV name}`` of one cavity, part 0 (I or amplitude) and 1."""
        return {(w, part): template.format(P=prefix, C=cavity)
                for w in self.waveforms for part, template in enumerate(getattr(self, w))}

    def pv(self, name: str, prefix: str, cavity: str | None = None) -> str:
        """A scalar PV of the map (``setpoint``, ``beam_current``, ...) for ``prefix``/``cavity``."""
        return getattr(self, name).format(P=prefix, C=cavity or "")

    def combine(self, first, second) -> np.ndarray:
        """The complex waveform (MV/m) from the two parts of its PVs."""
        first = np.asarray(first, dtype=float)
        second = np.asarray(second, dtype=float)
        if self.form == "iq":
            value = np.empty(first.shape, np.complex128)
            value.real = first
            value.imag = second
        else:
            phase = np.deg2rad(second) if self.phase_units == "deg" else second
            value = first * np.exp(1j * phase)
        if self.amplitude_scale != 1.0:
            value *= self.amplitude_scale
        return value

    def combine_rows(self, firsts, seconds) -> np.ndarray:
        """:meth:`combine` of one waveform of every cavity, (n_cavities, n_samples): the parts
        copied straight into the complex array where the map is I/Q (no stacking)."""
        if self.form != "iq":
            return self.combine(np.stack(firsts), np.stack(seconds))
        n = np.shape(firsts[0])[-1]
        value = np.empty((len(firsts), n), np.complex128)
        pairs = value.view(np.float64).reshape(len(firsts), n, 2)
        for row, (first, second) in enumerate(zip(firsts, seconds)):
            pairs[row, :, 0] = first
            pairs[row, :, 1] = second
        if self.amplitude_scale != 1.0:
            value *= self.amplitude_scale
        return value

    def setpoint_in(self, value) -> float:
        """A set point read from the station, in MV/m."""
        return float(value) * self.setpoint_scale

    def setpoint_out(self, value) -> float:
        """A set point in MV/m, in the station's units."""
        return float(value) / self.setpoint_scale

    def split(self, waveform) -> tuple:
        """The two parts to publish for a complex MV/m waveform (the inverse of :meth:`combine`)."""
        waveform = np.asarray(waveform) / self.amplitude_scale
        if self.form == "iq":
            return np.ascontiguousarray(waveform.real), np.ascontiguousarray(waveform.imag)
        phase = np.angle(waveform)
        return np.abs(waveform), (np.rad2deg(phase) if self.phase_units == "deg" else phase)
