"""An RF station: one klystron, n cavities, vector-sum PI control, LFD and quenches.

The station is the simulator's "machine". It carries the state that survives from one
pulse to the next (mechanical modes, wall heat near each defect, slow detuning drift,
interlocked cavities) and produces, per pulse, the measured waveforms and the truth.
Randomness comes only from the ``numpy.random.Generator`` it is given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import PulseValueError
from ._kernels import mode_response, station_pulse
from .couplers import CouplerParameters, Couplers
from .faults import Fault
from .noise import TABLE, noise_indices
from .mechanics import free_evolution, mode_matrices
from .parameters import TESLA, CavityParameters, PulseTiming, QuenchParameters

__all__ = ["StationConfig", "Station", "PulseRecord", "label_from_q0", "LABELS"]

TWO_PI = 2.0 * np.pi

#: Truth labels of the pulse-archive contract.
LABELS = {0: "nominal", 1: "incipient", 2: "soft quench", 3: "hard quench", 4: "rf off / out", 5: "other fault"}


def label_from_q0(q0_min):
    """Contract labels 0-3 from the lowest Q0 of a pulse (thresholds 1e9, 1e8, 1e7)."""
    q0_min = np.asarray(q0_min, float)
    label = np.zeros(q0_min.shape, dtype=np.int8)
    label[q0_min < 1e9] = 1
    label[q0_min < 1e8] = 2
    label[q0_min < 1e7] = 3
    return label


@dataclass(frozen=True)
class StationConfig:
    """Parameters of one simulated RF station (every field documented in docs/model.md).

    Per-cavity arrays have shape (n_cavities,). Use :meth:`tesla` for an XFEL-like
    station with realistic cavity-to-cavity spreads drawn from a Generator.
    """

    quench_limit: np.ndarray
    intrinsic_q: np.ndarray
    external_q: np.ndarray
    tuner_offset_hz: np.ndarray
    lorentz_scale: np.ndarray
    cavity: CavityParameters = TESLA
    timing: PulseTiming = PulseTiming()
    quench: QuenchParameters = QuenchParameters()
    piezo_efficiency: float = 0.9
    microphonics_hz: float = 2.0
    drift_hz: float = 3.0
    drift_time: float = 60.0
    probe_noise: float = 3e-4
    forward_noise: float = 1e-3
    reflected_noise: float = 1e-3
    proportional_gain: float = 10.0
    integral_gain: float = 2e4
    loop_delay: float = 1e-6
    klystron_headroom: float = 1.25
    klystron_smoothness: float = 3.0
    interlock_pulses: int = 30
    takeout_detuning_hz: float = 50e3
    names: tuple[str, ...] = ()
    couplers: CouplerParameters = CouplerParameters()
    beam_start: float = 30e-6
    beam_length: float = 600e-6
    beam_phase_deg: float = 0.0
    beam_compensation: float = 0.95
    power_ratio: np.ndarray | None = None

    def __post_init__(self):
        n = np.asarray(self.quench_limit).size
        if not 1 <= n <= 64:
            raise PulseValueError(f"a station has 1 to 64 cavities, got {n}")
        for name in ("quench_limit", "intrinsic_q", "external_q", "tuner_offset_hz", "lorentz_scale"):
            value = np.atleast_1d(np.asarray(getattr(self, name), float))
            if value.shape != (n,):
                raise PulseValueError(f"StationConfig.{name} has shape {value.shape}, expected ({n},)")
            if not np.all(np.isfinite(value)):
                raise PulseValueError(f"StationConfig.{name} must be finite")
            object.__setattr__(self, name, value)
        for name in ("quench_limit", "intrinsic_q", "external_q"):
            if np.any(getattr(self, name) <= 0):
                raise PulseValueError(f"StationConfig.{name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.piezo_efficiency <= 1:
            raise PulseValueError(f"piezo_efficiency must be in [0, 1], got {self.piezo_efficiency}")
        for name in ("microphonics_hz", "drift_hz", "probe_noise", "forward_noise", "reflected_noise",
                     "proportional_gain", "integral_gain", "loop_delay"):
            if getattr(self, name) < 0:
                raise PulseValueError(f"StationConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.klystron_headroom <= 1:
            raise PulseValueError(f"klystron_headroom must be > 1, got {self.klystron_headroom}")
        if self.beam_start < 0 or self.beam_length < 0 or not 0 <= self.beam_compensation <= 1.5:
            raise PulseValueError(f"beam_start ({self.beam_start}) and beam_length ({self.beam_length}) must be >= 0 "
                                  f"and beam_compensation ({self.beam_compensation}) in [0, 1.5]")
        if not np.isfinite(self.beam_phase_deg):
            raise PulseValueError(f"beam_phase_deg must be finite, got {self.beam_phase_deg!r}")
        if self.power_ratio is not None:
            ratio = np.atleast_1d(np.asarray(self.power_ratio, float))
            if ratio.shape != (n,) or not np.all(np.isfinite(ratio)) or np.any(ratio <= 0):
                raise PulseValueError(f"StationConfig.power_ratio needs {n} positive finite values, got {self.power_ratio!r}")
            object.__setattr__(self, "power_ratio", ratio / ratio.mean())
        names = tuple(self.names) or tuple(f"C{i % 8 + 1}.M{i // 8 + 1}" for i in range(n))
        if len(names) != n or len(set(names)) != n:
            raise PulseValueError(f"StationConfig.names needs {n} unique names, got {names}")
        object.__setattr__(self, "names", names)

    @property
    def n_cavities(self) -> int:
        return self.quench_limit.size

    @property
    def vector_sum(self) -> bool:
        """True for a station whose one input is the vector-sum set point (a fixed waveguide
        distribution, ``power_ratio``); False for one RF source per cavity."""
        return self.power_ratio is not None

    @property
    def station_type(self) -> str:
        return "vector-sum" if self.vector_sum else "per-cavity"

    @classmethod
    def tesla(cls, n_cavities: int = 8, rng: np.random.Generator | None = None, *,
              quench_limit=None, limit_range=(22.0, 32.0), tuner_offset_hz: float = 10.0,
              station_type: str = "per-cavity", distribution_error: float = 0.05, **changes):
        """An XFEL-like station with cavity-to-cavity spreads drawn from ``rng``.

        Quench limits uniform in ``limit_range`` MV/m (XFEL vertical tests: 20-40 MV/m),
        Q0 log-uniform in 1e10-2.5e10, Qext 4.6e6 +/- 3 %, static tuner offsets uniform
        within +/- ``tuner_offset_hz``, Lorentz-force constants +/- 15 %.

        ``station_type="vector-sum"`` gives the European XFEL arrangement: one klystron, a fixed
        waveguide distribution whose power ratios were set at installation so that each
        cavity's field follows its tested limit, known to +/- ``distribution_error`` (field
        ratios ``limit * (1 + u)``, ``u`` uniform within that error; power goes with the field
        squared). Other ratios: pass ``power_ratio``.
        """
        if station_type not in ("per-cavity", "vector-sum"):
            raise PulseValueError(f"station_type must be 'per-cavity' or 'vector-sum', got {station_type!r}")
        if not isinstance(n_cavities, (int, np.integer)) or not 1 <= n_cavities <= 64:
            raise PulseValueError(f"n_cavities must be an integer from 1 to 64, got {n_cavities!r}")
        rng = np.random.default_rng(0) if rng is None else rng
        if quench_limit is None:
            quench_limit = rng.uniform(*limit_range, n_cavities)
        cavity = changes.get("cavity", TESLA)
        drawn = dict(
            quench_limit=np.broadcast_to(np.asarray(quench_limit, float), (n_cavities,)).copy(),
            intrinsic_q=10 ** rng.uniform(10.0, np.log10(2.5e10), n_cavities),
            external_q=cavity.external_q * (1.0 + 0.03 * rng.uniform(-1, 1, n_cavities)),
            tuner_offset_hz=rng.uniform(-tuner_offset_hz, tuner_offset_hz, n_cavities),
            lorentz_scale=1.0 + 0.15 * rng.uniform(-1, 1, n_cavities),
        )
        if station_type == "vector-sum" and changes.get("power_ratio") is None:
            field = drawn["quench_limit"] * (1.0 + distribution_error * rng.uniform(-1, 1, n_cavities))
            changes["power_ratio"] = (field / field.mean()) ** 2
        return cls(**drawn, **changes)


@dataclass
class PulseRecord:
    """Waveforms and truth of one simulated pulse (arrays over cavities)."""

    probe: np.ndarray
    forward: np.ndarray
    reflected: np.ndarray
    setpoint: np.ndarray
    label: np.ndarray
    q0_min: np.ndarray
    half_bandwidth_hz: np.ndarray
    detuning_hz: np.ndarray
    fault: np.ndarray
    in_service: np.ndarray
    pulse_index: int = 0
    timestamp: float = 0.0
    beam_current: np.ndarray | None = None   # (n_samples,) mA, None without beam
    external_q: np.ndarray | None = None     # (n_cavities,) during the pulse
    station_setpoint: float | None = None    # vector-sum set point, MV/m (vector-sum stations)


@dataclass
class _State:
    mode_state: np.ndarray
    wall_heat: np.ndarray
    drift: np.ndarray
    interlock: np.ndarray
    pulse_index: int = 0
    extra: dict = field(default_factory=dict)


class Station:
    """Simulated RF station, stepped pulse by pulse.

    Parameters
    ----------
    config : StationConfig
    rng : numpy.random.Generator
        Source of every random number (noise, microphonics, drift).
    start_time : float
        Timestamp of the first pulse, s since the Unix epoch.

    Examples
    --------
    >>> import numpy as np
    >>> from socc.cavity import Station, StationConfig
    >>> rng = np.random.default_rng(1)
    >>> station = Station(StationConfig.tesla(4, rng), rng)
    >>> record = station.step(np.full(4, 20.0))
    >>> record.probe.shape
    (4, 1820)
    """

    def __init__(self, config: StationConfig, rng: np.random.Generator, start_time: float = 1.7e9):
        if not isinstance(rng, np.random.Generator):
            raise PulseValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.config = config
        self.rng = rng
        self.start_time = float(start_time)
        timing, cavity, n = config.timing, config.cavity, config.n_cavities
        self._dt = timing.sample_time
        self._w0 = cavity.angular_frequency
        self.couplers = Couplers(config.external_q, config.couplers)
        self._set_coupling()
        modes = cavity.mechanical_modes
        self._phi, self._gam = mode_matrices(modes, self._dt, config.lorentz_scale)
        self._gap_phi = free_evolution(modes, timing.gap)
        self._delay = int(round(config.loop_delay * timing.sample_rate_hz))
        design = 1.05 * float(np.max(config.quench_limit))
        fill_factor = 1.0 / (1.0 - np.exp(-float(np.mean(self._rate)) * timing.fill_time))
        self._saturation = config.klystron_headroom * design / 2.0 * fill_factor
        self.state = _State(
            mode_state=np.zeros((n, len(modes), 2)),
            wall_heat=np.zeros(n),
            drift=np.zeros(n),
            interlock=np.zeros(n, dtype=np.int64),
        )

    @property
    def beam_constant(self) -> float:
        """``k_b = w0 (R/Q) / (2 L)``: the beam's term of the cavity equation per unit current,
        (MV/m)/s per mA (linac R/Q; 4,076 for TESLA cavities)."""
        cavity = self.config.cavity
        return self._w0 * cavity.r_over_q / (2.0 * cavity.active_length) * 1e-9

    def beam_waveform(self, current_ma) -> np.ndarray:
        """The beam current through the station, mA on the waveform's samples: ``current_ma``
        (a number) during the bunch train, ``beam_length`` long from ``beam_start`` into the
        flattop (clipped to it), zero elsewhere; an array is taken as it is."""
        timing, n = self.config.timing, self.config.timing.n_samples
        if np.ndim(current_ma):
            wave = np.asarray(current_ma, float).reshape(-1)
            if wave.shape != (n,):
                raise PulseValueError(f"a beam current waveform needs {n} samples, got {wave.shape}")
        else:
            wave = np.zeros(n)
            first = timing.fill_end + int(round(self.config.beam_start * timing.sample_rate_hz))
            last = min(first + int(round(self.config.beam_length * timing.sample_rate_hz)), timing.flattop_end)
            wave[first:last] = float(current_ma)
        if not np.all(np.isfinite(wave)) or np.any(wave < 0):
            raise PulseValueError("the beam current must be finite and >= 0 mA")
        return wave

    def _set_coupling(self):
        """Coupling rates of the couplers' present Qext (they move and drift), and the nominal
        envelope that goes with them (recomputed only when Qext changed)."""
        external_q = self.couplers.external_q
        if getattr(self, "_coupled_q", None) is not None and np.array_equal(external_q, self._coupled_q):
            return
        self._coupled_q = external_q.copy()
        self._ext = self._w0 / (2.0 * external_q)
        self._rate = self._ext + self._w0 / (2.0 * self.config.intrinsic_q)
        self._unit_envelope = self._envelope(np.ones(self.config.n_cavities))

    def field_share(self, in_service=None) -> np.ndarray:
        """Vector-sum stations: each cavity's flattop field per unit vector-sum set point, on
        resonance and in steady state, for the cavities ``in_service`` (default: those not
        interlocked; the others get 0).

        The forward wave of cavity ``c`` (field units, ``V = 2 V_for`` on resonance for
        ``Q0 >> Qext``) goes with ``sqrt(P_c Qext_c)``: ``gain_c = sqrt(p_c Qext_c / Qext_design) /
        (1 + Qext_c/Q0_c)``. The vector sum is the mean of the cavities in it, so
        ``share_c = gain_c / mean(gain of those in service)``: taking a cavity out raises the others.
        """
        if not self.config.vector_sum:
            raise PulseValueError("field_share is for vector-sum stations (StationConfig.power_ratio)")
        active = (self.state.interlock == 0) if in_service is None else np.asarray(in_service, bool)
        gain = np.sqrt(self.config.power_ratio * self.couplers.external_q / self.config.cavity.external_q)
        gain = gain * self._ext / self._rate
        if not active.any():
            return np.zeros_like(gain)
        return np.where(active, gain / gain[active].mean(), 0.0)

    # -- tables ---------------------------------------------------------------------------
    def _envelope(self, amplitude):
        """Nominal field envelope (n_cav, n_samples) of cavities filled to ``amplitude``."""
        timing = self.config.timing
        t = np.arange(timing.n_samples) * self._dt
        t_fill = t - timing.rf_start * self._dt
        rate = self._rate[:, None]
        shape = np.zeros((self._rate.size, timing.n_samples))
        fill = (t_fill >= 0) & (np.arange(timing.n_samples) < timing.fill_end)
        norm = 1.0 - np.exp(-rate * timing.fill_time)
        shape[:, fill] = (1.0 - np.exp(-rate * t_fill[fill])) / norm
        flat = (np.arange(timing.n_samples) >= timing.fill_end) & (np.arange(timing.n_samples) < timing.flattop_end)
        shape[:, flat] = 1.0
        after = np.arange(timing.n_samples) >= timing.flattop_end
        shape[:, after] = np.exp(-rate * (t[after] - timing.flattop_end * self._dt))
        return amplitude[:, None] * shape

    def _predistort(self, y):
        s, p = self._saturation, self.config.klystron_smoothness
        r = np.minimum(np.abs(y) / s, 0.999)
        return y / (1.0 - r ** (2 * p)) ** (0.5 / p)

    # -- one pulse ------------------------------------------------------------------------
    def step(self, setpoint, faults: list[Fault] | tuple = (), rf_on: bool = True, beam=0.0, *,
             time_scale: float = 1.0, microphonics_hz=None, detuning_hz=None) -> PulseRecord:
        """Simulate the next pulse.

        Parameters
        ----------
        setpoint : array_like, shape (n_cavities,), or float
            Flattop gradient requested for each cavity, MV/m (set through the waveguide
            distribution; the vector sum follows their mean). On a vector-sum station
            (``config.vector_sum``) the one vector-sum set point, MV/m: the distribution is
            fixed, each cavity gets its :meth:`field_share` of it.
        faults : sequence of Fault
            Faults injected into this pulse.
        rf_on : bool
            False for a pulse without RF (label 4 for every cavity).
        beam : float or array_like
            Beam current through the station, mA: a number for a bunch train of that current
            during the flattop (:meth:`beam_waveform`), or a waveform of ``n_samples``. The
            feed-forward compensates ``beam_compensation`` of its expected loading, the
            vector-sum loop the rest.
        time_scale : float
            Seconds of machine time per pulse period for the couplers (1 normally; a
            compressed day runs their motors and heating faster). The detuning drift and the
            wall's cooling keep real time (a scenario's ``detuning`` gives the day's slow drift).
        microphonics_hz, detuning_hz : array_like, optional
            Extra microphonics (rms, Hz) and a slow detuning offset (Hz) per cavity for this
            pulse (a scenario's bursts and temperature drifts).
        """
        config, timing, state = self.config, self.config.timing, self.state
        n, n_s = config.n_cavities, timing.n_samples
        station_setpoint = None
        if config.vector_sum:
            value = np.asarray(setpoint, float).reshape(-1)
            if value.shape != (1,):
                raise PulseValueError(f"a vector-sum station takes one set point (the vector sum's), got shape "
                                      f"{np.shape(setpoint)}")
            if not np.isfinite(value[0]) or value[0] < 0:
                raise PulseValueError(f"the vector-sum set point must be finite and >= 0 MV/m, got {value[0]}")
            station_setpoint = float(value[0])
        setpoint = np.asarray(setpoint, float).reshape(-1)
        if station_setpoint is None and setpoint.shape != (n,):
            raise PulseValueError(f"setpoint has shape {setpoint.shape}, expected ({n},)")
        if not np.all(np.isfinite(setpoint)) or np.any(setpoint < 0):
            raise PulseValueError(f"setpoint must be finite and >= 0 MV/m, got {setpoint}")
        rng = self.rng
        if not (np.isfinite(time_scale) and time_scale > 0):
            raise PulseValueError(f"time_scale must be > 0, got {time_scale!r}")
        self.couplers.advance(time_scale / timing.repetition_rate_hz)
        self._set_coupling()
        beam_current = self.beam_waveform(beam)
        in_service = state.interlock == 0
        if station_setpoint is not None:
            setpoint = station_setpoint * self.field_share(in_service)
        active = in_service & (setpoint > 0)
        mean_target = float(np.mean(setpoint[active])) if np.any(active) else 0.0
        rf_on = bool(rf_on) and mean_target > 0

        # waveguide distribution and vector sum
        # the distribution is calibrated so that each cavity reaches its own set point
        # on resonance (it accounts for each cavity's Qext and Q0)
        coupling = self._rate / self._ext
        distribution = (setpoint * coupling / max(mean_target, 1e-12)).astype(np.complex128)
        weight = active.astype(np.complex128)
        flat_drive = mean_target / 2.0 if rf_on else 0.0
        fill_factor = 1.0 / (1.0 - np.exp(-float(np.mean(self._rate)) * timing.fill_time))
        samples = np.arange(n_s)
        fill = (samples >= timing.rf_start) & (samples < timing.fill_end)
        flat = (samples >= timing.fill_end) & (samples < timing.flattop_end)
        feedforward = np.zeros(n_s, np.complex128)
        feedforward[fill] = flat_drive * fill_factor
        feedforward[flat] = flat_drive
        beam_drive = (self.beam_constant * beam_current * np.exp(1j * np.deg2rad(config.beam_phase_deg))
                      if rf_on else np.zeros(n_s, np.complex128))
        if rf_on and np.any(beam_current > 0):
            # beam-loading compensation: the feed-forward adds what restores the vector sum
            gain = float(np.sum(2.0 * self._ext[active] * np.abs(distribution[active]))) / max(int(active.sum()), 1)
            feedforward = feedforward + config.beam_compensation * beam_drive / max(gain, 1e-12)
        feedforward = self._predistort(feedforward)
        reference = (mean_target * self._unit_envelope[0]).astype(np.complex128) if rf_on else np.zeros(n_s, np.complex128)
        gate = (fill | flat).astype(float) if rf_on else np.zeros(n_s)
        rf_gate = gate.copy()

        # detuning: tuner offset, piezo compensation of the expected LFD, microphonics, drift.
        # The piezo feed-forward is adaptive (as at XFEL): it knows the Lorentz-force response
        # to the nominal envelope, including the ringing left from the previous pulses, and
        # cancels the fraction piezo_efficiency of it; the tuner centres the flattop.
        drift_keep = np.exp(-1.0 / (timing.repetition_rate_hz * config.drift_time))
        state.drift = drift_keep * state.drift + np.sqrt(1 - drift_keep**2) * config.drift_hz * rng.standard_normal(n)
        micro = config.microphonics_hz if microphonics_hz is None else np.hypot(config.microphonics_hz,
                                                                                 np.asarray(microphonics_hz, float))
        offset_hz = config.tuner_offset_hz + state.drift + micro * rng.standard_normal(n)
        if detuning_hz is not None:
            offset_hz = offset_hz + np.asarray(detuning_hz, float)
        expected = mode_response((setpoint[:, None] * self._unit_envelope) ** 2, self._phi, self._gam, state.mode_state)
        flat_mean = expected[:, flat].mean(axis=1) if flat.any() else np.zeros(n)
        eta = config.piezo_efficiency
        detune = TWO_PI * offset_hz[:, None] - eta * expected - (1.0 - eta) * flat_mean[:, None]
        detune = detune + np.where(in_service, 0.0, TWO_PI * config.takeout_detuning_hz)[:, None]

        # measurement noise, relative to each cavity's full scale (its quench limit)
        full_scale = config.quench_limit
        noise = noise_indices(rng, (3, n_s, n, 2))
        noise_scale = np.sqrt(0.5) * np.stack([
            config.probe_noise * full_scale,
            config.forward_noise * full_scale / 2,
            config.reflected_noise * full_scale / 2,
        ])
        probe_glitch = np.zeros((n, n_s), np.complex128)
        calibration = np.ones(n, np.complex128)

        fault_names = np.full(n, "", dtype=object)
        for fault in faults:
            k0 = min(timing.rf_start + int(round(fault.start / self._dt)), n_s)
            if fault.kind == "klystron-dropout":
                rf_gate[k0:] = 0.0
                fault_names[:] = fault.kind
                continue
            c = fault.cavity
            if not 0 <= c < n:
                raise PulseValueError(f"fault {fault.kind!r} names cavity {c}, station has {n}")
            fault_names[c] = fault.kind
            if fault.kind == "detuning-jump":
                detune[c, k0:] += TWO_PI * fault.magnitude
            elif fault.kind == "probe-glitch":
                k1 = min(k0 + max(1, int(round(fault.duration / self._dt))), n_s)
                probe_glitch[c, k0:k1] += fault.magnitude * full_scale[c]
            elif fault.kind == "forward-calibration":
                calibration[c] = (1.0 + fault.magnitude) * np.exp(1j * fault.magnitude)

        quench = config.quench
        probe, forward, reflected, q0_min, rate_mean, detune_mean, _ = station_pulse(
            self._dt, feedforward, reference, gate, rf_gate,
            config.proportional_gain, config.integral_gain, self._delay,
            self._saturation, config.klystron_smoothness,
            distribution, weight, self._w0, self._ext, 1.0 / config.intrinsic_q,
            np.ascontiguousarray(detune), self._phi, self._gam, state.mode_state,
            config.quench_limit, quench.growth_rate, quench.seed_area, 1.0 / quench.normal_q,
            quench.latch_area, quench.sustain_fraction, quench.collapse_time, quench.heating,
            quench.cooling_time, quench.max_wall_heat, state.wall_heat,
            noise, TABLE, noise_scale, probe_glitch, calibration, timing.rf_start, timing.flattop_end,
            np.ascontiguousarray(beam_drive, dtype=np.complex128),
        )

        label = label_from_q0(q0_min)
        faulted = (fault_names != "") & (label == 0)
        label[faulted] = 5
        out = ~in_service | (not rf_on)
        label[out] = 4
        fault_names[label != 5] = ""

        # between pulses: interlock, free mechanical ringing, cryogenic cooling
        state.interlock = np.where(state.interlock > 0, state.interlock - 1, 0)
        state.interlock[(label == 3) & in_service] = config.interlock_pulses
        state.mode_state = np.einsum("mij,cmj->cmi", self._gap_phi, state.mode_state)
        state.wall_heat *= np.exp(-timing.gap / quench.cooling_time)
        index = state.pulse_index
        state.pulse_index += 1
        return PulseRecord(
            probe=probe, forward=forward, reflected=reflected,
            setpoint=np.where(in_service, setpoint, 0.0),
            label=label, q0_min=q0_min,
            half_bandwidth_hz=rate_mean / TWO_PI, detuning_hz=detune_mean / TWO_PI,
            fault=fault_names, in_service=in_service,
            pulse_index=index, timestamp=self.start_time + index / timing.repetition_rate_hz,
            beam_current=beam_current if np.any(beam_current > 0) else None,
            external_q=self.couplers.external_q.copy(), station_setpoint=station_setpoint,
        )
