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

from .._threads import for_runs, runs

__all__ = ["pulse_status", "scan_pulses", "STATUS_OK", "STATUS_NO_RF", "STATUS_INVALID"]

STATUS_OK, STATUS_NO_RF, STATUS_INVALID = "ok", "no-rf", "invalid"


@njit(cache=True, nogil=True)
def _max_bits(x):
    """Largest of the non-negative finite float64 ``x`` through their bit patterns, which order
    alike: compiled integer max reductions vectorise, float ones do not."""
    bits = x.view(np.int64)
    m = np.int64(0)
    for k in range(x.shape[0]):
        m = max(m, bits[k])
    out = np.empty(1, np.int64)
    out[0] = m
    return out.view(np.float64)[0]


@njit(cache=True, nogil=True)
def _part_extremes(bits, n, flip, shift):
    """Keys of the max and min of the even and odd entries of ``bits`` (an integer view of
    interleaved floats): the bit pattern, all but the sign bit flipped for negative numbers,
    orders like the float (integer min/max reductions vectorise, float ones do not)."""
    hr = hi = np.int64(-(2 ** 62)) * 2
    lr = li = -(hr + 1)
    for k in range(n):
        a = np.int64(bits[2 * k])
        b = np.int64(bits[2 * k + 1])
        ka = a ^ ((a >> shift) & flip)
        kb = b ^ ((b >> shift) & flip)
        hr = max(hr, ka)
        lr = min(lr, ka)
        hi = max(hi, kb)
        li = min(li, kb)
    return hr, lr, hi, li


@njit(cache=True, nogil=True)
def _from_key(key, wide):
    """The float of a key of :func:`_part_extremes` (float64 if ``wide``, else float32)."""
    if wide:
        out = np.empty(1, np.int64)
        out[0] = key ^ ((key >> 63) & np.int64(0x7FFFFFFFFFFFFFFF))
        return out.view(np.float64)[0]
    small = np.empty(1, np.int32)
    small[0] = np.int32(key ^ ((key >> 63) & np.int64(0x7FFFFFFF)))
    return np.float64(small.view(np.float32)[0])


@njit(cache=True, nogil=True)
def _extremes(probe, power_f, scratch, n):
    """max |V|^2, max |F|^2, extremes of Re V and Im V, max |d|F|^2| (finite data only)."""
    wide = probe.itemsize == 16
    if wide:
        keys = _part_extremes(probe.view(np.float64).view(np.int64), n, np.int64(0x7FFFFFFFFFFFFFFF), 63)
    else:
        keys = _part_extremes(probe.view(np.float32).view(np.int32), n, np.int64(0x7FFFFFFF), 63)
    for k in range(n):
        v = probe[k]
        scratch[k] = v.real * v.real + v.imag * v.imag
    pv = _max_bits(scratch[:n])
    pf = _max_bits(power_f[:n])
    scratch[0] = 0.0
    for k in range(1, n):
        scratch[k] = abs(power_f[k] - power_f[k - 1])
    rise = _max_bits(scratch[:n])
    return (pv, pf, _from_key(keys[0], wide), _from_key(keys[1], wide), _from_key(keys[2], wide),
            _from_key(keys[3], wide), rise)


@njit(cache=True, nogil=True)
def _longest_run(x, value, clip_run):
    """Does ``value`` occur ``clip_run`` times in a row in ``x``? (only called when it occurs
    that often at all, which noisy data almost never do)."""
    run = 0
    for k in range(x.shape[0]):
        run = run + 1 if x[k] == value else 0
        if run >= clip_run:
            return True
    return False


@njit(cache=True, nogil=True)
def _clipped(probe, hi_re, lo_re, hi_im, lo_im, clip_run):
    n = probe.shape[0]
    c0 = c1 = c2 = c3 = 0
    for k in range(n):
        v = probe[k]
        c0 += v.real == hi_re
        c1 += v.real == lo_re
        c2 += v.imag == hi_im
        c3 += v.imag == lo_im
    # a zero extreme is not a saturation
    for count, value, part in ((c0, hi_re, 0), (c1, lo_re, 0), (c2, hi_im, 1), (c3, lo_im, 1)):
        if count >= clip_run and value != 0.0:
            if _longest_run(probe.real if part == 0 else probe.imag, value, clip_run):
                return True
    return False


def _scan(probe, forward, clip_run, n_runs):
    batch, n = probe.shape
    finite = np.ones(batch, np.bool_)
    clipped = np.zeros(batch, np.bool_)
    peak_v = np.zeros(batch)
    peak_f = np.zeros(batch)
    start = np.zeros(batch, np.int64)
    stop = np.full(batch, n, np.int64)
    for_runs(_scan_run, batch, n_runs, probe, forward, int(clip_run), finite, clipped, peak_v, peak_f, start, stop)
    return finite, clipped, np.sqrt(peak_v), np.sqrt(peak_f), start, stop


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _scan_run(lo, hi, probe, forward, clip_run, finite, clipped, peak_v, peak_f, start, stop):
    n = probe.shape[1]
    power_f = np.empty(n)
    scratch = np.empty(n)
    for b in range(lo, hi):
        v_row = probe[b]
        f_row = forward[b]
        check = 0.0
        for k in range(n):
            v = v_row[k]
            f = f_row[k]
            check += v.real + v.imag + f.real + f.imag
            power_f[k] = f.real * f.real + f.imag * f.imag
        if not (check - check == 0.0):  # a NaN or Inf somewhere (the sum carries it)
            finite[b] = False
            continue
        pv, pf, hi_re, lo_re, hi_im, lo_im, rise = _extremes(v_row, power_f, scratch, n)
        peak_v[b] = pv
        peak_f[b] = pf
        # runs at the extremes (ADC saturation)
        clipped[b] = _clipped(v_row, hi_re, lo_re, hi_im, lo_im, clip_run)
        # RF window: the first strong rise and the last strong fall of |F| (a fill/flattop
        # step is a fall too, but not the last one)
        # (|F| steps; (a - b)^2 <= |a^2 - b^2| for a, b >= 0, so a power step of at most big^2
        # cannot hide an amplitude step above big: the square roots are taken only past that)
        big = 0.3 * np.sqrt(rise)
        big2 = big * big
        first = -1
        for k in range(1, n):
            if power_f[k] - power_f[k - 1] > big2 and np.sqrt(power_f[k]) - np.sqrt(power_f[k - 1]) > big:
                first = k
                break
        last = -1
        for k in range(n - 1, 0, -1):
            if power_f[k - 1] - power_f[k] > big2 and np.sqrt(power_f[k - 1]) - np.sqrt(power_f[k]) > big:
                last = k
                break
        start[b] = 0 if (first < 0 or power_f[0] > 0.09 * pf) else first
        stop[b] = last if last > start[b] else n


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
    flat_probe = np.ascontiguousarray(probe.reshape(-1, n))
    out = _scan(flat_probe, np.ascontiguousarray(forward.reshape(-1, n)), int(clip_run), runs(flat_probe.shape[0]))
    return tuple(x.reshape(shape) for x in out)


def pulse_status(probe, forward, *, min_field=0.5, min_forward=0.05, clip_run=4, scan=None):
    """Status string per pulse and cavity, shape ``probe.shape[:-1]``."""
    finite, clipped, peak_v, peak_f, _, _ = scan_pulses(probe, forward, clip_run=clip_run) if scan is None else scan
    status = np.full(finite.shape, STATUS_OK, dtype="<U7")
    status[(peak_v < min_field) | (peak_f < min_forward)] = STATUS_NO_RF
    status[clipped & (peak_v >= min_field)] = STATUS_INVALID
    status[~finite] = STATUS_INVALID
    return status
