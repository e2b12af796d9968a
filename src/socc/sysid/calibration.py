"""Calibration of forward and reflected signals from the measured pulses themselves.

Measured forward and reflected signals are not referred to the probe's reference plane:
they carry unknown scale, rotation and forward/reflected cross-coupling (directivity of the
couplers). With ``Fm``, ``Rm`` the measured signals, the calibrated ones are

    F = a Fm + b Rm,    R = c Fm + d Rm          (Pfeiffer et al., IPAC'15, MOPWA040)

with complex ``a, b, c, d`` such that ``V = F + R`` (the probe is the sum of the waves) and
``F = 0`` in the decay, when the klystron is off. Those two conditions fix ``x = a + c`` and
``y = b + d`` (least squares of ``V = x Fm + y Rm``) and the ratio ``b / a`` (least squares of
``a Fm + b Rm = 0`` over the decay); the remaining scale ``a`` follows from the cavity equation
during the pulse, ``dV/dt - lambda V = 2 w12ext F``, with ``lambda`` from the decay and
``w12ext`` given (from Qext) or, if not given, from the decay half bandwidth assuming
``Q0 >> Qext``.

That linear calibration is then refined (``method="energy"``, the default) by fitting all four
coefficients jointly to the probe sum, the energy and power balances and the empty decay
(:mod:`socc.sysid.energy_calibration`, Bellandi et al. 2024): on channels whose signals cannot
be combined exactly into the probe (a real module's nonlinear or drifting channels) the
sequential fit puts the whole mismatch into ``a`` and ``b``, the joint one spreads it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .._threads import for_runs, runs

__all__ = ["Calibration", "calibrate", "rf_windows", "reference_plane_mismatch"]


def reference_plane_mismatch(probe, forward, reflected, step=16):
    """RMS of ``V - (F + R)`` relative to the RMS probe, per waveform (every ``step``-th sample:
    one in sixteen, ~110 per 1.8 ms pulse, is plenty to see a 2 % mismatch and reads a
    quarter of the cache lines); NaN samples are skipped."""
    n = probe.shape[-1]
    shape = probe.shape[:-1]
    flat = lambda x: np.ascontiguousarray(x.reshape(-1, n))
    probe = flat(probe)
    out = np.empty(probe.shape[0])
    _mismatch_runs(probe, flat(forward), flat(reflected), int(step), out, runs(probe.shape[0]))
    return out.reshape(shape)


def _mismatch_runs(probe, forward, reflected, step, out, n_runs):
    for_runs(_mismatch, probe.shape[0], n_runs, probe, forward, reflected, int(step), out)


@njit(cache=True, nogil=True)
def _mismatch(lo, hi, probe, forward, reflected, step, out):
    for b in range(lo, hi):
        error = 0.0
        power = 0.0
        for k in range(0, probe.shape[1], step):
            v = probe[b, k]
            d = v - forward[b, k] - reflected[b, k]
            e2 = d.real * d.real + d.imag * d.imag
            p2 = v.real * v.real + v.imag * v.imag
            if np.isfinite(e2) and np.isfinite(p2):
                error += e2
                power += p2
        out[b] = np.sqrt(error / power) if power > 0 else np.nan


@dataclass(frozen=True)
class Calibration:
    """Coefficients per (..., cavity), complex: ``F = a Fm + b Rm``, ``R = c Fm + d Rm``.

    ``residual`` is the RMS of ``V - (F + R)`` relative to the RMS probe; ``decay_residual``
    the RMS of the calibrated forward in the decay relative to the RMS forward in the pulse.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    residual: np.ndarray
    decay_residual: np.ndarray
    refined: np.ndarray | None = None   # the stored-energy fit converged (method "energy")

    def apply(self, forward, reflected):
        """Calibrated ``(forward, reflected)``; arrays (..., n_samples)."""
        fm, rm = np.asarray(forward), np.asarray(reflected)
        a, b, c, d = (x[..., None] for x in (self.a, self.b, self.c, self.d))
        return a * fm + b * rm, c * fm + d * rm


def rf_windows(forward):
    """Masks (..., n_samples) of the RF pulse and of the decay, from the forward signal.

    The RF switches on at the steepest rise and off at the steepest fall of ``|forward|``;
    this holds for uncalibrated signals whose directivity leaks reflected power into the
    forward channel (so that the forward never reaches zero in the decay). The decay mask
    starts 5 samples after the switch-off.
    """
    amplitude = np.abs(np.asarray(forward))
    n = amplitude.shape[-1]
    step = np.diff(amplitude, axis=-1, prepend=amplitude[..., :1])
    peak_step = np.max(np.abs(step), axis=-1, keepdims=True)
    rises = step > 0.3 * peak_step
    falls = step < -0.3 * peak_step
    index = np.arange(n)
    start = np.where(rises.any(-1) & (amplitude[..., 0] < 0.3 * amplitude.max(-1)), np.argmax(rises, axis=-1), 0)
    stop = np.where(falls.any(-1), n - 1 - np.argmax(falls[..., ::-1], axis=-1), n)
    on = (index >= start[..., None]) & (index < stop[..., None])
    decay = index >= stop[..., None] + 5
    return on, decay


def _ls2(v, p, q, mask):
    """Least squares ``v ~ x p + y q`` over ``mask`` (complex, batched)."""
    w = mask.astype(float)
    pp = np.sum(w * np.abs(p) ** 2, -1)
    qq = np.sum(w * np.abs(q) ** 2, -1)
    pq = np.sum(w * np.conj(p) * q, -1)
    pv = np.sum(w * np.conj(p) * v, -1)
    qv = np.sum(w * np.conj(q) * v, -1)
    det = pp * qq - np.abs(pq) ** 2
    with np.errstate(all="ignore"):
        x = (qq * pv - pq * qv) / det
        y = (pp * qv - np.conj(pq) * pv) / det
    return x, y


def _window(x, window):
    """Window means (..., n - window + 1) and centred differences of ``x`` (window even)."""
    cs = np.cumsum(np.concatenate([np.zeros(x.shape[:-1] + (1,), x.dtype), x], axis=-1), axis=-1)
    mean = (cs[..., window:] - cs[..., :-window]) / window
    return mean


def calibrate(probe, forward, reflected, sample_time, external_half_bandwidth=None, *, rf_mask=None,
              decay_skip=10, window=32, method="energy", guard_time=30e-6):
    """Fit the four-coefficient calibration to every pulse (batched over leading axes).

    Parameters
    ----------
    probe, forward, reflected : array_like, complex, shape (..., n_samples)
        Measured signals; the probe is taken as calibrated (it is the field reference).
    sample_time : float
        Ts, s.
    external_half_bandwidth : float or array, rad/s, optional
        ``w12ext = w0 / (2 Qext)``; if omitted, the decay half bandwidth is used (Q0 >> Qext).
    rf_mask : tuple of arrays, optional
        ``(on, decay)`` masks broadcastable to the signals; default :func:`rf_windows` of the
        forward signal (pass the station's common window for weak channels).
    decay_skip : int
        Samples skipped after the RF switches off before the decay fit.
    window : int
        Window (samples) of the integrated energy equation used for the scale.
    method : {"energy", "linear"}
        ``energy`` (default): the linear calibration refined by the joint stored-energy fit;
        ``linear``: the sequential fit alone.
    guard_time : float
        Time left out around each switching of the drive in the energy fit, s (default 30 us;
        on the FLASH pulse 30-100 us give 2.4-3.1 Hz mean deviation from the decay fit).

    Notes
    -----
    The scale ``(a, b)`` is fitted to the energy balance of the cavity equation,
    ``Re(V* dV/dt) + w12 |V|^2 = 2 w12ext Re(V* (a Fm + b Rm))`` (windowed as in
    :mod:`socc.sysid.physics`), which does not involve the detuning, together with the
    decay condition ``a Fm + b Rm = 0``; ``w12`` comes from the decay. The Lorentz-force
    detuning during the pulse therefore does not bias the calibration.
    """
    if method not in ("energy", "linear"):
        raise ValueError(f"method must be 'energy' or 'linear', got {method!r}")
    v = np.asarray(probe, np.complex128)
    fm = np.asarray(forward, np.complex128)
    rm = np.asarray(reflected, np.complex128)
    if rf_mask is None:
        on, decay = rf_windows(fm)
    else:
        on, decay = (np.broadcast_to(m, v.shape) for m in rf_mask)
    decay = decay & (np.cumsum(decay, axis=-1) > decay_skip)
    valid = on | decay
    # 1. the probe is the sum of the waves: V = x Fm + y Rm
    x, y = _ls2(v, fm, rm, valid)
    # 2. decay: lambda from V[k+1] = exp(lambda Ts) V[k]
    v0, v1 = v[..., :-1], v[..., 1:]
    dmask = decay[..., 1:] & decay[..., :-1]
    with np.errstate(all="ignore"):
        z = np.sum(dmask * np.conj(v0) * v1, -1) / np.sum(dmask * np.abs(v0) ** 2, -1)
        lam = np.log(z) / sample_time
    ext = -lam.real if external_half_bandwidth is None else np.broadcast_to(
        np.asarray(external_half_bandwidth, float), lam.shape)
    # 3. energy balance over windows: Re(Vb* D) - Re(lam_d)|Vb|^2 = Re(Vb* g_d (a Fb + b Rb))
    h = window // 2
    vb, fb, rb = (_window(sig, window)[..., :-1] for sig in (v, fm, rm))
    d = (v[..., window:] - v[..., :-window]) / (window * sample_time)
    with np.errstate(all="ignore"):
        lam_d = np.expm1(lam * sample_time) / sample_time
        g_d = 2 * ext * np.expm1(lam * sample_time) / (lam * sample_time)
    lhs = (np.conj(vb) * d).real - lam_d.real[..., None] * np.abs(vb) ** 2
    cf = g_d[..., None] * np.conj(vb) * fb
    cr = g_d[..., None] * np.conj(vb) * rb
    emask = on[..., h:h + vb.shape[-1]] & on[..., :vb.shape[-1]] & on[..., window - 1:window - 1 + vb.shape[-1]]
    energy = np.stack([cf.real, -cf.imag, cr.real, -cr.imag], axis=-1) * emask[..., None]
    lhs = lhs * emask
    # decay rows: a Fm + b Rm = 0 (real and imaginary parts), scaled like the energy rows
    with np.errstate(all="ignore"):
        weight = np.sqrt(np.sum(energy ** 2, axis=(-2, -1)) / np.maximum(
            np.sum(decay * (np.abs(fm) ** 2 + np.abs(rm) ** 2), -1), 1e-300))
    wd = (decay * weight[..., None])[..., None]
    decay_rows = np.concatenate([
        np.stack([fm.real, -fm.imag, rm.real, -rm.imag], axis=-1) * wd,
        np.stack([fm.imag, fm.real, rm.imag, rm.real], axis=-1) * wd,
    ], axis=-2)
    rows = np.concatenate([energy, decay_rows], axis=-2)
    rhs = np.concatenate([lhs, np.zeros(decay_rows.shape[:-1])], axis=-1)
    normal = np.einsum("...ki,...kj->...ij", rows, rows)
    right = np.einsum("...ki,...k->...i", rows, rhs)
    theta = np.full(right.shape, np.nan)
    finite = np.all(np.isfinite(normal), axis=(-2, -1)) & np.all(np.isfinite(right), axis=-1)
    with np.errstate(all="ignore"):
        for index in zip(*np.nonzero(finite)) if finite.ndim else ([()] if finite else []):
            theta[index] = np.linalg.lstsq(normal[index], right[index], rcond=1e-12)[0]
    a = theta[..., 0] + 1j * theta[..., 1]
    b = theta[..., 2] + 1j * theta[..., 3]
    c, d_ = x - a, y - b
    refined = None
    guard = max(int(round(guard_time / sample_time)), 2)
    if method == "energy" and v.shape[-1] > 8 * guard:
        from .energy_calibration import energy_refine

        shape = v.shape[:-1]
        flat = lambda z: np.broadcast_to(z, v.shape).reshape(-1, v.shape[-1])
        usable = np.isfinite(a) & np.isfinite(b) & np.isfinite(lam)
        ext_flat = None if external_half_bandwidth is None else np.broadcast_to(
            np.asarray(external_half_bandwidth, float), shape).reshape(-1)
        start = [np.where(usable, z, 0).reshape(-1) for z in (a, b, c, d_)]
        ra, rb, rc, rd, ok = energy_refine(flat(v), flat(fm), flat(rm), sample_time, start, flat(on), flat(decay),
                                           np.where(usable, -lam.real, 1.0).reshape(-1), ext_flat, guard=guard)
        ok = ok & usable.reshape(-1)
        a, b, c, d_ = (np.where(ok, new, old.reshape(-1)).reshape(shape)
                       for new, old in ((ra, a), (rb, b), (rc, c), (rd, d_)))
        refined = ok.reshape(shape)
    cal_f = a[..., None] * fm + b[..., None] * rm
    cal_r = c[..., None] * fm + d_[..., None] * rm
    with np.errstate(all="ignore"):
        residual = np.sqrt(np.sum(valid * np.abs(v - cal_f - cal_r) ** 2, -1) / np.sum(valid * np.abs(v) ** 2, -1))
        decay_residual = np.sqrt(np.sum(decay * np.abs(cal_f) ** 2, -1) / np.sum(on * np.abs(cal_f) ** 2, -1))
    return Calibration(a=a, b=b, c=c, d=d_, residual=residual, decay_residual=decay_residual, refined=refined)
