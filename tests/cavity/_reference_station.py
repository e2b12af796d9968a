"""A plain-Python transcription of the station kernel, the reference that
``socc.cavity._kernels.station_pulse`` (compiled, vectorised over cavities) must reproduce."""

import cmath
import math

import numpy as np


def _zoh_step(v, forward, rate, detune, ext, dt):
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


def _rapp(x, saturation, smoothness):
    magnitude = abs(x)
    if magnitude == 0.0 or saturation <= 0.0:
        return x
    r = magnitude / saturation
    return x / (1.0 + r ** (2.0 * smoothness)) ** (0.5 / smoothness)


def station_pulse(
    dt, feedforward, setpoint, feedback_gate, rf_gate, kp, ki, delay, saturation, smoothness,
    distribution, vs_weight, w0, ext, inv_q0_nominal, detune_offset,
    mode_phi, mode_gam, mode_state,
    quench_limit, growth, seed, inv_normal_q, latch, sustain, collapse_time, heating,
    cooling_time, max_wall_heat, wall_heat,
    noise, table, noise_scale, probe_glitch, forward_calibration, stats_start, stats_stop, beam_drive,
):
    """The station kernel as it was before it was vectorised (socc 2026-12), in plain Python."""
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
