"""One compiled pass per waveform for the ``physics`` and ``loaded-q`` features.

It computes what the general path of :func:`socc.detect.features.pulse_features` computes (the
intra-pulse traces of the inverse cavity equation, their robust weighted means over the pulse,
its last quarter and the decay, the detuning step, the decay loaded Q and the glitch score)
without materialising the traces, through the same row functions (:mod:`._rows`). Pulses with a
probe glitch are left to the general path (they need the repair).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._threads import for_runs
from ..sysid._inverse_trace import trace_row, trace_scratch
from ._rows import decay_loaded_q_row, spike_row, summarize_row

__all__ = ["fused_features"]


def fused_features(probe, forward, gain, start, stop, ok, sample_time, window, f0_hz, decay_length, qfit_length,
                   stride, n_runs, beam, beam_gain, has_beam):
    """Arrays (batch, 9): w12, w12_late, w12_decay, dw, detuning_step, loaded_q, glitch, spikes, n_trace.

    ``probe``, ``forward`` complex128 (batch, n); ``beam`` (batch, n) mA and ``beam_gain`` (batch,)
    the known beam term when ``has_beam`` (placeholders otherwise). The traces are evaluated on every ``stride``-th
    sample (``k = window // 2 + stride i``). Waveforms are shared among numba's threads in
    ``n_runs`` contiguous runs (:mod:`socc._threads`)."""
    batch = probe.shape[0]
    out = np.full((batch, 9), np.nan)
    for_runs(_features_run, batch, n_runs, probe, forward, gain, start, stop, ok, float(sample_time), int(window),
             float(f0_hz), int(decay_length), int(qfit_length), int(stride), out, beam, beam_gain, bool(has_beam))
    return out


@njit(cache=True, nogil=True)
def _features_run(lo, hi, probe, forward, gain, start, stop, ok, sample_time, window, f0_hz, decay_length,
                  qfit_length, stride, out, beam, beam_gain, has_beam):
    n = probe.shape[1]
    tw = np.empty(n)
    td = np.empty(n)
    weight = np.empty(n)
    scratch = np.empty(n)
    mask = np.empty(n, np.bool_)
    blk, grid = trace_scratch(n, window)
    for b in range(lo, hi):
        if not ok[b]:
            continue
        for k in range(n):
            tw[k] = np.nan
            td[k] = np.nan
        i = b if has_beam else 0
        trace_row(probe[b], forward[b], sample_time, window, 0.05, gain[b], tw, td, stride, blk, grid,
                  beam[i], beam_gain[i], has_beam)
        count = 0
        for k in range(n):
            v = probe[b, k]
            finite = np.isfinite(tw[k])
            weight[k] = (v.real * v.real + v.imag * v.imag) if finite else 0.0
            count += finite
        summarize_row(tw, td, weight, start[b], stop[b], decay_length, out[b])
        out[b, 5] = decay_loaded_q_row(probe[b], stop[b], sample_time, f0_hz, 5, qfit_length, scratch)
        glitch, spiky = spike_row(probe[b], start[b], stop[b], mask, False)
        out[b, 6] = glitch
        out[b, 7] = 1.0 if spiky else 0.0
        out[b, 8] = count
