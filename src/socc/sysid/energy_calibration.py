"""Forward/reflected calibration from the cavity's stored-energy dynamics.

The method of Bellandi et al., "Calibration of superconducting radio-frequency cavity forward
and reflected channels based on stored energy dynamics" (2024; DESY's ``srf_abcd_calibration``,
whose GPL code was read for the method, not copied): the four complex coefficients of
``F = a Fm + b Rm``, ``R = c Fm + d Rm`` are fitted jointly, by nonlinear least squares, to

1. the probe being the sum of the waves: ``V = F + R``;
2. the energy balance of the cavity equation ``dV/dt = -(w12 - j dw) V + 2 w12ext F``, which
   does not involve the detuning: ``2 Re(V* F) = d|V|^2/dt / (2 w12ext) + (w12 / w12ext) |V|^2``;
3. the power balance ``|F|^2 - |R|^2 = d|V|^2/dt / (2 w12ext) + (w12 / w12ext - 1) |V|^2``
   (forward minus reflected power is what the cavity stores and dissipates);
4. no forward wave in the decay: ``a Fm + b Rm = 0``.

``w12`` comes from the probe's decay, ``w12ext`` is given (Qext) or taken equal to it
(``Q0 >> Qext``). The derivative of ``|V|^2`` is a Savitzky-Golay derivative (order 3) over
``guard + 1`` samples, and ``guard`` samples around every switching of the drive (RF on, end of
the fill, RF off) are left out, where that derivative and the channels' different filters
disagree. Equations 2 and 3 are scaled by ``1 / max|V|`` as in the paper. The fit is a batched
Gauss-Newton from the linear calibration (:func:`socc.sysid.calibrate` with ``method="linear"``)
with the analytic Jacobian; a waveform whose iteration does not settle keeps the linear result
and is flagged (``converged`` False).

On the real FLASH 2008 pulse it takes socc's ``physics`` estimate of the half bandwidth to within
2.2-2.9 Hz of the decay fit on average, every cavity within 6 Hz (docs/validation.md), where the
linear calibration leaves 9.5 Hz and up to 41 Hz.
"""

from __future__ import annotations

import numpy as np

__all__ = ["energy_refine"]


def _switching(forward, on, guard):
    """Samples within ``guard`` of a switching of the drive: the edges of ``on`` and every step
    of ``|Fm|`` larger than 30 % of the largest (the end of the fill)."""
    amplitude = np.abs(forward)
    step = np.abs(np.diff(amplitude, axis=-1, prepend=amplitude[..., :1]))
    edges = step > 0.3 * np.max(step, axis=-1, keepdims=True)
    edges |= np.diff(on.astype(np.int8), axis=-1, prepend=on[..., :1].astype(np.int8)) != 0
    kernel = np.ones(2 * guard + 1)
    near = np.apply_along_axis(lambda e: np.convolve(e, kernel, mode="same") > 0, -1, edges.astype(float))
    return near


def energy_refine(probe, forward, reflected, sample_time, coefficients, on, decay, decay_rate,
                  external_half_bandwidth=None, *, guard=30, iterations=30, tolerance=1e-6):
    """Refine calibration coefficients ``(a, b, c, d)`` (each (batch,)) by the stored-energy fit.

    ``probe``, ``forward``, ``reflected``: (batch, n) complex; ``on``/``decay``: masks (batch, n);
    ``decay_rate``: the probe's decay half bandwidth, rad/s (batch,). The Gauss-Newton steps
    shrink linearly (the residuals are not small: a real channel is not exactly linear), so the
    iteration stops when a step is below ``tolerance`` of the coefficients (1e-6: a few mHz of
    half bandwidth). Returns ``(a, b, c, d, converged)``.
    """
    from scipy.signal import savgol_filter

    v, fm, rm = (np.asarray(x, np.complex128) for x in (probe, forward, reflected))
    batch, n = v.shape
    w12 = np.asarray(decay_rate, float).reshape(batch)
    ext = w12 if external_half_bandwidth is None else np.broadcast_to(
        np.asarray(external_half_bandwidth, float), (batch,)).astype(float)
    window = guard + 1 - guard % 2
    window = max(window, 5)
    power = np.abs(v) ** 2
    derivative = savgol_filter(np.nan_to_num(power), window, 3, deriv=1, delta=sample_time, axis=-1)
    keep = np.isfinite(v) & np.isfinite(fm) & np.isfinite(rm) & ~_switching(fm, on, guard)
    pulse = keep & (on | decay)      # equations 1-3 hold over the whole pulse, decay included
    tail = keep & decay
    scale = 1.0 / np.maximum(np.max(np.where(np.isfinite(power), np.sqrt(power), 0.0), axis=-1), 1e-300)
    with np.errstate(all="ignore"):
        stored = derivative / (2 * ext[:, None])
        energy = stored + (w12 / ext)[:, None] * power          # = 2 Re(V* F)
        balance = energy - power                                 # = |F|^2 - |R|^2
    a, b, c, d = (np.array(x, np.complex128).reshape(batch) for x in coefficients)
    theta = np.stack([a.real, a.imag, b.real, b.imag, c.real, c.imag, d.real, d.imag], axis=-1)
    start = theta.copy()
    converged = np.zeros(batch, bool)
    vz, fz, rz = (np.where(keep, x, 0.0) for x in (v, fm, rm))
    wp, wt = pulse.astype(float), tail.astype(float)
    s = scale[:, None]
    for _ in range(iterations):
        a = theta[:, 0] + 1j * theta[:, 1]
        b = theta[:, 2] + 1j * theta[:, 3]
        c = theta[:, 4] + 1j * theta[:, 5]
        d = theta[:, 6] + 1j * theta[:, 7]
        f = a[:, None] * fz + b[:, None] * rz
        r = c[:, None] * fz + d[:, None] * rz
        res_sum = f + r - vz
        res_energy = (2 * np.real(np.conj(vz) * f) - np.nan_to_num(energy)) * s
        res_power = (np.abs(f) ** 2 - np.abs(r) ** 2 - np.nan_to_num(balance)) * s
        res_decay = f
        # Jacobian columns for theta = (a.re, a.im, b.re, b.im, c.re, c.im, d.re, d.im)
        basis_f = [fz, 1j * fz, rz, 1j * rz]              # d f / d (a.re, a.im, b.re, b.im)
        rows_sum = basis_f + basis_f                                  # d (f + r) / d theta
        jac = []
        for k in range(8):
            dsum = rows_sum[k]
            df = basis_f[k] if k < 4 else 0.0 * fz
            dr = 0.0 * fz if k < 4 else basis_f[k - 4]
            de = 2 * np.real(np.conj(vz) * df) * s
            dp = 2 * (np.real(np.conj(f) * df) - np.real(np.conj(r) * dr)) * s
            jac.append(np.concatenate([dsum.real * wp, dsum.imag * wp, de * wp, dp * wp, df.real * wt, df.imag * wt],
                                      axis=-1))
        jac = np.stack(jac, axis=-1)                                 # (batch, rows, 8)
        res = np.concatenate([res_sum.real * wp, res_sum.imag * wp, res_energy * wp, res_power * wp,
                              res_decay.real * wt, res_decay.imag * wt], axis=-1)
        transposed = np.swapaxes(jac, -1, -2)
        normal = transposed @ jac
        right = (transposed @ res[..., None])[..., 0]
        step = np.full_like(theta, np.nan)
        for i in range(batch):
            if np.all(np.isfinite(normal[i])) and np.all(np.isfinite(right[i])):
                step[i] = np.linalg.lstsq(normal[i], right[i], rcond=1e-12)[0]
        ok = np.all(np.isfinite(step), axis=-1)
        theta[ok] -= step[ok]
        size = np.linalg.norm(np.where(ok[:, None], step, 0.0), axis=-1) / np.maximum(np.linalg.norm(theta, axis=-1),
                                                                                        1e-300)
        converged = ok & (size < tolerance)
        if np.all(converged | ~ok):
            break
    bad = ~converged | ~np.all(np.isfinite(theta), axis=-1)
    theta[bad] = start[bad]
    a = theta[:, 0] + 1j * theta[:, 1]
    b = theta[:, 2] + 1j * theta[:, 3]
    c = theta[:, 4] + 1j * theta[:, 5]
    d = theta[:, 6] + 1j * theta[:, 7]
    return a, b, c, d, ~bad
