"""One compiled pass per waveform for the ``physics`` and ``loaded-q`` features.

It computes what :func:`socc.detect.features.pulse_features` computes with numpy (the
intra-pulse traces of the inverse cavity equation, their outlier-clipped weighted means over
the pulse, its last quarter and the decay, the detuning step, the decay loaded Q and the glitch
score) without materialising the traces (timings: docs/benchmarks.md). Pulses with a probe glitch are left to the general path (they need the repair).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .._threads import run_bounds
from ..sysid._inverse_trace import trace_row, trace_scratch

__all__ = ["fused_features"]


@njit(cache=True)
def _clipped_mean(trace, weight, lo, hi, k_sigma):
    total = 0.0
    square = 0.0
    norm = 0.0
    for i in range(lo, hi):
        w = weight[i]
        v = trace[i]
        if w > 0 and np.isfinite(v):
            total += w * v
            square += w * v * v
            norm += w
    if norm <= 0:
        return np.nan
    mean = total / norm
    spread = np.sqrt(max(square / norm - mean * mean, 0.0))
    total = 0.0
    norm = 0.0
    for i in range(lo, hi):
        w = weight[i]
        v = trace[i]
        if w > 0 and np.isfinite(v) and abs(v - mean) <= k_sigma * spread + 1e-12:
            total += w * v
            norm += w
    return total / norm if norm > 0 else np.nan


@njit(cache=True, parallel=True)
def fused_features(probe, forward, gain, start, stop, ok, sample_time, window, f0_hz, decay_length, qfit_length,
                   stride, n_runs):
    """Arrays (batch, 9): w12, w12_late, w12_decay, dw, detuning_step, loaded_q, glitch, spikes, n_trace.

    The traces are evaluated on every ``stride``-th sample (``k = window // 2 + stride i``). Waveforms are
    shared among numba's threads in ``n_runs`` contiguous runs (:mod:`socc._threads`)."""
    batch, n = probe.shape
    out = np.full((batch, 9), np.nan)
    if n_runs == 1:  # no thread launch
        _features_run(0, batch, probe, forward, gain, start, stop, ok, sample_time, window, f0_hz, decay_length,
                      qfit_length, stride, out)
        return out
    for run in prange(n_runs):
        lo, hi = run_bounds(run, n_runs, batch)
        _features_run(lo, hi, probe, forward, gain, start, stop, ok, sample_time, window, f0_hz, decay_length,
                      qfit_length, stride, out)
    return out


@njit(cache=True)
def _features_run(lo, hi, probe, forward, gain, start, stop, ok, sample_time, window, f0_hz, decay_length,
                  qfit_length, stride, out):
    n = probe.shape[1]
    tw = np.empty(n)
    td = np.empty(n)
    weight = np.empty(n)
    blk, grid = trace_scratch(n, window)
    for b in range(lo, hi):
        if not ok[b]:
            continue
        s0, s1 = start[b], stop[b]
        for k in range(n):
            tw[k] = np.nan
            td[k] = np.nan
        trace_row(probe[b], forward[b], sample_time, window, 0.05, gain[b], tw, td, stride, blk, grid)
        count = 0
        for k in range(n):
            v = probe[b, k]
            weight[k] = (v.real * v.real + v.imag * v.imag) if np.isfinite(tw[k]) else 0.0
            if np.isfinite(tw[k]):
                count += 1
        n_on = s1 - s0
        # index ranges of the weight sets (rank = k - start + 1 over the RF pulse)
        late_lo = s0
        while late_lo < s1 and (late_lo - s0 + 1) <= 0.75 * n_on:
            late_lo += 1
        q1 = s0
        while q1 < s1 and (q1 - s0 + 1) <= 0.25 * n_on:
            q1 += 1
        q2 = q1
        while q2 < s1 and (q2 - s0 + 1) <= 0.5 * n_on:
            q2 += 1
        d0 = min(s1 + 3, n)
        d1 = min(s1 + 3 + decay_length, n)
        out[b, 0] = _clipped_mean(tw, weight, s0, s1, 6.0)
        out[b, 1] = _clipped_mean(tw, weight, late_lo, s1, 6.0)
        out[b, 2] = _clipped_mean(tw, weight, d0, d1, 6.0)
        out[b, 3] = _clipped_mean(td, weight, s0, s1, 6.0)
        out[b, 4] = _clipped_mean(td, weight, late_lo, s1, 6.0) - _clipped_mean(td, weight, q1, q2, 6.0)
        # decay loaded Q: log-amplitude slope from 5 samples after the stop, over qfit_length
        amax2 = 0.0
        for k in range(n):
            v = probe[b, k]
            a = v.real * v.real + v.imag * v.imag
            if a > amax2:
                amax2 = a
        st = 0.0
        sl = 0.0
        cnt = 0
        e0, e1 = min(s1 + 5, n), min(s1 + 5 + qfit_length, n)
        for k in range(e0, e1):
            v = probe[b, k]
            a = v.real * v.real + v.imag * v.imag
            if a > 0.0025 * amax2:
                td[k] = 0.5 * math.log(a)  # td is free again: the log amplitudes
                st += k * sample_time
                sl += td[k]
                cnt += 1
            else:
                td[k] = np.nan
        if cnt >= 10:
            mt = st / cnt
            ml = sl / cnt
            num = 0.0
            den = 0.0
            for k in range(e0, e1):
                if np.isfinite(td[k]):
                    t = k * sample_time
                    num += (t - mt) * (td[k] - ml)
                    den += (t - mt) * (t - mt)
            w12 = -num / den
            out[b, 5] = 2 * math.pi * f0_hz / (2 * w12)
        # glitch score and spikes: probe second differences inside the RF pulse
        total = 0.0
        biggest = 0.0
        inside = 0
        for k in range(max(s0 + 1, 1), min(s1 - 1, n - 1)):
            d = abs(probe[b, k + 1] - 2 * probe[b, k] + probe[b, k - 1])
            total += d
            inside += 1
            if d > biggest:
                biggest = d
        level = total / max(inside, 1)
        out[b, 6] = biggest / max(level, 1e-12)
        out[b, 7] = 1.0 if biggest > 10 * level + 1e-12 else 0.0
        out[b, 8] = count
