"""The per-waveform summaries of the detection features, one implementation for every path.

The fused kernel (:mod:`._fast`, traces never materialised) and the general path
(:mod:`.features`, kept traces, glitch repair, the black-box methods) both call these compiled
row functions, so they compute the same numbers (pinned to 1e-12 in the tests):

* :func:`clipped_mean`: the ``|V|^2``-weighted mean of a trace after one pass dropping samples
  more than ``k_sigma`` weighted standard deviations away (a robust mean);
* :func:`summarize_row`: the five trace summaries (half bandwidth over the RF pulse, its last
  quarter and the first ``decay_length`` samples of the decay from 3 samples after the stop;
  detuning over the RF pulse; detuning of the last quarter minus the second quarter);
* :func:`decay_loaded_q_row`: the loaded Q from the log-amplitude slope of the decay, from
  ``skip`` samples after the stop over ``length`` samples where ``|V|`` is above 5 % of its peak;
* :func:`spike_row`: the probe's second differences inside the RF pulse and in the decay, away
  from the switch-on and switch-off edges (where the field's slope changes for real): the glitch
  score (largest over the mean) and the spike samples (above 10 times the mean).

Waveforms are complex128 (the callers convert once): the same arithmetic whatever the archive's
dtype.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


__all__ = ["clipped_mean", "summarize_row", "decay_loaded_q_row", "spike_row", "summaries", "decay_loaded_q_rows",
           "spike_rows"]

#: outlier cut of the robust trace means, in weighted standard deviations
K_SIGMA = 6.0
#: a second difference above this many times the mean is a spike
SPIKE_FACTOR = 10.0
#: samples either side of the RF switch-on and switch-off left out of the spike search
EDGE = 2


@njit(cache=True, nogil=True)
def clipped_mean(trace, weight, lo, hi, k_sigma):
    """Robust weighted mean of ``trace[lo:hi]`` (weights ``weight``; non-finite samples and
    zero weights left out); NaN where nothing is left."""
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


@njit(cache=True, nogil=True)
def summarize_row(tw, td, weight, s0, s1, decay_length, out):
    """``out[:5]``: w12, w12 over the last quarter, w12 in the decay, dw, dw step (rad/s)."""
    n = tw.shape[0]
    n_on = s1 - s0
    # index ranges by rank = k - s0 + 1 over the RF pulse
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
    out[0] = clipped_mean(tw, weight, s0, s1, K_SIGMA)
    out[1] = clipped_mean(tw, weight, late_lo, s1, K_SIGMA)
    out[2] = clipped_mean(tw, weight, d0, d1, K_SIGMA)
    out[3] = clipped_mean(td, weight, s0, s1, K_SIGMA)
    out[4] = clipped_mean(td, weight, late_lo, s1, K_SIGMA) - clipped_mean(td, weight, q1, q2, K_SIGMA)


@njit(cache=True, nogil=True)
def decay_loaded_q_row(probe, s1, sample_time, f0_hz, skip, length, scratch):
    """Loaded Q from the decay after the RF stop ``s1``; NaN with fewer than 10 samples."""
    n = probe.shape[0]
    amax2 = 0.0
    for k in range(n):
        v = probe[k]
        a = v.real * v.real + v.imag * v.imag
        if a > amax2:
            amax2 = a
    st = 0.0
    sl = 0.0
    cnt = 0
    e0, e1 = min(s1 + skip, n), min(s1 + skip + length, n)
    for k in range(e0, e1):
        v = probe[k]
        a = v.real * v.real + v.imag * v.imag
        if a > 0.0025 * amax2:  # |V| above 5 % of its peak
            scratch[k] = 0.5 * math.log(a)
            st += k * sample_time
            sl += scratch[k]
            cnt += 1
        else:
            scratch[k] = np.nan
    if cnt < 10:
        return np.nan
    mt = st / cnt
    ml = sl / cnt
    num = 0.0
    den = 0.0
    for k in range(e0, e1):
        if np.isfinite(scratch[k]):
            t = k * sample_time
            num += (t - mt) * (scratch[k] - ml)
            den += (t - mt) * (t - mt)
    w12 = -num / den
    return 2 * math.pi * f0_hz / (2 * w12)


@njit(cache=True, nogil=True)
def _second_difference(probe, k):
    d = probe[k + 1] - 2 * probe[k] + probe[k - 1]
    return math.sqrt(d.real * d.real + d.imag * d.imag)


@njit(cache=True, nogil=True)
def _judged(k, s0, s1, n):
    return s0 + EDGE <= k < n - 1 and abs(k - s1) > EDGE


@njit(cache=True, nogil=True)
def spike_row(probe, s0, s1, mask, write_mask):
    """Glitch score of one waveform, and whether it has a spike; with ``write_mask`` the spike
    samples into ``mask`` (bool, length n)."""
    n = probe.shape[0]
    total = 0.0
    biggest = 0.0
    count = 0
    for k in range(max(s0 + EDGE, 1), n - 1):
        if not _judged(k, s0, s1, n):
            continue
        d = _second_difference(probe, k)
        total += d
        count += 1
        if d > biggest:
            biggest = d
    level = total / max(count, 1)
    limit = SPIKE_FACTOR * level + 1e-12
    if write_mask:
        for k in range(n):
            mask[k] = False
        for k in range(max(s0 + EDGE, 1), n - 1):
            if _judged(k, s0, s1, n) and _second_difference(probe, k) > limit:
                mask[k] = True
    return biggest / max(level, 1e-12), biggest > limit


# -- batched wrappers for the general path (single-threaded: it sees few pulses) --

@njit(cache=True, nogil=True)
def summaries(tw, td, weight, start, stop, decay_length):
    """:func:`summarize_row` of every row: (batch, 5)."""
    out = np.full((tw.shape[0], 5), np.nan)
    for b in range(tw.shape[0]):
        summarize_row(tw[b], td[b], weight[b], start[b], stop[b], decay_length, out[b])
    return out


@njit(cache=True, nogil=True)
def decay_loaded_q_rows(probe, stop, sample_time, f0_hz, skip, length):
    """:func:`decay_loaded_q_row` of every row: (batch,)."""
    out = np.full(probe.shape[0], np.nan)
    scratch = np.empty(probe.shape[1])
    for b in range(probe.shape[0]):
        out[b] = decay_loaded_q_row(probe[b], stop[b], sample_time, f0_hz, skip, length, scratch)
    return out


@njit(cache=True, nogil=True)
def spike_rows(probe, start, stop, mask):
    """:func:`spike_row` of every row: glitch scores (batch,), spike masks into ``mask``."""
    score = np.empty(probe.shape[0])
    for b in range(probe.shape[0]):
        score[b], _ = spike_row(probe[b], start[b], stop[b], mask[b], True)
    return score

