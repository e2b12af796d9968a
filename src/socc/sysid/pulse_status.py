"""Per-pulse data checks before identification: ``ok``, ``no-rf`` or ``invalid``.

* ``invalid``: a non-finite sample (NaN/Inf) in probe or forward, or a clipped probe (an I or
  Q component stuck at its extreme value for ``clip_run`` consecutive samples, as an
  ADC in saturation gives).
* ``no-rf``: the probe never exceeds ``min_field`` MV/m or the forward ``min_forward`` MV/m
  (RF off, cavity detuned out).

One compiled pass per waveform also finds the RF window (steepest rise and fall of
``|forward|``, robust to directivity leakage) used by the estimators.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["pulse_status", "scan_pulses", "STATUS_OK", "STATUS_NO_RF", "STATUS_INVALID"]

STATUS_OK, STATUS_NO_RF, STATUS_INVALID = "ok", "no-rf", "invalid"


@njit(cache=True)
def _scan(probe, forward, clip_run):
    batch, n = probe.shape
    finite = np.ones(batch, np.bool_)
    clipped = np.zeros(batch, np.bool_)
    peak_v = np.zeros(batch)
    peak_f = np.zeros(batch)
    start = np.zeros(batch, np.int64)
    stop = np.full(batch, n, np.int64)
    for b in range(batch):
        hi_re = -np.inf
        lo_re = np.inf
        hi_im = -np.inf
        lo_im = np.inf
        pv = 0.0
        pf = 0.0
        rise = 0.0
        prev = 0.0
        check = 0.0
        for k in range(n):
            v = probe[b, k]
            f = forward[b, k]
            check += v.real + v.imag + f.real + f.imag
            a = v.real * v.real + v.imag * v.imag
            pv = max(pv, a)
            af = f.real * f.real + f.imag * f.imag
            pf = max(pf, af)
            hi_re = max(hi_re, v.real)
            lo_re = min(lo_re, v.real)
            hi_im = max(hi_im, v.imag)
            lo_im = min(lo_im, v.imag)
            if k > 0:
                rise = max(rise, abs(af - prev))
            prev = af
        if not (check - check == 0.0):  # a NaN or Inf somewhere (the sum carries it)
            finite[b] = False
            continue
        peak_v[b] = pv
        peak_f[b] = pf
        # RF window: the first strong rise and the last strong fall of |F| (a fill/flattop
        # step is a fall too, but not the last one); runs at the extremes (ADC saturation;
        # a zero extreme is not a saturation)
        big = 0.3 * np.sqrt(rise)
        prev = abs(forward[b, 0])
        first = -1
        last = -1
        r0 = r1 = r2 = r3 = 0
        for k in range(n):
            v = probe[b, k]
            r0 = r0 + 1 if (v.real == hi_re and hi_re != 0.0) else 0
            r1 = r1 + 1 if (v.real == lo_re and lo_re != 0.0) else 0
            r2 = r2 + 1 if (v.imag == hi_im and hi_im != 0.0) else 0
            r3 = r3 + 1 if (v.imag == lo_im and lo_im != 0.0) else 0
            if r0 >= clip_run or r1 >= clip_run or r2 >= clip_run or r3 >= clip_run:
                clipped[b] = True
            if k > 0:
                af = abs(forward[b, k])
                if first < 0 and af - prev > big:
                    first = k
                if prev - af > big:
                    last = k
                prev = af
        f0 = forward[b, 0]
        start[b] = 0 if (first < 0 or f0.real * f0.real + f0.imag * f0.imag > 0.09 * peak_f[b]) else first
        stop[b] = last if last > start[b] else n
    return finite, clipped, np.sqrt(peak_v), np.sqrt(peak_f), start, stop


def scan_pulses(probe, forward, *, clip_run=4):
    """One pass over every waveform: finite, clipped, peak |V|, peak |F|, RF start and stop.

    Arrays (..., n_samples) in, arrays (...) out.
    """
    probe = np.asarray(probe)
    forward = np.asarray(forward)
    shape, n = probe.shape[:-1], probe.shape[-1]
    if probe.dtype not in (np.complex64, np.complex128):
        probe = probe.astype(np.complex128)
    if forward.dtype not in (np.complex64, np.complex128):
        forward = forward.astype(np.complex128)
    out = _scan(np.ascontiguousarray(probe.reshape(-1, n)), np.ascontiguousarray(forward.reshape(-1, n)),
                int(clip_run))
    return tuple(x.reshape(shape) for x in out)


def pulse_status(probe, forward, *, min_field=0.5, min_forward=0.05, clip_run=4, scan=None):
    """Status string per pulse and cavity, shape ``probe.shape[:-1]``."""
    finite, clipped, peak_v, peak_f, _, _ = scan_pulses(probe, forward, clip_run=clip_run) if scan is None else scan
    status = np.full(finite.shape, STATUS_OK, dtype="<U7")
    status[(peak_v < min_field) | (peak_f < min_forward)] = STATUS_NO_RF
    status[clipped & (peak_v >= min_field)] = STATUS_INVALID
    status[~finite] = STATUS_INVALID
    return status
