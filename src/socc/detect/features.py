"""Per-pulse features that the detectors compare with their nominal reference.

One call computes, for every (pulse, cavity), what each detection method needs:

* ``physics`` (default): the intra-pulse half bandwidth ``w12(t)`` of the inverse cavity
  equation (with the pulse's own drive gain, so a forward-calibration change does not move
  it), cleaned of outlier samples (a probe glitch), and its ``|V|^2``-weighted means over the
  RF pulse, over its last quarter (where a quench grows) and over the first 150 us of the
  decay (where a normal-conducting zone lingers), plus the decay fit of the loaded Q and the
  intrinsic half bandwidth ``w12 - |g|/2 = w0/(2 Q0)`` (blind to the coupling); given the
  reference's drive gain (``drive_gain``, as a detector with ``late_at_reference_gain`` passes
  it), also the last quarter of the RF pulse read at that gain, which no change within the
  pulse can leak into. None of
  them depends on the detuning; the physics detector therefore sees at least what the loaded-Q
  detector sees, and the in-pulse growth before it.
* ``subspace`` / ``greybox``: the eigenvalue ``lambda_1`` of the identified model (eq. 6).
* ``loaded-q``: the loaded quality factor from the decay of the pulse (the current XFEL method).

Fault evidence (used to name non-quench faults) comes with them: the RF stop sample, the
drive gain, the detuning step within the pulse and the largest equation-error outlier.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._threads import runs
from ..pulses import PulseBatch
from ..sysid import identify
from ..sysid.pulse_status import scan_pulses
from ._rows import decay_loaded_q_rows, spike_rows, summaries

__all__ = ["PulseFeatures", "pulse_features", "decay_loaded_q", "FEATURE_METHODS"]

FEATURE_METHODS = ("physics", "subspace", "greybox", "loaded-q", "integral")

#: evaluate the intra-pulse traces on every 4th sample (a window is 32 samples at 1 MHz)
TRACE_STRIDE = 4


@dataclass(frozen=True)
class PulseFeatures:
    """Arrays shaped (n_pulses, n_cavities); rad/s unless stated."""

    method: str
    status: np.ndarray
    eigenvalue: np.ndarray          # lambda_1 (complex): -w12 + j dw (physics) or identified
    half_bandwidth: np.ndarray
    half_bandwidth_late: np.ndarray
    half_bandwidth_decay: np.ndarray
    detuning: np.ndarray
    drive_gain: np.ndarray          # complex
    loaded_q: np.ndarray
    rf_stop: np.ndarray             # sample index where the drive stops
    detuning_step: np.ndarray       # largest change of dw(t) between the two halves of the flattop
    glitch: np.ndarray              # largest probe second difference / robust noise
    f0_hz: float = 1.3e9
    half_bandwidth_integral: np.ndarray | None = None   # ``integral``: the energy balance in integral form
    #: ``physics`` with a reference drive gain ``g0``: the last quarter of the RF pulse read at it,
    #: and its slope ``S`` (complex): read at a gain ``g`` it is ``value + Re((g - g0) S)``
    half_bandwidth_reference: np.ndarray | None = None
    half_bandwidth_reference_slope: np.ndarray | None = None

    @property
    def intrinsic_half_bandwidth(self) -> np.ndarray:
        """``w12 - |g|/2`` (rad/s): the half bandwidth less the coupling's share of it (``|g|/2 =
        w_ext`` for a calibrated forward wave), ``w0 / (2 Q0)``, which no coupler changes."""
        return self.half_bandwidth - np.abs(self.drive_gain) / 2

    def quench_features(self) -> dict:
        """The features whose increase means a quench, per method."""
        if self.method == "physics":
            out = {"half_bandwidth": self.half_bandwidth, "half_bandwidth_late": self.half_bandwidth_late,
                   "half_bandwidth_decay": self.half_bandwidth_decay, "inverse_loaded_q": 1.0 / self.loaded_q,
                   "intrinsic_half_bandwidth": self.intrinsic_half_bandwidth}
            if self.half_bandwidth_reference is not None:
                out["half_bandwidth_reference"] = self.half_bandwidth_reference
            return out
        if self.method == "loaded-q":
            return {"inverse_loaded_q": 1.0 / self.loaded_q}
        if self.method == "integral":
            return {"half_bandwidth_integral": self.half_bandwidth_integral,
                    "half_bandwidth_late": self.half_bandwidth_late,
                    "half_bandwidth_decay": self.half_bandwidth_decay, "inverse_loaded_q": 1.0 / self.loaded_q}
        return {"half_bandwidth": -self.eigenvalue.real}


def decay_loaded_q(probe, stop, sample_time, f0_hz, *, skip=5, length=None):
    """Loaded Q from the log-amplitude slope of the decay after ``stop`` (batched): from ``skip``
    samples after it over ``length`` (default 300 us), where ``|V|`` exceeds 5 % of its peak;
    NaN where fewer than 10 samples are left."""
    probe = np.asarray(probe)
    shape, n = probe.shape[:-1], probe.shape[-1]
    length = int(round(300e-6 / sample_time)) if length is None else int(length)
    flat = np.ascontiguousarray(probe.reshape(-1, n), dtype=np.complex128)
    stops = np.ascontiguousarray(np.broadcast_to(stop, shape).reshape(-1), dtype=np.int64)
    return decay_loaded_q_rows(flat, stops, float(sample_time), float(f0_hz), int(skip), length).reshape(shape)


def _as_complex128(batch: PulseBatch) -> PulseBatch:
    """The batch with complex128 waveforms (one conversion, so every kernel has one dtype and
    the fast and general paths compute alike whatever the archive stores)."""
    if batch.probe.dtype == np.complex128 and batch.forward.dtype == np.complex128 and (
            batch.reflected is None or batch.reflected.dtype == np.complex128):
        return batch
    wide = lambda x: None if x is None else x.astype(np.complex128)
    return batch.replace(forward=wide(batch.forward), probe=wide(batch.probe), reflected=wide(batch.reflected))


def _with_probe(batch: PulseBatch, probe) -> PulseBatch:
    return batch.replace(probe=probe)


def repair_glitches(batch: PulseBatch, max_length: int, scan=None):
    """Bridge probe glitches by linear interpolation; returns (batch, glitched-sample mask,
    glitch score per waveform).

    Spikes are searched inside the RF pulse and in the decay (:func:`._rows.spike_row`). A
    glitch is the span between spikes closer than ``max_length`` samples (its two edges); it
    and two samples either side are replaced.
    """
    scan = scan_pulses(batch.probe, batch.forward) if scan is None else scan
    n = batch.n_samples
    flat = np.ascontiguousarray(batch.probe.reshape(-1, n), dtype=np.complex128)
    spikes = np.zeros(flat.shape, bool)
    score = spike_rows(flat, np.ascontiguousarray(scan[4].reshape(-1), dtype=np.int64),
                       np.ascontiguousarray(scan[5].reshape(-1), dtype=np.int64), spikes)
    spikes = spikes.reshape(batch.shape)
    score = score.reshape(batch.shape[:2])
    mask = np.zeros(spikes.shape, bool)
    if not spikes.any():
        return batch, mask, score
    probe = batch.probe.copy()
    for p, c in zip(*np.nonzero(spikes.any(-1))):
        where = np.flatnonzero(spikes[p, c])
        groups = np.split(where, np.flatnonzero(np.diff(where) > max_length) + 1)
        for group in groups:
            a, b = max(group[0] - 2, 1), min(group[-1] + 2, n - 2)
            t = np.arange(a, b + 1)
            probe[p, c, a:b + 1] = np.interp(t, [a - 1, b + 1], probe[p, c, [a - 1, b + 1]].real) + 1j * np.interp(
                t, [a - 1, b + 1], probe[p, c, [a - 1, b + 1]].imag)
            mask[p, c, a:b + 1] = True
    return _with_probe(batch, probe), mask, score


def pulse_features(batch: PulseBatch, method: str = "physics", *, calibration="auto", fast=True,
                   cavity=None, drive_gain=None) -> PulseFeatures:
    """Compute the features of every (pulse, cavity) of ``batch`` for ``method``.

    ``fast`` uses the compiled single-pass kernel (:mod:`socc.detect._fast`) for the physics and
    loaded-Q features, and the general path below for pulses with a probe glitch and for the
    other methods; both compute the same quantities through the same row functions
    (:mod:`._rows`; tested against each other). Every method sees the probe with its glitches
    bridged (a one-sample spike or a short clip is a fault of the measurement, not of the
    cavity), and names them (``glitch``). The batch's beam current, if it has one, is a known
    input of every method (``cavity``, the cavity type's R/Q and length, default TESLA).

    ``physics`` with ``drive_gain`` (one complex gain per cavity, the reference's): also
    ``half_bandwidth_reference``, the inverse trace's last quarter read at it.
    ``integral``: the physics features, with the in-pulse half bandwidth and the eigenvalue from
    :func:`socc.sysid.integral_fit` at ``drive_gain`` (one complex gain per cavity, the nominal
    reference's; each pulse's own physics gain when None, as in a detector's first pass).
    """
    if method not in FEATURE_METHODS:
        raise ValueError(f"unknown detection method {method!r}; expected one of {FEATURE_METHODS}")
    if method == "integral":
        return _integral_features(batch, calibration, fast, cavity, drive_gain)
    batch = _as_complex128(batch)
    scan = scan_pulses(batch.probe, batch.forward)
    if fast and method in ("physics", "loaded-q"):
        features = _fast_features(batch, method, calibration, scan, cavity)
    else:
        features = _general_features(batch, method, calibration, scan, cavity)
    if method == "physics" and drive_gain is not None:
        import dataclasses

        late, slope = _late_at_gain(batch, calibration, scan, cavity, drive_gain, features.status == "ok")
        features = dataclasses.replace(features, half_bandwidth_reference=late, half_bandwidth_reference_slope=slope)
    return features


def _late_at_gain(batch, calibration, scan, cavity, drive_gain, ok):
    """The inverse trace's mean over the last quarter of the RF pulse at ``drive_gain`` (the
    reference's), on the probe with its glitches bridged, and its slope in the gain. Unlike the
    pulse's own fitted gain, a given gain lets no change within the pulse leak into the gain (a
    Q0 drop from 1300 us on reads in full); in the flattop it is blind to the coupling
    (docs/methods.md). The trace is linear in the gain (``lambda = (D - g F) / V``, to
    ``(lambda Ts)^2 / 12``), so two more readings, at ``g0 + d`` and ``g0 + j d``, give the
    slope ``S`` with which a detector reads the pulse at the gain its reference has reached."""
    gain = np.broadcast_to(np.asarray(drive_gain, complex), ok.shape)
    usable = ok & np.isfinite(gain)
    g0 = np.where(usable, gain, 1.0)
    step = 1e-3 * np.abs(g0)
    repaired, _, _ = repair_glitches(batch, int(round(64e-6 / batch.sample_time)), scan)
    late = [identify(repaired, "inverse", calibration=calibration, drive_gain=g, fits=False, scan=scan,
                     cavity=cavity).extra["half_bandwidth_late"] for g in (g0, g0 + step, g0 + 1j * step)]
    slope = ((late[1] - late[0]) - 1j * (late[2] - late[0])) / step
    return np.where(usable, late[0], np.nan), np.where(usable, slope, np.nan + 0j)


def _integral_features(batch, calibration, fast, cavity, drive_gain):
    import dataclasses

    from ..sysid import integral_fit
    from ..sysid.identification import _prepare_forward

    base = pulse_features(batch, "physics", calibration=calibration, fast=fast, cavity=cavity)
    batch = _as_complex128(batch)
    # the probe with its glitches bridged, as every method sees it
    batch, _, _ = repair_glitches(batch, int(round(64e-6 / batch.sample_time)), scan_pulses(batch.probe, batch.forward))
    gain = base.drive_gain if drive_gain is None else np.broadcast_to(np.asarray(drive_gain, complex), base.status.shape)
    ok = (base.status == "ok") & np.isfinite(gain)
    forward, _ = _prepare_forward(batch, calibration)
    current, h = beam_inputs(batch, cavity)
    beam = {} if current is None else {"beam": current, "beam_gain": np.nan_to_num(h)}
    fit = integral_fit(batch.probe, forward, batch.sample_time, np.where(ok, gain, 1.0), **beam)
    w12 = np.where(ok, fit["half_bandwidth"], np.nan)
    dw = np.where(ok, fit["detuning"], np.nan)
    return dataclasses.replace(base, method="integral", half_bandwidth_integral=w12, eigenvalue=-w12 + 1j * dw)


def beam_inputs(batch: PulseBatch, cavity=None):
    """The beam current broadcast to every cavity (mA) and each cavity-pulse's beam gain
    ``h = k_b u`` (:func:`socc.sysid.physics.beam_gain`), or (None, None) without beam."""
    from ..sysid.identification import _beam_inputs

    return _beam_inputs(batch, batch.probe, cavity)


def _fast_features(batch, method, calibration, scan, cavity=None):
    from ..sysid import physics_fit
    from ..sysid.identification import _prepare_forward
    from ..sysid.pulse_status import pulse_status
    from ._fast import fused_features

    shape, n, ts = batch.shape[:2], batch.n_samples, batch.sample_time
    status = pulse_status(batch.probe, batch.forward, scan=scan)
    ok = status == "ok"
    forward, _ = _prepare_forward(batch, calibration)
    probe = batch.probe
    if not ok.all():
        probe = np.where(ok[..., None], probe, 0)
        forward = np.where(ok[..., None], forward, 0)
    current, h = beam_inputs(batch, cavity)
    gain = physics_fit(probe, forward, ts, beam=current, beam_gain=h)["drive_gain"]
    window = max(4, 2 * int(round(16e-6 / ts)))
    flat = lambda x: np.ascontiguousarray(x.reshape(-1, n))
    if current is None:
        beam, beam_h, has_beam = np.zeros((1, 1)), np.zeros(1, np.complex128), False
    else:
        beam, beam_h, has_beam = flat(current.astype(float)), np.ascontiguousarray(np.nan_to_num(h).reshape(-1)), True
    out = fused_features(flat(probe), flat(forward), np.ascontiguousarray(gain.reshape(-1)),
                         scan[4].reshape(-1).astype(np.int64), scan[5].reshape(-1).astype(np.int64),
                         ok.reshape(-1), ts, window, batch.f0_hz, int(round(150e-6 / ts)), int(round(300e-6 / ts)),
                         TRACE_STRIDE, runs(int(np.prod(shape))), beam, beam_h, has_beam)
    out = out.reshape(shape + (9,))
    w12, w12_late, w12_decay, dw, step, ql, glitch, spikes = (out[..., i] for i in range(8))
    # identify() marks a usable pulse without any valid trace sample invalid
    status = np.where(ok & ~np.isfinite(w12), "invalid", status)
    glitch = np.where(ok, glitch, np.nan)
    features = dict(status=status, eigenvalue=(-w12 + 1j * dw) if method == "physics" else np.full(shape, np.nan + 0j),
                    half_bandwidth=w12, half_bandwidth_late=w12_late, half_bandwidth_decay=w12_decay, detuning=dw,
                    drive_gain=np.asarray(gain), loaded_q=ql, rf_stop=scan[5].astype(float), detuning_step=step,
                    glitch=glitch)
    spiky = ok & (spikes > 0)
    if spiky.any():
        pulses = np.flatnonzero(spiky.any(axis=1))
        general = _general_features(batch.select(pulses), method, calibration,
                                    tuple(x[pulses] for x in scan), cavity)
        rows, cols = np.nonzero(spiky[pulses])
        for name in features:
            value = np.array(features[name], copy=True)
            value[pulses[rows], cols] = getattr(general, name)[rows, cols]
            features[name] = value
    return PulseFeatures(method=method, f0_hz=batch.f0_hz, **features)


def _general_features(batch, method, calibration, scan, cavity=None) -> PulseFeatures:
    shape = batch.shape[:2]
    start, stop = scan[4], scan[5]
    ts = batch.sample_time
    n = batch.n_samples
    window = max(4, 2 * int(round(16e-6 / ts)))
    batch, repaired, glitch = repair_glitches(batch, int(round(64e-6 / ts)), scan)
    ql = decay_loaded_q(batch.probe, stop, ts, batch.f0_hz)
    inv = identify(batch, "inverse", calibration=calibration, keep_traces=True, fits=False, scan=scan, cavity=cavity)
    status = inv.status
    trace_w12, trace_dw = inv.extra["half_bandwidth_trace"], inv.extra["detuning_trace"]
    index = np.arange(n)
    clean = np.ones(batch.shape, bool)
    if repaired.any():  # trace samples whose window reads a bridged sample are left out
        kernel = np.ones(2 * window + 1)
        clean = ~(np.apply_along_axis(lambda row: np.convolve(row, kernel, mode="same"), -1,
                                      repaired.astype(float)) > 0)
    # the trace samples are correlated over the estimator's window: every TRACE_STRIDE-th one
    # carries the information (and the compiled path computes only those)
    strided = ((index - window // 2) % TRACE_STRIDE) == 0
    trace_w12 = np.where(strided, trace_w12, np.nan)
    trace_dw = np.where(strided, trace_dw, np.nan)
    weight = np.where(clean & np.isfinite(trace_w12), np.abs(batch.probe) ** 2, 0.0)
    rows = lambda x, dtype=float: np.ascontiguousarray(x.reshape((-1,) + x.shape[2:]), dtype=dtype)
    means = summaries(rows(trace_w12), rows(trace_dw), rows(weight), rows(start, np.int64), rows(stop, np.int64),
                      int(round(150e-6 / ts))).reshape(shape + (5,))
    w12, w12_late, w12_decay, dw, detuning_step = (means[..., i] for i in range(5))
    if method == "physics":
        eigenvalue = -w12 + 1j * dw
    elif method in ("subspace", "greybox"):
        result = identify(batch, method, calibration=calibration, fits=False, scan=scan, cavity=cavity)
        eigenvalue = result.eigenvalues[..., 0]
        status = result.status
    else:
        eigenvalue = np.full(shape, np.nan + 0j)
    ok = status == "ok"
    return PulseFeatures(method=method, status=status, eigenvalue=eigenvalue, half_bandwidth=w12,
                         half_bandwidth_late=w12_late, half_bandwidth_decay=w12_decay, detuning=dw,
                         drive_gain=np.asarray(inv.drive_gain), loaded_q=ql, rf_stop=stop.astype(float),
                         detuning_step=detuning_step, glitch=np.where(ok, glitch, np.nan), f0_hz=batch.f0_hz)
