"""Lorentz-force detuning: mechanical modes driven by the field squared.

Each mode is a damped oscillator for its share ``x_m`` of the detuning (rad/s)::

    x'' + (W/Q) x' + W^2 x = W^2 k_m |V|^2,

so that a constant field ``E`` detunes the cavity by ``sum_m k_m E^2 = K E^2`` once the
modes have settled (static Lorentz-force shift; K about -1 Hz/(MV/m)^2 for TESLA cavities).
The state ``[x, x'/W]`` is discretised exactly for a zero-order-hold ``|V|^2``.
"""

from __future__ import annotations

import numpy as np

from .parameters import MechanicalMode

__all__ = ["mode_matrices", "free_evolution", "lorentz_detuning"]


def _continuous(mode: MechanicalMode, scale: float):
    w = 2.0 * np.pi * mode.frequency_hz
    a = np.array([[0.0, w], [-w, -w / mode.quality_factor]])
    b = np.array([0.0, w * 2.0 * np.pi * mode.lorentz_constant_hz * scale])
    return a, b


def mode_matrices(modes, sample_time, scales):
    """ZOH matrices ``phi (n_cav, n_modes, 2, 2)`` and ``gam (n_cav, n_modes, 2)``.

    Parameters
    ----------
    modes : sequence of MechanicalMode
    sample_time : float, s
    scales : array_like, shape (n_cav,)
        Per-cavity factor on the Lorentz-force constants.
    """
    scales = np.atleast_1d(np.asarray(scales, float))
    phi = np.empty((scales.size, len(modes), 2, 2))
    gam = np.empty((scales.size, len(modes), 2))
    from scipy.linalg import expm  # here, not at the top: scipy.linalg costs 0.4 s to import

    for m, mode in enumerate(modes):
        a, b = _continuous(mode, 1.0)
        augmented = np.zeros((3, 3))
        augmented[:2, :2] = a
        augmented[:2, 2] = b
        block = expm(augmented * sample_time)
        phi[:, m] = block[:2, :2]
        gam[:, m] = block[:2, 2][None, :] * scales[:, None]
    return phi, gam


def free_evolution(modes, duration):
    """Transition matrices ``(n_modes, 2, 2)`` of the undriven modes over ``duration`` s."""
    from scipy.linalg import expm

    return np.stack([expm(_continuous(mode, 1.0)[0] * duration) for mode in modes])


def lorentz_detuning(field_squared, modes, sample_time, scales=1.0):
    """Detuning (rad/s) of modes starting at rest, driven by ``field_squared`` (MV/m)^2.

    ``field_squared`` is shaped (n_cav, n_samples); returns the same shape.
    """
    from ._kernels import mode_response

    field_squared = np.atleast_2d(np.asarray(field_squared, float))
    scales = np.broadcast_to(np.asarray(scales, float), field_squared.shape[:1])
    phi, gam = mode_matrices(modes, sample_time, scales)
    initial = np.zeros((field_squared.shape[0], len(modes), 2))
    return mode_response(np.ascontiguousarray(field_squared), phi, gam, initial)
