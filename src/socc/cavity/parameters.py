"""Cavity, pulse and station parameters with their sources.

All angular frequencies are rad/s, all times s, fields MV/m. The TESLA preset follows
the TESLA Technical Design Report (2001), the European XFEL TDR (2006) and
Schilcher, "Vector sum control of pulsed accelerating fields in Lorentz force detuned
superconducting cavities", PhD thesis, Hamburg 1998 (Lorentz-force constants and
mechanical modes).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import PulseValueError

__all__ = [
    "CavityParameters",
    "MechanicalMode",
    "PulseTiming",
    "QuenchParameters",
    "TESLA",
    "TESLA_MODES",
]


@dataclass(frozen=True)
class MechanicalMode:
    """One mechanical eigenmode of the cavity driven by the Lorentz force.

    Parameters
    ----------
    frequency_hz : float
        Mode frequency, Hz (TESLA cavities: 200-600 Hz, Schilcher 1998, ch. 4).
    quality_factor : float
        Mechanical quality factor (50-150 measured for TESLA cavities).
    lorentz_constant_hz : float
        Static detuning of this mode per field squared, Hz/(MV/m)^2. The sum over the
        modes is the cavity's static Lorentz-force constant K (about -1 Hz/(MV/m)^2).
    """

    frequency_hz: float
    quality_factor: float
    lorentz_constant_hz: float


#: Three dominant TESLA modes; their constants add up to K = -1 Hz/(MV/m)^2.
TESLA_MODES = (
    MechanicalMode(235.0, 80.0, -0.45),
    MechanicalMode(315.0, 100.0, -0.35),
    MechanicalMode(470.0, 120.0, -0.20),
)


@dataclass(frozen=True)
class CavityParameters:
    """RF and mechanical parameters of one cavity type.

    Parameters
    ----------
    f0_hz : float
        Resonance (RF) frequency, Hz. TESLA: 1.3e9.
    r_over_q : float
        Shunt impedance over quality factor, ohm, linac convention (R = V^2/P). TESLA: 1036.
    external_q : float
        External quality factor of the input coupler. XFEL: 4.6e6 (half bandwidth 141 Hz).
    intrinsic_q : float
        Intrinsic (unloaded) quality factor Q0 at 2 K. TESLA: 1e10 .. 2.5e10.
    active_length : float
        Active length, m (9 cells of lambda/2: 1.038 m); relates MV/m to MV.
    mechanical_modes : tuple of MechanicalMode
        Lorentz-force modes.
    """

    f0_hz: float = 1.3e9
    r_over_q: float = 1036.0
    external_q: float = 4.6e6
    intrinsic_q: float = 1.5e10
    active_length: float = 1.038
    mechanical_modes: tuple[MechanicalMode, ...] = TESLA_MODES

    def __post_init__(self):
        for name in ("f0_hz", "r_over_q", "external_q", "intrinsic_q", "active_length"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise PulseValueError(f"CavityParameters.{name} must be positive, got {value!r}")

    @property
    def angular_frequency(self) -> float:
        """``w0 = 2 pi f0``, rad/s."""
        return 2.0 * np.pi * self.f0_hz

    @property
    def external_half_bandwidth(self) -> float:
        """``w12ext = w0 / (2 Qext)``, rad/s (887.9 rad/s = 141.3 Hz for TESLA at XFEL)."""
        return self.angular_frequency / (2.0 * self.external_q)

    @property
    def loaded_q(self) -> float:
        """``QL`` from eq. (1): ``1/QL = 1/Qext + 1/Q0``."""
        return 1.0 / (1.0 / self.external_q + 1.0 / self.intrinsic_q)

    @property
    def half_bandwidth(self) -> float:
        """``w12 = w0 / (2 QL)``, rad/s."""
        return self.angular_frequency / (2.0 * self.loaded_q)

    @property
    def lorentz_constant_hz(self) -> float:
        """Static Lorentz-force constant K, Hz/(MV/m)^2 (sum over the modes)."""
        return float(sum(mode.lorentz_constant_hz for mode in self.mechanical_modes))

    def with_(self, **changes) -> "CavityParameters":
        """A copy with some parameters changed."""
        return replace(self, **changes)


TESLA = CavityParameters()


@dataclass(frozen=True)
class PulseTiming:
    """Timing of one RF pulse.

    Parameters
    ----------
    sample_rate_hz : float
        Waveform sample rate, Hz. 1e6 for DAQ data (default), 9.03e6 (= 1.3 GHz / 144)
        for the XFEL controller rate.
    pretrigger : float
        Time recorded before the RF pulse starts, s.
    fill_time : float
        Filling time, s (XFEL: 750 us).
    flattop_time : float
        Flattop duration, s (XFEL: 650 us).
    decay_time : float
        Time recorded after the RF is switched off, s (long enough to fit the decay).
    repetition_rate_hz : float
        Pulse repetition rate, Hz (XFEL: 10).
    """

    sample_rate_hz: float = 1e6
    pretrigger: float = 20e-6
    fill_time: float = 750e-6
    flattop_time: float = 650e-6
    decay_time: float = 400e-6
    repetition_rate_hz: float = 10.0

    def __post_init__(self):
        for name in ("sample_rate_hz", "fill_time", "flattop_time", "decay_time", "repetition_rate_hz"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise PulseValueError(f"PulseTiming.{name} must be positive, got {value!r}")
        if self.pretrigger < 0:
            raise PulseValueError(f"PulseTiming.pretrigger must be >= 0, got {self.pretrigger!r}")
        period = self.pretrigger + self.fill_time + self.flattop_time + self.decay_time
        if period >= 1.0 / self.repetition_rate_hz:
            raise PulseValueError(
                f"the recorded window ({period:g} s) must be shorter than the pulse period "
                f"({1 / self.repetition_rate_hz:g} s)"
            )

    @property
    def sample_time(self) -> float:
        return 1.0 / self.sample_rate_hz

    @property
    def rf_start(self) -> int:
        """Index of the first sample with RF drive."""
        return int(round(self.pretrigger * self.sample_rate_hz))

    @property
    def fill_end(self) -> int:
        """Index of the first flattop sample."""
        return int(round((self.pretrigger + self.fill_time) * self.sample_rate_hz))

    @property
    def flattop_end(self) -> int:
        """Index of the first decay sample (RF off)."""
        return int(round((self.pretrigger + self.fill_time + self.flattop_time) * self.sample_rate_hz))

    @property
    def n_samples(self) -> int:
        total = self.pretrigger + self.fill_time + self.flattop_time + self.decay_time
        return int(round(total * self.sample_rate_hz))

    @property
    def gap(self) -> float:
        """Time from the end of one recorded window to the start of the next, s."""
        return 1.0 / self.repetition_rate_hz - self.n_samples * self.sample_time


@dataclass(frozen=True)
class QuenchParameters:
    """Phenomenological quench model (see docs/model.md, "Quench").

    A normal-conducting zone of relative area ``A`` (fraction of the RF surface) lowers
    the intrinsic quality factor, ``1/Q0 = 1/Q0_nominal + A / normal_q``. The zone grows
    while the field ``E`` is above the local threshold and collapses otherwise::

        dA/dt = growth_rate * (e^2 - theta(A)^2) * (A + seed)   if e > theta(A)
        dA/dt = -A / collapse_time                              (at most) otherwise
        e = E / (E_q sqrt(1 - w)),  theta(A) = theta_s + (1 - theta_s) / (1 + A / latch_area)

    ``w`` is the heat left in the wall around the defect, in units that lower the local
    threshold; it is fed by the zone's dissipation ``dw/dt = heating * A * (E/E_q)^2`` and
    removed by the helium bath with ``cooling_time`` between and during pulses. Because
    ``w`` survives from one pulse to the next, a cavity held slightly above its limit
    quenches a little more on each pulse (incipient, soft, hard), as observed (paper Fig. 3);
    a cavity far above it quenches within one pulse. Thermal numbers after Padamsee,
    Knobloch, Hays, "RF superconductivity for accelerators" (2008), ch. 10: Nb normal-state
    Q of the order 1e4, thermal-diffusion times of 0.1-1 ms, helium-bath recovery ~1 s.

    Parameters
    ----------
    growth_rate : float
        Zone growth rate per unit of ``e^2 - 1``, 1/s.
    seed_area : float
        Relative area of the defect itself (start of the zone).
    normal_q : float
        Quality factor of a cavity entirely normal-conducting (A = 1).
    latch_area : float
        Zone size above which it sustains itself at a lower field (quench hysteresis).
    sustain_fraction : float
        ``theta_s``: field threshold of a large zone relative to the limit.
    collapse_time : float
        Shortest decay time of a zone below threshold, s (thermal diffusion).
    heating : float
        Wall heating per zone area at the limit field, 1/s.
    cooling_time : float
        Recovery time constant of the wall heat through the helium bath, s.
    max_wall_heat : float
        Upper bound of ``w`` (the threshold is never lowered below ``sqrt(1 - max)``).
    """

    growth_rate: float = 3.5e5
    seed_area: float = 1e-7
    normal_q: float = 1e4
    latch_area: float = 1e-3
    sustain_fraction: float = 0.8
    collapse_time: float = 200e-6
    heating: float = 8e4
    cooling_time: float = 0.5
    max_wall_heat: float = 0.5

    def __post_init__(self):
        for name in ("growth_rate", "seed_area", "normal_q", "latch_area", "collapse_time",
                     "heating", "cooling_time"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise PulseValueError(f"QuenchParameters.{name} must be positive, got {value!r}")
        if not 0 < self.sustain_fraction <= 1:
            raise PulseValueError(
                f"QuenchParameters.sustain_fraction must be in (0, 1], got {self.sustain_fraction!r}"
            )
        if not 0 <= self.max_wall_heat < 1:
            raise PulseValueError(
                f"QuenchParameters.max_wall_heat must be in [0, 1), got {self.max_wall_heat!r}"
            )
