"""Compiled kernel of the inverse cavity equation: intra-pulse ``w12(t)``, ``dw(t)`` of one waveform.

The trace at sample ``k`` uses the window ``[k - half, k - half + window)`` (``half = window // 2``)
and the difference quotient ``(V[k - half + window] - V[k - half]) / (window Ts)`` (see
:mod:`socc.sysid.physics`). Which samples count is decided against the peak of the windowed
field on the grid ``k = half + 4 g``, whatever the trace stride, so a full trace and a strided
one select the same samples. That grid is read in blocks (:mod:`socc.sysid._energy_fit`); a
stride that is a multiple of 4 takes its window means from it too, other strides from running
sums over every sample.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._energy_fit import block_layout, block_sums, window_means

PEAK_STRIDE = 4


@njit(cache=True, nogil=True)
def trace_scratch(n_samples, window):
    """Scratch arrays for :func:`trace_row` on waveforms of ``n_samples`` (allocate once per run)."""
    _, _, _, n_grid, n_blocks = block_layout(n_samples, window, PEAK_STRIDE)
    return np.empty((7, max(n_blocks, 1))), np.empty((6, max(n_grid, 1)))


@njit(cache=True, nogil=True, fastmath={"nnan", "ninf", "nsz", "contract"})
def _pole(n_re, n_im, vm_re, vm_im, sample_time):
    """``lambda`` (rad/s) from ``p = (D - g Fbar) / Vm``, ``Vm`` the midpoint window mean:
    ``p = (2/Ts) tanh(lambda Ts/2)``, so ``lambda = p (1 + (p Ts)^2 / 12)`` to 1e-13 relative."""
    r = 1.0 / (vm_re * vm_re + vm_im * vm_im)
    p_re = (n_re * vm_re + n_im * vm_im) * r
    p_im = (n_im * vm_re - n_re * vm_im) * r
    c = sample_time * sample_time / 12.0
    q_re = 1.0 + (p_re * p_re - p_im * p_im) * c
    q_im = 2.0 * p_re * p_im * c
    return p_re * q_re - p_im * q_im, p_re * q_im + p_im * q_re


@njit(cache=True, nogil=True, fastmath={"nnan", "ninf", "nsz", "contract"})
def trace_row(probe, forward, sample_time, window, threshold, g, w12, dw, stride, blk, grid, beam, h, has_beam):
    """Fill ``w12[k]``, ``dw[k]`` (rad/s) of one waveform on the samples ``k = half + stride i``
    whose windowed field exceeds ``threshold`` of its peak; other samples are left untouched
    (callers pre-fill NaN). ``blk``, ``grid``: scratch from :func:`trace_scratch`. With
    ``has_beam``, the known beam term ``h I`` (``beam`` the current, mA) is part of the cavity
    equation ``dV/dt = lambda V + g F - h I``."""
    n = probe.shape[0]
    half = window // 2
    bs, wb, step, n_grid, n_blocks = block_layout(n, window, PEAK_STRIDE)
    if n_grid < 1:
        return
    inv_w = 1.0 / window
    block_sums(probe, forward, bs, n_blocks, blk, beam, has_beam)
    peak2 = window_means(blk, wb, step, n_grid, inv_w, grid, has_beam)
    if not peak2 > 0:
        return
    limit2 = threshold * threshold * peak2
    scale = 1.0 / (window * sample_time)
    half_w = 0.5 / window  # D Ts / 2 = (V[k - half + window] - V[k - half]) / (2 window)
    g_re, g_im = g.real, g.imag
    if stride % PEAK_STRIDE == 0:
        for gi in range(0, n_grid, stride // PEAK_STRIDE):
            vbar2 = grid[4, gi]
            if vbar2 > limit2:
                fb_re, fb_im = grid[2, gi], grid[3, gi]
                i = gi * step
                dv_re, dv_im = blk[4, i + wb] - blk[4, i], blk[5, i + wb] - blk[5, i]
                # D - g Fbar, and the midpoint mean Vbar + D Ts / 2
                n_re = dv_re * scale - (g_re * fb_re - g_im * fb_im)
                n_im = dv_im * scale - (g_re * fb_im + g_im * fb_re)
                if has_beam:
                    n_re += h.real * grid[5, gi]
                    n_im += h.imag * grid[5, gi]
                lam_re, lam_im = _pole(n_re, n_im, grid[0, gi] + dv_re * half_w, grid[1, gi] + dv_im * half_w,
                                       sample_time)
                k = half + PEAK_STRIDE * gi
                w12[k] = -lam_re
                dw[k] = lam_im
        return
    # running sums over every sample (reals: compiled complex products carry NaN/Inf special
    # cases that cost more than the arithmetic)
    sv_re = sv_im = sf_re = sf_im = sb = 0.0
    for j in range(window):
        sv_re += probe[j].real
        sv_im += probe[j].imag
        sf_re += forward[j].real
        sf_im += forward[j].imag
        if has_beam:
            sb += beam[j]
    g_re, g_im = g_re * inv_w, g_im * inv_w
    hb_re, hb_im = h.real * inv_w, h.imag * inv_w
    phase = 0  # (k - half) % stride without a division per sample
    # window [k - half, k - half + window); its difference sample k - half + window <= n - 1
    for k in range(half, n - window + half):
        first, last = k - half, k - half + window
        new_v, old_v = probe[last], probe[first]
        dv_re, dv_im = new_v.real - old_v.real, new_v.imag - old_v.imag
        if phase == 0:
            vb_re, vb_im = sv_re * inv_w, sv_im * inv_w
            vbar2 = vb_re * vb_re + vb_im * vb_im
            if vbar2 > limit2:
                n_re = dv_re * scale - (g_re * sf_re - g_im * sf_im)
                n_im = dv_im * scale - (g_re * sf_im + g_im * sf_re)
                if has_beam:
                    n_re += hb_re * sb
                    n_im += hb_im * sb
                lam_re, lam_im = _pole(n_re, n_im, vb_re + dv_re * half_w, vb_im + dv_im * half_w, sample_time)
                w12[k] = -lam_re
                dw[k] = lam_im
        phase = phase + 1 if phase + 1 < stride else 0
        sv_re += dv_re
        sv_im += dv_im
        new_f, old_f = forward[last], forward[first]
        sf_re += new_f.real - old_f.real
        sf_im += new_f.imag - old_f.imag
        if has_beam:
            sb += beam[last] - beam[first]
