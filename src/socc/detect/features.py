"""Per-pulse features that the detectors compare with their nominal reference.

One call computes, for every (pulse, cavity), what each detection method needs:

* ``physics`` (default): the intra-pulse half bandwidth ``w12(t)`` of the inverse cavity
  equation (with the pulse's own drive gain, so a forward-calibration change does not move
  it), cleaned of outlier samples (a probe glitch), and its ``|V|^2``-weighted means over the
  RF pulse, over its last quarter (where a quench grows) and over the first 150 us of the
  decay (where a normal-conducting zone lingers), plus the decay fit of the loaded Q. None of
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
from numba import njit

from .._threads import runs
from ..pulses import PulseBatch
from ..sysid import identify
from ..sysid.pulse_status import scan_pulses

__all__ = ["PulseFeatures", "pulse_features", "decay_loaded_q", "FEATURE_METHODS"]

FEATURE_METHODS = ("physics", "subspace", "greybox", "loaded-q")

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

    def quench_features(self) -> dict:
        """The features whose increase means a quench, per method."""
        if self.method == "physics":
            return {"half_bandwidth": self.half_bandwidth, "half_bandwidth_late": self.half_bandwidth_late,
                    "half_bandwidth_decay": self.half_bandwidth_decay, "inverse_loaded_q": 1.0 / self.loaded_q}
        if self.method == "loaded-q":
            return {"inverse_loaded_q": 1.0 / self.loaded_q}
        return {"half_bandwidth": -self.eigenvalue.real}


def decay_loaded_q(probe, stop, sample_time, f0_hz, *, skip=5, length=None):
    """Loaded Q from the log-amplitude slope of the decay after ``stop`` (batched)."""
    probe = np.asarray(probe)
    n = probe.shape[-1]
    length = int(round(300e-6 / sample_time)) if length is None else int(length)
    index = np.arange(n)
    first = stop[..., None] + skip
    mask = (index >= first) & (index < first + length)
    amplitude = np.abs(probe)
    with np.errstate(all="ignore"):
        mask &= amplitude > 0.05 * np.max(amplitude, axis=-1, keepdims=True)
        logs = np.log(np.where(mask, amplitude, 1.0))
        t = index * sample_time
        w = mask.astype(float)
        count = w.sum(-1)
        mt = (w * t).sum(-1) / count
        ml = (w * logs).sum(-1) / count
        slope = (w * (t - mt[..., None]) * (logs - ml[..., None])).sum(-1) / (w * (t - mt[..., None]) ** 2).sum(-1)
        w12 = -slope
        ql = 2 * np.pi * f0_hz / (2 * w12)
    return np.where(count >= 10, ql, np.nan)


@njit(cache=True)
def _robust_means(trace, weights, k_sigma):
    """Per row and weight set: the weighted mean of the trace after one pass dropping samples
    more than ``k_sigma`` weighted standard deviations away. weights (n_sets, batch, n)."""
    n_sets, batch, n = weights.shape
    out = np.full((n_sets, batch), np.nan)
    for s in range(n_sets):
        for b in range(batch):
            total = 0.0
            square = 0.0
            norm = 0.0
            for i in range(n):
                w = weights[s, b, i]
                v = trace[b, i]
                if w > 0 and np.isfinite(v):
                    total += w * v
                    square += w * v * v
                    norm += w
            if norm <= 0:
                continue
            mean = total / norm
            spread = np.sqrt(max(square / norm - mean * mean, 0.0))
            total = 0.0
            norm = 0.0
            for i in range(n):
                w = weights[s, b, i]
                v = trace[b, i]
                if w > 0 and np.isfinite(v) and abs(v - mean) <= k_sigma * spread + 1e-12:
                    total += w * v
                    norm += w
            if norm > 0:
                out[s, b] = total / norm
    return out


def _spikes(probe, on):
    """Spike mask (second difference 10 x the pulse's mean level) and the glitch score
    (largest second difference over that level), inside the RF pulse away from its edges."""
    second = np.zeros(probe.shape)
    second[..., 1:-1] = np.abs(probe[..., 2:] - 2 * probe[..., 1:-1] + probe[..., :-2])
    inside = on.copy()
    inside[..., 1:] &= on[..., :-1]
    inside[..., :-1] &= on[..., 1:]
    values = np.where(inside, second, 0.0)
    with np.errstate(all="ignore"):
        level = values.sum(-1, keepdims=True) / np.maximum(inside.sum(-1, keepdims=True), 1)
        score = values.max(-1) / np.maximum(level[..., 0], 1e-12)
    return values > 10 * level + 1e-12, score


def repair_glitches(batch: PulseBatch, max_length: int, scan=None):
    """Bridge probe glitches by linear interpolation; returns (batch, glitched-sample mask).

    A glitch is the span between spikes of the second difference closer than ``max_length``
    samples (its two edges); it and two samples either side are replaced.
    """
    scan = scan_pulses(batch.probe, batch.forward) if scan is None else scan
    index = np.arange(batch.n_samples)
    on = (index >= scan[4][..., None]) & (index < scan[5][..., None])
    spikes, _ = _spikes(batch.probe, on)
    mask = np.zeros(spikes.shape, bool)
    if not spikes.any():
        return batch, mask
    probe = batch.probe.copy()
    n = batch.n_samples
    for p, c in zip(*np.nonzero(spikes.any(-1))):
        where = np.flatnonzero(spikes[p, c])
        groups = np.split(where, np.flatnonzero(np.diff(where) > max_length) + 1)
        for group in groups:
            a, b = max(group[0] - 2, 1), min(group[-1] + 2, n - 2)
            t = np.arange(a, b + 1)
            probe[p, c, a:b + 1] = np.interp(t, [a - 1, b + 1], probe[p, c, [a - 1, b + 1]].real) + 1j * np.interp(
                t, [a - 1, b + 1], probe[p, c, [a - 1, b + 1]].imag)
            mask[p, c, a:b + 1] = True
    repaired = PulseBatch(batch.forward, probe, reflected=batch.reflected, sample_rate_hz=batch.sample_rate_hz,
                          pulse_id=batch.pulse_id, timestamp=batch.timestamp, setpoint=batch.setpoint,
                          cavities=batch.cavities, f0_hz=batch.f0_hz, station=batch.station)
    return repaired, mask


def pulse_features(batch: PulseBatch, method: str = "physics", *, calibration="auto", fast=True) -> PulseFeatures:
    """Compute the features of every (pulse, cavity) of ``batch`` for ``method``.

    ``fast`` uses the compiled single-pass kernel (:mod:`socc.detect._fast`) for the physics and
    loaded-Q features, and the general path below for pulses with a probe glitch and for the
    other methods; both compute the same quantities (tested against each other).
    """
    if method not in FEATURE_METHODS:
        raise ValueError(f"unknown detection method {method!r}; expected one of {FEATURE_METHODS}")
    scan = scan_pulses(batch.probe, batch.forward)
    if fast and method in ("physics", "loaded-q"):
        return _fast_features(batch, method, calibration, scan)
    return _general_features(batch, method, calibration, scan)


def _fast_features(batch, method, calibration, scan):
    from ..sysid import physics_fit
    from ..sysid.identify import _prepare_forward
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
    gain = physics_fit(probe, forward, ts)["drive_gain"]
    window = max(4, 2 * int(round(16e-6 / ts)))
    flat = lambda x: np.ascontiguousarray(x.reshape(-1, n))
    out = fused_features(flat(probe), flat(forward), np.ascontiguousarray(gain.reshape(-1)),
                         scan[4].reshape(-1).astype(np.int64), scan[5].reshape(-1).astype(np.int64),
                         ok.reshape(-1), ts, window, batch.f0_hz, int(round(150e-6 / ts)), int(round(300e-6 / ts)),
                         TRACE_STRIDE, runs(int(np.prod(shape))))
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
    if method == "physics" and spiky.any():
        pulses = np.flatnonzero(spiky.any(axis=1))
        general = _general_features(batch.select(pulses), method, calibration,
                                    tuple(x[pulses] for x in scan))
        rows, cols = np.nonzero(spiky[pulses])
        for name in features:
            value = np.array(features[name], copy=True)
            value[pulses[rows], cols] = getattr(general, name)[rows, cols]
            features[name] = value
    return PulseFeatures(method=method, f0_hz=batch.f0_hz, **features)


def _general_features(batch, method, calibration, scan) -> PulseFeatures:
    shape = batch.shape[:2]
    stop = scan[5]
    ts = batch.sample_time
    nan = np.full(shape, np.nan)
    ql = decay_loaded_q(batch.probe, stop, ts, batch.f0_hz)
    _, glitch = _spikes(batch.probe, (np.arange(batch.n_samples) >= scan[4][..., None])
                        & (np.arange(batch.n_samples) < stop[..., None]))
    window = max(4, 2 * int(round(16e-6 / ts)))
    original = batch
    if method == "physics":
        batch, repaired = repair_glitches(batch, int(round(64e-6 / ts)), scan)
    inv = identify(batch, "inverse", calibration=calibration, keep_traces=True, fits=False, scan=scan)
    status = inv.status
    trace_w12, trace_dw = inv.extra["half_bandwidth_trace"], inv.extra["detuning_trace"]
    n = batch.n_samples
    index = np.arange(n)
    start = scan[4]
    on = (index >= start[..., None]) & (index < stop[..., None])
    clean = np.ones(on.shape, bool)
    if method == "physics" and repaired.any():
        kernel = np.ones(2 * window + 1)
        clean = ~(np.apply_along_axis(lambda row: np.convolve(row, kernel, mode="same"), -1,
                                      repaired.astype(float)) > 0)
    # the trace samples are correlated over the estimator's window: every TRACE_STRIDE-th one
    # carries the information (and the compiled path computes only those)
    strided = ((index - window // 2) % TRACE_STRIDE) == 0
    trace_w12 = np.where(strided, trace_w12, np.nan)
    trace_dw = np.where(strided, trace_dw, np.nan)
    weight = np.where(on & clean & np.isfinite(trace_w12), np.abs(batch.probe) ** 2, 0.0)
    rank = np.cumsum(on, axis=-1)
    late = on & (rank > 0.75 * on.sum(-1, keepdims=True))
    decay_len = int(round(150e-6 / ts))
    decay = (index >= stop[..., None] + 3) & (index < stop[..., None] + 3 + decay_len)
    decay_weight = np.where(decay & clean & np.isfinite(trace_w12), np.abs(batch.probe) ** 2, 0.0)
    flat = lambda x: np.ascontiguousarray(x.reshape(-1, n), dtype=float)
    w12, w12_late, w12_decay = (x.reshape(shape) for x in _robust_means(
        flat(trace_w12), np.stack([flat(weight), flat(np.where(late, weight, 0.0)), flat(decay_weight)]), 6.0))
    # detuning step: the last quarter of the RF pulse against its second quarter
    second_quarter = on & (rank > 0.25 * on.sum(-1, keepdims=True)) & (rank <= 0.5 * on.sum(-1, keepdims=True))
    dw, first_half, second_half = (x.reshape(shape) for x in _robust_means(
        flat(trace_dw), np.stack([flat(weight), flat(np.where(second_quarter, weight, 0.0)),
                                  flat(np.where(late, weight, 0.0))]), 6.0))
    detuning_step = second_half - first_half
    batch = original
    if method == "physics":
        eigenvalue = -w12 + 1j * dw
    elif method in ("subspace", "greybox"):
        result = identify(batch, method, calibration=calibration, fits=False)
        eigenvalue = result.eigenvalues[..., 0]
        status = result.status
    else:
        eigenvalue = nan + 0j
    return PulseFeatures(method=method, status=status, eigenvalue=eigenvalue, half_bandwidth=w12,
                         half_bandwidth_late=w12_late, half_bandwidth_decay=w12_decay, detuning=dw,
                         drive_gain=np.asarray(inv.drive_gain), loaded_q=ql, rf_stop=stop.astype(float),
                         detuning_step=detuning_step, glitch=glitch, f0_hz=batch.f0_hz)
