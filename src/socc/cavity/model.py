"""Baseband cavity model (paper eq. 2-4) and its exact discretisation.

The field ``V`` of the accelerating mode, in the frame rotating at the RF frequency,
obeys (docs/conventions.md)::

    dV/dt = (-w12 + j dw) V + 2 w12ext F

with half bandwidth ``w12 = w0 / (2 QL)``, detuning ``dw = w_cavity - w_RF`` (rad/s) and
``w12ext = w0 / (2 Qext)``. Written for ``x = [Re V, Im V]`` this is the paper's real
2x2 MIMO model with ``A = [[-w12, -dw], [dw, -w12]]``, ``C = I`` and
``B = 2 w12ext I``; the paper's ``B = w12 I`` is the same model with the forward wave
scaled by ``2 w12ext / w12`` (about 2 when ``Q0 >> Qext``).
"""

from __future__ import annotations

import numpy as np

from ._kernels import cavity_zoh

__all__ = [
    "half_bandwidth",
    "state_space",
    "eigenvalues",
    "simulate_cavity",
    "fill_response",
    "decay_response",
    "steady_state",
]


def half_bandwidth(f0_hz, external_q, intrinsic_q):
    """Half bandwidth ``w12 = w0/(2 QL)`` in rad/s, with ``1/QL = 1/Qext + 1/Q0`` (eq. 1)."""
    w0 = 2.0 * np.pi * np.asarray(f0_hz, dtype=float)
    return 0.5 * w0 * (1.0 / np.asarray(external_q, dtype=float) + 1.0 / np.asarray(intrinsic_q, dtype=float))


def state_space(half_bandwidth, detuning, external_half_bandwidth=None):
    """The real 2x2 state-space matrices ``A, B, C, D`` of eq. (2-4).

    Parameters
    ----------
    half_bandwidth, detuning : float or array, rad/s
        ``w12`` and ``dw``; leading shapes broadcast and become batch axes.
    external_half_bandwidth : float or array, rad/s, optional
        ``w12ext``; with it ``B = 2 w12ext I`` (socc's forward convention), without it
        ``B = w12 I`` (the paper's).

    Returns
    -------
    A, B, C, D : ndarray, shape (..., 2, 2)
    """
    w12, dw = np.broadcast_arrays(np.asarray(half_bandwidth, float), np.asarray(detuning, float))
    A = np.empty(w12.shape + (2, 2))
    A[..., 0, 0] = -w12
    A[..., 0, 1] = -dw
    A[..., 1, 0] = dw
    A[..., 1, 1] = -w12
    gain = w12 if external_half_bandwidth is None else 2.0 * np.broadcast_to(external_half_bandwidth, w12.shape)
    eye = np.eye(2)
    B = gain[..., None, None] * eye
    C = np.broadcast_to(eye, A.shape).copy()
    D = np.zeros(A.shape)
    return A, B, C, D


def eigenvalues(half_bandwidth, detuning):
    """Continuous-time eigenvalues ``-w12 +/- j dw`` (rad/s) of eq. (2); returns the one ``-w12 + j dw``."""
    return -np.asarray(half_bandwidth, float) + 1j * np.asarray(detuning, float)


def simulate_cavity(forward, half_bandwidth, detuning, external_half_bandwidth, sample_time, initial=0.0):
    """Field of a cavity driven by ``forward``, exact for a zero-order-hold drive.

    Over each sample interval the drive and the parameters are held constant, and the
    solution of the linear ODE is taken exactly::

        V[k+1] = p_k V[k] + (p_k - 1) / a_k * 2 w12ext F[k],
        a_k = -w12[k] + j dw[k],  p_k = exp(a_k Ts).

    Parameters
    ----------
    forward : array_like, complex, shape (..., n_samples)
        Forward wave, MV/m.
    half_bandwidth, detuning : array_like, rad/s
        Broadcastable to ``forward`` (constant or time varying, time on the last axis).
    external_half_bandwidth : float or array_like, rad/s
        ``w12ext``, broadcastable to ``forward.shape[:-1]``.
    sample_time : float
        ``Ts``, s.
    initial : complex or array_like
        Field at sample 0, MV/m.

    Returns
    -------
    ndarray, complex, same shape as ``forward``
        Field ``V[k]`` at the sample instants.
    """
    forward = np.asarray(forward, dtype=np.complex128)
    shape = forward.shape
    rate = np.broadcast_to(np.asarray(half_bandwidth, float), shape).reshape(-1, shape[-1])
    detune = np.broadcast_to(np.asarray(detuning, float), shape).reshape(-1, shape[-1])
    ext = np.broadcast_to(np.asarray(external_half_bandwidth, float), shape[:-1]).reshape(-1)
    v0 = np.broadcast_to(np.asarray(initial, np.complex128), shape[:-1]).reshape(-1)
    out = cavity_zoh(
        np.ascontiguousarray(forward.reshape(-1, shape[-1])),
        np.ascontiguousarray(rate),
        np.ascontiguousarray(detune),
        np.ascontiguousarray(ext),
        float(sample_time),
        np.ascontiguousarray(v0),
    )
    return out.reshape(shape)


def fill_response(time, forward, half_bandwidth, external_half_bandwidth):
    """Closed-form on-resonance fill from zero: ``V = 2 F w12ext/w12 (1 - exp(-w12 t))``."""
    w12 = np.asarray(half_bandwidth, float)
    return 2.0 * forward * external_half_bandwidth / w12 * (1.0 - np.exp(-w12 * np.asarray(time, float)))


def decay_response(time, initial, half_bandwidth, detuning=0.0):
    """Closed-form free decay: ``V = V0 exp((-w12 + j dw) t)``."""
    return initial * np.exp((-half_bandwidth + 1j * detuning) * np.asarray(time, float))


def steady_state(forward, half_bandwidth, detuning, external_half_bandwidth):
    """Steady field ``2 w12ext F / (w12 - j dw)``; its amplitude is ``2 F w12ext/sqrt(w12^2 + dw^2)``."""
    return 2.0 * external_half_bandwidth * np.asarray(forward) / (half_bandwidth - 1j * np.asarray(detuning))
