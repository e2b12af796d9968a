"""Compiled inner loops of the cavity and station simulator (numba).

Plain numpy cannot reach the simulator's speed target (100 pulses of a 32-cavity station
per second): a sample-by-sample loop costs some 20 numpy calls per sample. The loops below are the same arithmetic compiled with numba; every
argument is prepared (and every random number drawn) in Python by the caller.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
from numba import njit

__all__ = ["cavity_zoh", "mode_response", "station_pulse"]


@njit(cache=True, nogil=True)
def _zoh_step(v, forward, rate, detune, ext, dt):
    """Exact ZOH step. For |a Ts| < 5e-3 (the usual case at 1 MHz) ``exp(a Ts)`` and
    ``(exp(a Ts) - 1)/a`` come from their Taylor series to 6th order, exact to 1e-17; above,
    from the complex exponential."""
    a = complex(-rate, detune)
    x = a * dt
    if x.real * x.real + x.imag * x.imag < 2.5e-5:
        series = 1.0 + x * (0.5 + x * (1.0 / 6.0 + x * (1.0 / 24.0 + x * (1.0 / 120.0 + x / 720.0))))
        p = 1.0 + x * series
        gain = dt * series
    else:
        p = cmath.exp(x)
        gain = (p - 1.0) / a
    return p * v + gain * 2.0 * ext * forward


@njit(cache=True, nogil=True)
def cavity_zoh(forward, rate, detune, ext, dt, v0):
    """Exact ZOH recursion; arrays (n_batch, n_samples), ext and v0 (n_batch,)."""
    n_batch, n_samples = forward.shape
    out = np.empty_like(forward)
    for b in range(n_batch):
        v = v0[b]
        for k in range(n_samples):
            out[b, k] = v
            v = _zoh_step(v, forward[b, k], rate[b, k], detune[b, k], ext[b], dt)
    return out


@njit(cache=True, nogil=True)
def mode_response(field_squared, phi, gam, initial):
    """Detuning (rad/s) of mechanical modes driven by ``|V|^2``, from state ``initial``.

    field_squared (n_cav, n_samples); phi (n_cav, n_modes, 2, 2); gam (n_cav, n_modes, 2);
    initial (n_cav, n_modes, 2).
    """
    n_cav, n_samples = field_squared.shape
    n_modes = phi.shape[1]
    out = np.zeros((n_cav, n_samples))
    for c in range(n_cav):
        for m in range(n_modes):
            x0 = initial[c, m, 0]
            x1 = initial[c, m, 1]
            for k in range(n_samples):
                out[c, k] += x0
                u = field_squared[c, k]
                y0 = phi[c, m, 0, 0] * x0 + phi[c, m, 0, 1] * x1 + gam[c, m, 0] * u
                y1 = phi[c, m, 1, 0] * x0 + phi[c, m, 1, 1] * x1 + gam[c, m, 1] * u
                x0 = y0
                x1 = y1
    return out


@njit(cache=True, nogil=True)
def _rapp(x, saturation, smoothness):
    magnitude = abs(x)
    if magnitude == 0.0 or saturation <= 0.0:
        return x
    r = magnitude / saturation
    return x / (1.0 + r ** (2.0 * smoothness)) ** (0.5 / smoothness)


@njit(cache=True, nogil=True)
def station_pulse(
    dt, feedforward, setpoint, feedback_gate, rf_gate, kp, ki, delay, saturation, smoothness,
    distribution, vs_weight, w0, ext, inv_q0_nominal, detune_offset,
    mode_phi, mode_gam, mode_state,
    quench_limit, growth, seed, inv_normal_q, latch, sustain, collapse_time, heating,
    cooling_time, max_wall_heat, wall_heat,
    noise, table, noise_scale, probe_glitch, forward_calibration, stats_start, stats_stop, beam_drive,
):
    """One RF pulse of a station with vector-sum PI control, LFD and quench physics.

    ``beam_drive`` (n_samples, complex, (MV/m)/s) is the beam's term ``k_b I_b(t) exp(j phi_b)``
    of the cavity equation, taken from every cavity's field (one beam through all).

    Arrays are (n_cav, n_samples): ``detune_offset``, ``probe_glitch`` and the outputs.
    ``noise`` (3, n_samples, n_cav, 2) holds uint16 indices into ``table`` (quantiles of the
    standard normal distribution, see noise.py) for the probe, forward and reflected channels,
    scaled per channel and cavity by ``noise_scale`` (3, n_cav);
    ``probe_glitch`` is added to the measured probe.
    Modifies ``mode_state`` and ``wall_heat`` in place (carried to the next pulse).
    Returns measured probe, forward, reflected (n_cav, n_samples) and per-cavity
    statistics: lowest Q0 (from sample ``stats_start`` on), mean half bandwidth and mean
    detuning (rad/s) over the RF pulse (samples ``stats_start`` to ``stats_stop``), and the
    peak normal-conducting area.
    """
    n_cav, n_samples = detune_offset.shape
    n_modes = mode_phi.shape[1]
    probe = np.empty((n_cav, n_samples), dtype=np.complex128)
    forward = np.empty((n_cav, n_samples), dtype=np.complex128)
    reflected = np.empty((n_cav, n_samples), dtype=np.complex128)
    field = np.zeros(n_cav, dtype=np.complex128)
    area = np.zeros(n_cav)
    q0_min = np.full(n_cav, np.inf)
    rate_sum = np.zeros(n_cav)
    detune_sum = np.zeros(n_cav)
    area_max = np.zeros(n_cav)
    vector_sum = np.zeros(n_samples, dtype=np.complex128)
    weight_norm = 0.0
    for c in range(n_cav):
        weight_norm += abs(vs_weight[c])
    if weight_norm == 0.0:
        weight_norm = 1.0
    integral = complex(0.0, 0.0)
    n_stats = 0
    for k in range(n_samples):
        # measurement and vector sum
        vs = complex(0.0, 0.0)
        for c in range(n_cav):
            measured = field[c] + probe_glitch[c, k] + noise_scale[0, c] * complex(
                table[noise[0, k, c, 0]], table[noise[0, k, c, 1]])
            probe[c, k] = measured
            vs += vs_weight[c] * measured
        vector_sum[k] = vs / weight_norm
        # controller (PI on the delayed vector sum) and klystron
        drive = feedforward[k]
        if feedback_gate[k] > 0.0:
            measured_vs = vector_sum[k - delay] if k >= delay else complex(0.0, 0.0)
            error = setpoint[k] - measured_vs
            integral += ki * dt * error
            drive += kp * error + integral
        klystron = _rapp(drive * rf_gate[k], saturation, smoothness)
        in_stats = stats_start <= k < stats_stop
        if in_stats:
            n_stats += 1
        for c in range(n_cav):
            incident = distribution[c] * klystron
            forward[c, k] = forward_calibration[c] * incident + noise_scale[1, c] * complex(
                table[noise[1, k, c, 0]], table[noise[1, k, c, 1]])
            reflected[c, k] = field[c] - incident + noise_scale[2, c] * complex(
                table[noise[2, k, c, 0]], table[noise[2, k, c, 1]])
            # detuning: offset + Lorentz-force modes
            detune = detune_offset[c, k]
            for m in range(n_modes):
                detune += mode_state[c, m, 0]
            # intrinsic quality factor from the normal-conducting zone
            inv_q0 = inv_q0_nominal[c] + area[c] * inv_normal_q
            rate = ext[c] + 0.5 * w0 * inv_q0
            q0 = 1.0 / inv_q0
            if in_stats:
                rate_sum[c] += rate
                detune_sum[c] += detune
            if k >= stats_start and q0 < q0_min[c]:
                q0_min[c] = q0
            amplitude = abs(field[c])
            # the beam as a current source: dV/dt gains -beam_drive, i.e. the drive 2 ext F
            # seen by the field is that of incident - beam_drive / (2 ext)
            field[c] = _zoh_step(field[c], incident - beam_drive[k] / (2.0 * ext[c]), rate, detune, ext[c], dt)
            # quench zone and wall heat
            local_limit = quench_limit[c] * (math.sqrt(1.0 - wall_heat[c]) if wall_heat[c] > 0.0 else 1.0)
            e = amplitude / local_limit
            theta = sustain + (1.0 - sustain) / (1.0 + area[c] / latch)
            if e > theta:
                area[c] = (area[c] + seed) * math.exp(growth * (e * e - theta * theta) * dt) - seed
            elif area[c] > 0.0:  # a zone below threshold collapses (nothing to do without one)
                decay = max(growth * (e * e - theta * theta), -1.0 / collapse_time)
                area[c] = area[c] * math.exp(decay * dt)
            if area[c] > 1.0:
                area[c] = 1.0
            if area[c] > area_max[c]:
                area_max[c] = area[c]
            if area[c] > 0.0 or wall_heat[c] > 0.0:
                ratio = amplitude / quench_limit[c]
                wall_heat[c] += dt * (heating * area[c] * ratio * ratio - wall_heat[c] / cooling_time)
            if wall_heat[c] > max_wall_heat:
                wall_heat[c] = max_wall_heat
            elif wall_heat[c] < 0.0:
                wall_heat[c] = 0.0
            # mechanical modes driven by |V|^2
            u = amplitude * amplitude
            for m in range(n_modes):
                x0 = mode_state[c, m, 0]
                x1 = mode_state[c, m, 1]
                mode_state[c, m, 0] = mode_phi[c, m, 0, 0] * x0 + mode_phi[c, m, 0, 1] * x1 + mode_gam[c, m, 0] * u
                mode_state[c, m, 1] = mode_phi[c, m, 1, 0] * x0 + mode_phi[c, m, 1, 1] * x1 + mode_gam[c, m, 1] * u
    n_stats = max(n_stats, 1)
    return probe, forward, reflected, q0_min, rate_sum / n_stats, detune_sum / n_stats, area_max
