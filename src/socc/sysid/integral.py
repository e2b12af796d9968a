"""The energy balance in integral form: half bandwidth and detuning without a derivative.

The exact zero-order-hold step of ``dV/dt = (-w12 + j dw) V + g F - h I`` is, to
``(lambda Ts)^2 / 12`` relative, the trapezoidal relation (``socc.sysid.physics``)
``V[j+1] - V[j] = Ts lambda Vm[j] + Ts (g F[j] - h I[j])``, ``Vm[j] = (V[j] + V[j+1]) / 2``.
Multiplied by ``conj(Vm[j])``, its real part is exactly the energy step::

    (|V[j+1]|^2 - |V[j]|^2) / 2 = -w12 Ts |Vm[j]|^2 + Ts Re(Vm[j]* (g F[j] - h I[j]))

(no detuning in it), and its imaginary part, divided by ``|Vm[j]|^2``, the phase step
``dphi[j] = dw Ts + Ts Im(Vm[j]* (g F[j] - h I[j])) / |Vm[j]|^2``. Summed from the first usable
sample ``a`` (``|V|`` above ``threshold`` of its peak, from the RF start to the last such sample
of the decay)::

    |V[k]|^2 - P[k] = |V[a]|^2 - 2 w12 Q[k],     Q[k] = Ts sum |Vm|^2,  P[k] = 2 Ts sum Re(Vm* (gF - hI))
    phi[k] - R[k]   = phi[a]   + dw (t[k] - t[a]),  R[k] = Ts sum Im(Vm* (gF - hI)) / |Vm|^2

Both are straight lines fitted by weighted least squares over every usable sample (weights
``1 / |V[k]|^2`` and ``|V[k]|^2``: the variances of ``|V[k]|^2`` and of ``phi[k]`` from probe
noise), so the probe noise enters through the whole pulse rather than through a derivative, and
the offsets ``|V[a]|^2``, ``phi[a]`` are fitted, not read from one noisy sample. ``w12`` is the
pulse's energy-weighted mean half bandwidth and ``dw`` its power-weighted mean detuning
(a Lorentz-force swing within the pulse does not bias ``w12``: the detuning is not in the energy
equation).

The drive gain ``g`` is *known*: learnt from the nominal reference (the median of
:func:`socc.sysid.physics_fit`'s ``drive_gain`` over its pulses). A pulse's own fit would let
``g`` absorb part of a quench; a known ``g`` puts all of it in ``w12``. A change of the coupling
(Qext) after the reference moves ``w12`` by ``w12 dg/g``: the detector's reference follows it
(``Detector.update``). docs/methods.md gives the noise floor (Cramer-Rao) and the measured spread.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .physics import _beam_arrays, _per_waveform, _waveforms

__all__ = ["integral_fit"]


@njit(cache=True, nogil=True, fastmath={"contract"})
def _integral_kernel(probe, forward, gain, current, beam_gain, has_beam, threshold, ts, w12, dw, used, residual):
    batch, n = probe.shape
    for b in range(batch):
        v, f = probe[b], forward[b]
        g_re, g_im = gain[b].real, gain[b].imag
        brow = b if current.shape[0] > 1 else 0
        h_re, h_im = beam_gain[b if beam_gain.shape[0] > 1 else 0].real, beam_gain[b if beam_gain.shape[0] > 1 else 0].imag
        peak = 0.0
        for k in range(n):
            p = v[k].real * v[k].real + v[k].imag * v[k].imag
            if p > peak:
                peak = p
        level = threshold * threshold * peak
        first, last = -1, -1
        for k in range(n):
            p = v[k].real * v[k].real + v[k].imag * v[k].imag
            if p > level:
                if first < 0:
                    first = k
                last = k
        if first < 0 or last - first < 8 or not np.isfinite(peak) or peak <= 0.0:
            w12[b] = np.nan
            dw[b] = np.nan
            used[b] = 0
            residual[b] = np.nan
            continue
        # weighted sums of the two straight lines
        s0 = sx = sy = sxx = sxy = syy = 0.0      # energy: x = Q, y = |V|^2 - P, weight 1/|V|^2
        t0 = tx = ty = txx = txy = 0.0            # phase: x = t, y = phi - R, weight |V|^2
        q = pp = r = phi = 0.0
        floor = 1e-6 * peak
        for k in range(first, last + 1):
            p = v[k].real * v[k].real + v[k].imag * v[k].imag
            y = p - pp
            wgt = 1.0 / max(p, floor)
            s0 += wgt
            sx += wgt * q
            sy += wgt * y
            sxx += wgt * q * q
            sxy += wgt * q * y
            syy += wgt * y * y
            x = (k - first) * ts
            z = phi - r
            t0 += p
            tx += p * x
            ty += p * z
            txx += p * x * x
            txy += p * x * z
            if k == last:
                break
            # the step k -> k+1
            m_re = 0.5 * (v[k].real + v[k + 1].real)
            m_im = 0.5 * (v[k].imag + v[k + 1].imag)
            d_re = g_re * f[k].real - g_im * f[k].imag
            d_im = g_re * f[k].imag + g_im * f[k].real
            if has_beam:
                i_b = current[brow, k]
                d_re -= h_re * i_b
                d_im -= h_im * i_b
            m2 = m_re * m_re + m_im * m_im
            q += ts * m2
            pp += 2.0 * ts * (m_re * d_re + m_im * d_im)
            if m2 > 0.0:
                r += ts * (m_re * d_im - m_im * d_re) / m2
            # the phase step, V[k]* V[k+1]
            c_re = v[k].real * v[k + 1].real + v[k].imag * v[k + 1].imag
            c_im = v[k].real * v[k + 1].imag - v[k].imag * v[k + 1].real
            if c_re > 0.0 and abs(c_im) < 1e-2 * c_re:   # a small step: its series (to 2e-11 rad)
                ratio = c_im / c_re
                phi += ratio * (1.0 - ratio * ratio * (1.0 / 3.0 - ratio * ratio * 0.2))
            else:
                phi += np.arctan2(c_im, c_re)
        denominator = s0 * sxx - sx * sx
        tden = t0 * txx - tx * tx
        if denominator <= 0.0 or tden <= 0.0:
            w12[b] = np.nan
            dw[b] = np.nan
            used[b] = 0
            residual[b] = np.nan
            continue
        slope = (s0 * sxy - sx * sy) / denominator
        intercept = (sy - slope * sx) / s0
        w12[b] = -0.5 * slope
        dw[b] = (t0 * txy - tx * ty) / tden
        used[b] = last - first + 1
        # weighted rms of the energy line's residual, relative to the peak energy
        chi2 = syy - 2 * intercept * sy - 2 * slope * sxy + intercept * intercept * s0 \
            + 2 * intercept * slope * sx + slope * slope * sxx
        residual[b] = np.sqrt(max(chi2, 0.0) / s0) / peak


def integral_fit(probe, forward, sample_time, drive_gain, *, threshold=0.05, beam=None, beam_gain=None):
    """Half bandwidth and detuning of every pulse from the energy balance in integral form.

    Parameters
    ----------
    probe, forward : array_like, complex, shape (..., n_samples)
        Calibrated (or consistently scaled) waveforms.
    sample_time : float
        Ts, s.
    drive_gain : array_like of complex
        ``g`` per waveform (broadcast to ``probe.shape[:-1]``): the nominal reference's, e.g. the
        median of :func:`socc.sysid.physics_fit`'s ``drive_gain`` over the reference pulses.
    threshold : float
        Samples count from the first to the last where ``|V|`` exceeds this fraction of its peak.
    beam, beam_gain : optional
        Beam current (mA) and ``h`` per waveform, as in :func:`socc.sysid.physics_fit`.

    Returns
    -------
    dict of arrays shaped (...): ``half_bandwidth``, ``detuning`` (rad/s), ``samples_used``,
    ``residual`` (weighted rms of the energy line, relative to the peak ``|V|^2``). NaN where a
    pulse has fewer than 9 usable samples.
    """
    p, f, sample_time, _, shape = _waveforms(probe, forward, sample_time, None)
    p, f = (np.ascontiguousarray(x, dtype=np.complex128) for x in (p, f))   # one compiled specialisation
    g = _per_waveform(drive_gain, shape, "drive_gain", np.complex128)
    if not np.all(np.isfinite(g)):
        raise ValueError("drive_gain must be finite (the reference's drive gain of every cavity)")
    b, h, has_beam = _beam_arrays(beam, beam_gain, shape, p.shape[1])
    if not (np.isfinite(threshold) and 0 < threshold < 1):
        raise ValueError(f"threshold must be in (0, 1), got {threshold!r}")
    count = p.shape[0]
    w12, dw, residual = np.empty(count), np.empty(count), np.empty(count)
    used = np.empty(count, np.int64)
    _integral_kernel(p, f, np.ascontiguousarray(g.reshape(-1)), b, np.ascontiguousarray(h.reshape(-1)), has_beam,
                     float(threshold), float(sample_time), w12, dw, used, residual)
    return {"half_bandwidth": w12.reshape(shape), "detuning": dw.reshape(shape), "samples_used": used.reshape(shape),
            "residual": residual.reshape(shape)}
