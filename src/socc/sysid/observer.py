"""A causal intra-pulse trace of the half bandwidth and detuning: a Luenberger observer.

The method of Richter, Bellandi, Branlard and Eichler, "Estimation of superconducting cavity
bandwidth and detuning using a Luenberger observer" (2026, arXiv 2506.21207; their MIT-licensed
``richtbz/srf_luenberger`` was read for the method, this is socc's own compiled version). The
cavity equation ``dV/dt = -(w12 - j dw) V + g F`` (socc's convention, docs/conventions.md) is
written with ``w12 = w12ext (1 + beta)`` and ``dw = w12ext delta`` and discretised around the
external half bandwidth, ``a = exp(-w12ext Ts)``, ``alpha = 1 - a``:

    V[k+1] = a V[k] - alpha (beta - j delta) V[k] + alpha (g / w12ext) F[k]

with ``beta`` and ``delta`` states that the model holds constant. socc predicts with the exact
one-sample step at the present estimate, ``V[k+1] = z V[k] + (z - 1) / p g F[k]``, ``p = -w12 +
j dw``, ``z = exp(p Ts)`` (the line above is its first order: exact only near ``w12ext``; with it
a noise-free zero-order-hold pulse gives the truth to rounding), and corrects with the
prediction error ``e = V_measured - V_predicted``:

    V      <- V_pred + (1 + a - 2 rho) e
    beta   <- beta   - mu Re(conj(V) e) / |V|^2
    delta  <- delta  + mu Im(conj(V) e) / |V|^2,     mu = (1 - rho)^2 / alpha

(``V`` in the gains is the last estimate, the one the prediction started from).

``rho = exp(-2 pi f_obs Ts)`` places the error dynamics' poles for the observer bandwidth
``f_obs`` (default 10 kHz, the paper's value for European XFEL; the trace's step response then
settles in some 50 us, measured in the tests); below ``amplitude_threshold`` (MV/m) the
bandwidth and detuning are frozen (the field carries no information about them). Unlike the
inverse trace it is causal (sample ``k`` uses samples up to ``k`` only) and needs no derivative.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._threads import for_runs, runs

__all__ = ["observer_traces"]


@njit(cache=True, nogil=True)
def _observe(lo, hi, probe, forward, gain, ext, ts, rho, bw_factor, dw_factor, threshold2, w12, dw, init):
    for b in range(lo, hi):
        e_ext = ext[b]
        a = np.exp(-e_ext * ts)
        alpha = 1.0 - a
        lam = 1.0 + a - 2.0 * rho
        mu = (1.0 - rho) ** 2 / alpha
        v = probe[b, 0]
        if not np.isfinite(v.real + v.imag):
            v = 0.0 + 0.0j
        beta = 0.0
        delta = init[b] / e_ext
        w12[b, 0] = e_ext * (1.0 + beta)
        dw[b, 0] = e_ext * delta
        for k in range(1, probe.shape[1]):
            f = forward[b, k - 1]
            y = probe[b, k]
            # the exact one-sample step of the model at the present estimate (the paper's
            # prediction is its first order in beta, delta: exact only near w12ext)
            pole = complex(-e_ext * (1.0 + beta), e_ext * delta)
            z = np.exp(pole * ts)
            pred = z * v + (z - 1.0) / pole * gain[b] * f
            if not (np.isfinite(y.real + y.imag) and np.isfinite(f.real + f.imag)):
                v = pred                         # a missing sample: predict only
            else:
                err = y - pred
                # the gains of the bandwidth and detuning states were set with the last estimate
                power = v.real * v.real + v.imag * v.imag
                if power > threshold2:
                    inner = v.conjugate() * err
                    beta -= bw_factor * mu * inner.real / power
                    delta += dw_factor * mu * inner.imag / power
                v = pred + lam * err
            w12[b, k] = e_ext * (1.0 + beta)
            dw[b, k] = e_ext * delta


def observer_traces(probe, forward, sample_time, external_half_bandwidth, *, drive_gain=None, bandwidth_hz=10e3,
                    amplitude_threshold=1.0, bandwidth_gain=1.0, detuning_gain=1.0, detuning_init=0.0):
    """Causal traces ``w12(t)``, ``dw(t)`` (rad/s), shape (..., n_samples), of the Luenberger observer.

    Parameters
    ----------
    probe, forward : array_like, complex, (..., n_samples)
        Probe and calibrated forward, MV/m.
    sample_time : float
        Ts, s.
    external_half_bandwidth : float or array (...,)
        ``w12ext = w0 / (2 Qext)``, rad/s.
    drive_gain : complex or array (...,), optional
        ``g`` of the cavity equation (a nominal reference's, e.g. the median of
        :func:`socc.sysid.physics_fit`'s over the reference pulses); default ``2 w12ext``.
    bandwidth_hz : float
        Observer bandwidth ``f_obs`` (default 10 kHz).
    amplitude_threshold : float
        Field (MV/m) below which bandwidth and detuning are not updated (default 1).
    bandwidth_gain, detuning_gain : float
        Factors on the two estimation gains (the paper's tuning factors, default 1).
    detuning_init : float or array (...,)
        Starting detuning, rad/s.
    """
    p = np.asarray(probe, np.complex128)
    f = np.asarray(forward, np.complex128)
    if p.shape != f.shape or p.ndim < 1 or p.shape[-1] < 2:
        raise ValueError(f"probe and forward need one shape (..., n_samples >= 2), got {p.shape} and {f.shape}")
    if not (np.isfinite(sample_time) and sample_time > 0 and np.isfinite(bandwidth_hz) and bandwidth_hz > 0):
        raise ValueError("sample_time and bandwidth_hz must be positive")
    shape, n = p.shape[:-1], p.shape[-1]
    p2, f2 = p.reshape(-1, n), f.reshape(-1, n)
    count = p2.shape[0]
    ext = np.ascontiguousarray(np.broadcast_to(np.asarray(external_half_bandwidth, float), shape).reshape(-1))
    if not np.all(np.isfinite(ext) & (ext > 0)):
        raise ValueError("external_half_bandwidth must be positive and finite")
    gain = 2 * ext + 0j if drive_gain is None else np.ascontiguousarray(
        np.broadcast_to(np.asarray(drive_gain, np.complex128), shape).reshape(-1))
    init = np.ascontiguousarray(np.broadcast_to(np.asarray(detuning_init, float), shape).reshape(-1))
    rho = float(np.exp(-2 * np.pi * bandwidth_hz * sample_time))
    w12 = np.empty((count, n))
    dw = np.empty((count, n))
    for_runs(_observe, count, runs(count), p2, f2, gain, ext, float(sample_time), rho, float(bandwidth_gain),
             float(detuning_gain), float(amplitude_threshold) ** 2, w12, dw, init)
    return w12.reshape(shape + (n,)), dw.reshape(shape + (n,))
