"""Compiled kernel of :func:`socc.sysid.physics_fit`: the energy-balance least squares per pulse.

Each waveform is read once, in three passes that the compiler can pipeline or vectorise
(a single pass with running window sums is bound by the latency of their additions):

1. sums over blocks of ``bs`` samples (``bs`` the largest number dividing both the window and
   the stride, so every window and every grid step is a whole number of blocks) and the first
   probe sample of each block;
2. the window means on the stride grid, from running sums over blocks, and their peak;
3. the normal equations of the trapezoidal energy balance (midpoint means, see
   :mod:`socc.sysid.physics`) over the grid points above threshold, as a masked reduction.

The window at grid point ``g`` spans samples ``[g stride, g stride + window)``; its difference
quotient uses samples ``g stride + window`` and ``g stride`` (the first samples of blocks
``g step + wb`` and ``g step``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._threads import for_runs


@njit(cache=True, nogil=True)
def _solve3(xx, xy):
    """Solve the symmetric 3x3 system with column scaling (Cramer); NaN if singular."""
    sc = np.empty(3)
    for i in range(3):
        sc[i] = math.sqrt(xx[i, i]) if xx[i, i] > 0 else 1.0
    m = np.empty((3, 3))
    r = np.empty(3)
    for i in range(3):
        r[i] = xy[i] / sc[i]
        for j in range(3):
            m[i, j] = xx[i, j] / (sc[i] * sc[j])
        # a tiny ridge keeps an unexcited unknown (Im g when V and F stay in phase) at zero
        m[i, i] += 1e-10
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0]
    c02 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    det = m[0, 0] * c00 - m[0, 1] * c01 + m[0, 2] * c02
    sol = np.full(3, np.nan)
    if not abs(det) > 1e-12:
        return sol
    sol[0] = (r[0] * c00 - m[0, 1] * (r[1] * m[2, 2] - m[1, 2] * r[2]) + m[0, 2] * (r[1] * m[2, 1] - m[1, 1] * r[2])) / det
    sol[1] = (m[0, 0] * (r[1] * m[2, 2] - m[1, 2] * r[2]) - r[0] * c01 + m[0, 2] * (m[1, 0] * r[2] - r[1] * m[2, 0])) / det
    sol[2] = (m[0, 0] * (m[1, 1] * r[2] - r[1] * m[2, 1]) - m[0, 1] * (m[1, 0] * r[2] - r[1] * m[2, 0]) + r[0] * c02) / det
    for i in range(3):
        sol[i] /= sc[i]
    return sol


def _fit_kernel(probe, forward, sample_time, window, threshold, stride, n_runs, beam, beam_gain, has_beam):
    # probe, forward: (batch, n_samples) complex; beam (batch, n_samples) float and beam_gain
    # (batch,) complex when has_beam, else (1, 1) and (1,) placeholders. Per entry: -Re p, Re g,
    # Im g, Im p (p the trapezoidal pole (2/Ts) tanh(lambda Ts/2), mapped back by physics_fit),
    # samples used, rms residual of the energy equation.
    batch = probe.shape[0]
    out = np.full((batch, 6), np.nan)
    for_runs(_fit_run, batch, n_runs, probe, forward, float(sample_time), int(window), float(threshold), int(stride), out,
             beam, beam_gain, bool(has_beam))
    return out


@njit(cache=True, nogil=True)
def block_layout(n_samples, window, stride):
    """Blocks for windows of ``window`` samples on a grid of step ``stride``: block size ``bs``
    (the largest dividing both), window and step in blocks, the number of grid points (windows
    ``[g stride, g stride + window)`` whose difference sample ``g stride + window`` exists) and the
    number of blocks read (the last one for its first sample only)."""
    bs = stride
    while window % bs != 0 or stride % bs != 0:
        bs -= 1
    n_grid = (n_samples - 1 - window) // stride + 1 if n_samples > window else 0
    n_blocks = ((n_grid - 1) * stride + window) // bs + 1 if n_grid > 0 else 0
    return bs, window // bs, stride // bs, n_grid, n_blocks


@njit(cache=True, nogil=True)
def block_sums(row_p, row_f, bs, n_blocks, blk, row_b, has_beam):
    """Rows 0-3 of ``blk``: sums of Re/Im probe and forward over each block of ``bs`` samples but
    the last (only its first sample is needed, and it may be partial); rows 4-5: each block's
    first probe sample; with ``has_beam``, row 6: sums of the beam current ``row_b``."""
    if bs == 4:
        for i in range(n_blocks - 1):
            o = 4 * i
            p0, p1, p2, p3 = row_p[o], row_p[o + 1], row_p[o + 2], row_p[o + 3]
            f0, f1, f2, f3 = row_f[o], row_f[o + 1], row_f[o + 2], row_f[o + 3]
            # pairwise: four short chains the processor overlaps, not one long one
            blk[0, i] = (np.float64(p0.real) + p1.real) + (np.float64(p2.real) + p3.real)
            blk[1, i] = (np.float64(p0.imag) + p1.imag) + (np.float64(p2.imag) + p3.imag)
            blk[2, i] = (np.float64(f0.real) + f1.real) + (np.float64(f2.real) + f3.real)
            blk[3, i] = (np.float64(f0.imag) + f1.imag) + (np.float64(f2.imag) + f3.imag)
    else:
        for i in range(n_blocks - 1):
            o = bs * i
            a0 = a1 = a2 = a3 = 0.0
            for j in range(bs):
                v, f = row_p[o + j], row_f[o + j]
                a0 += v.real
                a1 += v.imag
                a2 += f.real
                a3 += f.imag
            blk[0, i], blk[1, i], blk[2, i], blk[3, i] = a0, a1, a2, a3
    for i in range(n_blocks):
        blk[4, i], blk[5, i] = row_p[bs * i].real, row_p[bs * i].imag
    if has_beam:
        for i in range(n_blocks - 1):
            acc = 0.0
            for j in range(bs * i, bs * i + bs):
                acc += row_b[j]
            blk[6, i] = acc


@njit(cache=True, nogil=True)
def window_means(blk, wb, step, n_grid, inv_w, grid, has_beam):
    """Rows 0-3 of ``grid``: window means of Re/Im probe and forward at each grid point, from
    running sums over the blocks; row 4: ``|probe mean|^2``; with ``has_beam``, row 5: the
    window mean of the beam current. Returns the peak of row 4."""
    s0 = s1 = s2 = s3 = s6 = 0.0
    for i in range(wb):
        s0 += blk[0, i]
        s1 += blk[1, i]
        s2 += blk[2, i]
        s3 += blk[3, i]
        if has_beam:
            s6 += blk[6, i]
    peak = 0.0
    for g in range(n_grid):
        v_re, v_im = s0 * inv_w, s1 * inv_w
        grid[0, g], grid[1, g] = v_re, v_im
        grid[2, g], grid[3, g] = s2 * inv_w, s3 * inv_w
        a = v_re * v_re + v_im * v_im
        grid[4, g] = a
        if has_beam:
            grid[5, g] = s6 * inv_w
        peak = max(peak, a)
        i0 = g * step
        if g + 1 < n_grid:
            for j in range(step):
                s0 += blk[0, i0 + wb + j] - blk[0, i0 + j]
                s1 += blk[1, i0 + wb + j] - blk[1, i0 + j]
                s2 += blk[2, i0 + wb + j] - blk[2, i0 + j]
                s3 += blk[3, i0 + wb + j] - blk[3, i0 + j]
                if has_beam:
                    s6 += blk[6, i0 + wb + j] - blk[6, i0 + j]
    return peak


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "nsz", "arcp"})
def _normal_sums(blk, grid, wb, step, n_grid, scale, half_step, limit, acc, h_re, h_im, has_beam):
    """Normal equations of ``Re(Vm* D) = -w12 |Vm|^2 + Re(g Vm* Fbar)`` over the grid points
    whose ``|Vbar|^2`` exceeds ``limit``, with the midpoint mean ``Vm = Vbar + D Ts / 2``
    (``half_step = Ts / 2``), into ``acc``. With ``has_beam`` the known beam term of the cavity
    equation, ``h`` times the window mean of the current, is added to ``D`` (``dV/dt = lambda V +
    g F - h I``), not to the midpoint mean."""
    s00 = s01 = s02 = s11 = s12 = s22 = 0.0
    t0 = t1 = t2 = 0.0
    s_imd = s_vf_re = s_vf_im = s_vv = s_yy = used = 0.0
    for g in range(n_grid):
        m = 1.0 if grid[4, g] > limit else 0.0
        f_re, f_im = grid[2, g], grid[3, g]
        i = g * step
        d_re = (blk[4, i + wb] - blk[4, i]) * scale
        d_im = (blk[5, i + wb] - blk[5, i]) * scale
        v_re = (grid[0, g] + d_re * half_step) * m
        v_im = (grid[1, g] + d_im * half_step) * m
        if has_beam:
            d_re += h_re * grid[5, g]
            d_im += h_im * grid[5, g]
        am = v_re * v_re + v_im * v_im
        cvf_re = v_re * f_re + v_im * f_im
        cvf_im = v_re * f_im - v_im * f_re
        cvd_re = v_re * d_re + v_im * d_im
        cvd_im = v_re * d_im - v_im * d_re
        s00 += am * am
        s01 -= am * cvf_re
        s02 += am * cvf_im
        s11 += cvf_re * cvf_re
        s12 -= cvf_re * cvf_im
        s22 += cvf_im * cvf_im
        t0 -= am * cvd_re
        t1 += cvf_re * cvd_re
        t2 -= cvf_im * cvd_re
        s_yy += cvd_re * cvd_re
        s_imd += cvd_im
        s_vf_re += cvf_re
        s_vf_im += cvf_im
        s_vv += am
        used += m
    acc[0], acc[1], acc[2], acc[3], acc[4], acc[5] = s00, s01, s02, s11, s12, s22
    acc[6], acc[7], acc[8], acc[9] = t0, t1, t2, s_yy
    acc[10], acc[11], acc[12], acc[13], acc[14] = s_imd, s_vf_re, s_vf_im, s_vv, used


@njit(cache=True, nogil=True)
def _fit_run(lo, hi, probe, forward, sample_time, window, threshold, stride, out, beam, beam_gain, has_beam):
    bs, wb, step, n_grid, n_blocks = block_layout(probe.shape[1], window, stride)
    blk = np.empty((7, n_blocks))
    grid = np.empty((6, max(n_grid, 0)))
    acc = np.empty(15)
    xx = np.empty((3, 3))
    xy = np.empty(3)
    scale = 1.0 / (window * sample_time)
    inv_w = 1.0 / window
    for b in range(lo, hi):
        if n_grid < 8:
            continue
        row_b = beam[b if has_beam else 0]
        h = beam_gain[b if has_beam else 0]
        block_sums(probe[b], forward[b], bs, n_blocks, blk, row_b, has_beam)
        peak = window_means(blk, wb, step, n_grid, inv_w, grid, has_beam)
        if not (peak > 0.0 and peak < np.inf):
            continue
        _normal_sums(blk, grid, wb, step, n_grid, scale, 0.5 * sample_time, threshold * threshold * peak, acc,
                     h.real, h.imag, has_beam)
        used = acc[14]
        if used < 8:
            continue
        xx[0, 0], xx[0, 1], xx[0, 2] = acc[0], acc[1], acc[2]
        xx[1, 0], xx[1, 1], xx[1, 2] = acc[1], acc[3], acc[4]
        xx[2, 0], xx[2, 1], xx[2, 2] = acc[2], acc[4], acc[5]
        xy[0], xy[1], xy[2] = acc[6], acc[7], acc[8]
        sol = _solve3(xx, xy)
        if not np.isfinite(sol[0]):
            continue
        g_ = complex(sol[1], sol[2])
        resid = acc[9] - 2 * (sol[0] * xy[0] + sol[1] * xy[1] + sol[2] * xy[2])
        for i in range(3):
            for j in range(3):
                resid += sol[i] * xx[i, j] * sol[j]
        out[b, 0], out[b, 1], out[b, 2] = sol[0], sol[1], sol[2]
        out[b, 3] = (acc[10] - (g_ * complex(acc[11], acc[12])).imag) / acc[13]
        out[b, 4] = used
        out[b, 5] = math.sqrt(max(resid, 0.0) / used)
