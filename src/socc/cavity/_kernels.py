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
    initial (n_cav, n_modes, 2). The cavities are the inner loop (independent, so it
    vectorises; over samples each step waits for the one before).
    """
    n_cav, n_samples = field_squared.shape
    n_modes = phi.shape[1]
    out = np.zeros((n_cav, n_samples))
    x0 = np.zeros(n_cav)
    x1 = np.zeros(n_cav)
    for m in range(n_modes):
        for c in range(n_cav):
            x0[c] = initial[c, m, 0]
            x1[c] = initial[c, m, 1]
        for k in range(n_samples):
            for c in range(n_cav):
                a = x0[c]
                b = x1[c]
                u = field_squared[c, k]
                out[c, k] += a
                x0[c] = phi[c, m, 0, 0] * a + phi[c, m, 0, 1] * b + gam[c, m, 0] * u
                x1[c] = phi[c, m, 1, 0] * a + phi[c, m, 1, 1] * b + gam[c, m, 1] * u
    return out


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

    Each sample is a few passes over the cavities on state held as arrays of reals (field,
    mechanical modes), so that the field step and the modes compile to vector instructions;
    the field step is :func:`_zoh_step`'s in real arithmetic, the quench (eq. 1) is computed
    only where a zone, a warm wall or a field near the limit asks for it. Helpers are written
    inline: each compiled helper costs a new user's first run 0.2-0.5 s.
    ``tests/cavity/test_station_kernel.py`` checks it against a plain transcription.
    """
    n_cav, n_samples = detune_offset.shape
    n_modes = mode_phi.shape[1]
    probe = np.empty((n_cav, n_samples), dtype=np.complex128)
    forward = np.empty((n_cav, n_samples), dtype=np.complex128)
    reflected = np.empty((n_cav, n_samples), dtype=np.complex128)
    # state as arrays of reals, so that the per-cavity passes vectorise
    fr = np.zeros(n_cav)
    fi = np.zeros(n_cav)
    amp2 = np.zeros(n_cav)
    area = np.zeros(n_cav)
    inv_q0_max = np.zeros(n_cav)
    rate_sum = np.zeros(n_cav)
    detune_sum = np.zeros(n_cav)
    area_max = np.zeros(n_cav)
    x0 = np.zeros((n_modes, n_cav))
    x1 = np.zeros((n_modes, n_cav))
    for m in range(n_modes):
        for c in range(n_cav):
            x0[m, c] = mode_state[c, m, 0]
            x1[m, c] = mode_state[c, m, 1]
    dr = np.zeros(n_cav)  # the drive each field sees (incident wave less the beam's share)
    di = np.zeros(n_cav)
    step_size = np.zeros(n_cav)  # |a Ts|^2 of this sample's step
    step_rate = np.zeros(n_cav)
    step_detune = np.zeros(n_cav)
    old_re = np.zeros(n_cav)
    old_im = np.zeros(n_cav)
    base_rate = np.zeros(n_cav)
    inv_q0_rate = 0.5 * w0 * inv_normal_q
    hot = np.zeros(n_cav)  # 1.0 where the wall is warm
    alert2 = np.zeros(n_cav)
    for c in range(n_cav):
        base_rate[c] = ext[c] + 0.5 * w0 * inv_q0_nominal[c]
        alert2[c] = (sustain * quench_limit[c]) ** 2
        hot[c] = 1.0 if wall_heat[c] > 0.0 else 0.0
    has_beam = False
    for k in range(n_samples):
        if beam_drive[k] != 0.0:
            has_beam = True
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
        s = noise_scale[0]
        for c in range(n_cav):
            measured = complex(fr[c], fi[c]) + probe_glitch[c, k] + s[c] * complex(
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
        klystron = drive * rf_gate[k]  # Rapp's saturation model
        magnitude = abs(klystron)
        if magnitude > 0.0 and saturation > 0.0:
            klystron = klystron / (1.0 + (magnitude / saturation) ** (2.0 * smoothness)) ** (0.5 / smoothness)
        in_stats = stats_start <= k < stats_stop
        if in_stats:
            n_stats += 1
        s1 = noise_scale[1]
        s2 = noise_scale[2]
        b = beam_drive[k]
        for c in range(n_cav):
            incident = distribution[c] * klystron
            forward[c, k] = forward_calibration[c] * incident + s1[c] * complex(
                table[noise[1, k, c, 0]], table[noise[1, k, c, 1]])
            reflected[c, k] = complex(fr[c], fi[c]) - incident + s2[c] * complex(
                table[noise[2, k, c, 0]], table[noise[2, k, c, 1]])
            if has_beam:
                incident = incident - b / (2.0 * ext[c])
            dr[c] = incident.real
            di[c] = incident.imag
        # detuning: offset + Lorentz-force modes
        for c in range(n_cav):
            step_detune[c] = detune_offset[c, k]
        for m in range(n_modes):
            for c in range(n_cav):
                step_detune[c] += x0[m, c]
        stats_weight = 1.0 if in_stats else 0.0
        # field step: _zoh_step's Taylor series in real arithmetic (no branch: it vectorises)
        for c in range(n_cav):
            detune = step_detune[c]
            rate = base_rate[c] + area[c] * inv_q0_rate
            rate_sum[c] += stats_weight * rate
            detune_sum[c] += stats_weight * detune
            vr = fr[c]
            vi = fi[c]
            amp2[c] = vr * vr + vi * vi
            xr = -rate * dt
            xi = detune * dt
            # series(x) = sum x^n/(n+1)!, n = 0..5, by Horner
            sr = 1.0 / 720.0 * xr + 1.0 / 120.0
            si = 1.0 / 720.0 * xi
            tr = xr * sr - xi * si + 1.0 / 24.0
            ti = xr * si + xi * sr
            sr = xr * tr - xi * ti + 1.0 / 6.0
            si = xr * ti + xi * tr
            tr = xr * sr - xi * si + 0.5
            ti = xr * si + xi * sr
            sr = xr * tr - xi * ti + 1.0
            si = xr * ti + xi * tr
            pr = 1.0 + xr * sr - xi * si
            pi = xr * si + xi * sr
            gr = 2.0 * ext[c] * dt * sr
            gi = 2.0 * ext[c] * dt * si
            fr[c] = pr * vr - pi * vi + gr * dr[c] - gi * di[c]
            fi[c] = pr * vi + pi * vr + gr * di[c] + gi * dr[c]
            step_size[c] = xr * xr + xi * xi
            step_rate[c] = rate
            old_re[c] = vr
            old_im[c] = vi
        for c in range(n_cav):
            if step_size[c] >= 2.5e-5:  # beyond the series' range (slow sampling, large detuning)
                a = complex(-step_rate[c], step_detune[c])
                p = cmath.exp(a * dt)
                v = p * complex(old_re[c], old_im[c]) + (p - 1.0) / a * 2.0 * ext[c] * complex(dr[c], di[c])
                fr[c] = v.real
                fi[c] = v.imag
            zone = area[c]
            if k >= stats_start:
                inv_q0 = inv_q0_nominal[c] + zone * inv_normal_q
                if inv_q0 > inv_q0_max[c]:
                    inv_q0_max[c] = inv_q0
            if zone > 0.0 or hot[c] > 0.0 or amp2[c] > alert2[c]:
                # the normal-conducting zone and the wall heat (eq. 1)
                heat = wall_heat[c]
                amplitude = math.sqrt(amp2[c])
                local_limit = quench_limit[c] * (math.sqrt(1.0 - heat) if heat > 0.0 else 1.0)
                e = amplitude / local_limit
                theta = sustain + (1.0 - sustain) / (1.0 + zone / latch)
                if e > theta:
                    zone = (zone + seed) * math.exp(growth * (e * e - theta * theta) * dt) - seed
                elif zone > 0.0:  # a zone below threshold collapses
                    zone = zone * math.exp(max(growth * (e * e - theta * theta), -1.0 / collapse_time) * dt)
                if zone > 1.0:
                    zone = 1.0
                if zone > 0.0 or heat > 0.0:
                    ratio = amplitude / quench_limit[c]
                    heat += dt * (heating * zone * ratio * ratio - heat / cooling_time)
                heat = min(max(heat, 0.0), max_wall_heat)
                area[c] = zone
                wall_heat[c] = heat
                hot[c] = 1.0 if heat > 0.0 else 0.0
                if zone > area_max[c]:
                    area_max[c] = zone
        for m in range(n_modes):
            for c in range(n_cav):
                u = amp2[c]
                a = x0[m, c]
                bb = x1[m, c]
                x0[m, c] = mode_phi[c, m, 0, 0] * a + mode_phi[c, m, 0, 1] * bb + mode_gam[c, m, 0] * u
                x1[m, c] = mode_phi[c, m, 1, 0] * a + mode_phi[c, m, 1, 1] * bb + mode_gam[c, m, 1] * u
    for m in range(n_modes):
        for c in range(n_cav):
            mode_state[c, m, 0] = x0[m, c]
            mode_state[c, m, 1] = x1[m, c]
    q0_min = np.full(n_cav, np.inf)
    for c in range(n_cav):
        if inv_q0_max[c] > 0.0:
            q0_min[c] = 1.0 / inv_q0_max[c]
    n_stats = max(n_stats, 1)
    return probe, forward, reflected, q0_min, rate_sum / n_stats, detune_sum / n_stats, area_max
