"""`identify(batch, method=...)`: per (pulse, cavity) identification of a PulseBatch.

Methods
-------
``subspace``
    The paper's black-box model (section III.C): a real 2-input 2-output state-space model of
    order 2 with disturbance matrix K, identified by PO-MOESP from ``[Re F, Im F]`` and
    ``[Re V, Im V]``. The waveform is first averaged over blocks of ``decimation`` samples
    (32 us by default) from the start of the RF pulse to the end of the record, with
    ``block_rows`` 5 by default: at 1 MHz, 10 block rows span only 10 us of a 1.1 ms time
    constant and the estimate is poor (the second pole drifts to a meaningless value). What
    matters is the time a block-row window spans, 160 us here; 16 us x 10 block rows spans
    the same and gives the same bias and spread on simulated pulses (-210 / 44 Hz against
    -201 / 41 Hz, 32 cavities x 20 pulses), but 32 us x 5 keeps 40 x 40 instead of 80 x 80
    matrices: a station pulse in half the time. The record keeps ~56 samples, above the 49
    that 5 block rows need.
``greybox``
    The grey-box model of eq. 2-5 (constant ``w12``, ``dw`` and complex drive gain) fitted by
    prediction-error minimisation of the simulated output (scipy ``least_squares``), the paper's
    slower alternative. One optimisation per pulse and cavity.
``physics``
    The energy balance of the complex first-order model, least squares over the pulse
    (:mod:`socc.sysid.physics`): half bandwidth independent of the detuning.
``inverse``
    Intra-pulse ``w12(t)``, ``dw(t)`` from the inverse cavity equation with the drive gain of
    the pulse's own physics fit (or a given one); the pulse-level values are the
    ``|V|^2``-weighted means over the RF pulse, and ``half_bandwidth_late`` the mean over the
    last quarter of the RF pulse, where a quench grows.

Every method reports the fit to prediction and to simulation (NRMSE, %, per I and Q
channel; paper section III.F). Pulses that are not ``ok`` (see :mod:`pulse_status`) get NaN.
"""

from __future__ import annotations

import cmath
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .._threads import for_runs, runs

from ..errors import IdentificationError
from ..pulses import PulseBatch
from .calibration import calibrate, reference_plane_mismatch, rf_windows
from .physics import inverse_summary, physics_fit
from .pulse_status import STATUS_OK, pulse_status, scan_pulses

__all__ = ["identify", "Identification", "METHODS", "nrmse_fit"]

METHODS = ("subspace", "greybox", "physics", "inverse")


@dataclass(frozen=True)
class Identification:
    """Per (pulse, cavity) results; arrays shaped (n_pulses, n_cavities[, ...]).

    Attributes
    ----------
    method : str
    eigenvalues : complex, (..., 2)
        Continuous-time eigenvalues, rad/s, ``[lambda_1, lambda_2]`` with
        ``Im(lambda_1) >= Im(lambda_2)`` (``lambda_1 = -w12 + j|dw|`` for a cavity).
    half_bandwidth, detuning : float, rad/s
    fit_prediction, fit_simulation : float, (..., 2)
        NRMSE fit in % of the I and Q probe channels (100 % = perfect).
    status : str
        ``ok``, ``no-rf`` or ``invalid``.
    drive_gain : complex
        ``g`` of ``dV/dt = (-w12 + j dw) V + g F`` (NaN for ``subspace``).
    extra : dict
        Method-specific arrays (``half_bandwidth_late``, traces, models).
    """

    method: str
    eigenvalues: np.ndarray
    half_bandwidth: np.ndarray
    detuning: np.ndarray
    fit_prediction: np.ndarray
    fit_simulation: np.ndarray
    status: np.ndarray
    drive_gain: np.ndarray
    extra: dict = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        return (self.status == STATUS_OK) & np.isfinite(self.half_bandwidth)


def nrmse_fit(measured, modelled, mask=None):
    """``100 (1 - ||y - y_model|| / ||y - mean(y)||)`` per channel, over ``mask`` (time axis last)."""
    measured = np.asarray(measured, float)
    modelled = np.asarray(modelled, float)
    w = np.ones(measured.shape) if mask is None else np.broadcast_to(mask, measured.shape).astype(float)
    count = np.maximum(w.sum(-1, keepdims=True), 1)
    mean = (w * measured).sum(-1, keepdims=True) / count
    with np.errstate(all="ignore"):
        return 100 * (1 - np.sqrt((w * (measured - modelled) ** 2).sum(-1)) / np.sqrt((w * (measured - mean) ** 2).sum(-1)))


def _iq(x):
    return np.stack([x.real, x.imag], axis=-2)


def _complex_model_outputs(probe, forward, lam, gain, sample_time):
    """Simulation (from the measured V[0]) and one-step prediction of ``dV/dt = lam V + g F``.

    Both use the exact ZOH discretisation; one compiled call simulates the whole batch.
    """
    from ..cavity._kernels import cavity_zoh

    n = probe.shape[-1]
    p = np.exp(lam * sample_time)
    with np.errstate(all="ignore"):
        b = np.where(np.abs(lam) > 0, (p - 1) / lam, sample_time) * gain
    prediction = np.full(probe.shape, np.nan + 0j)
    prediction[..., 1:] = p[..., None] * probe[..., :-1] + b[..., None] * forward[..., :-1]
    finite = np.isfinite(lam) & np.isfinite(gain)
    lam_ok = np.where(finite, lam, 0.0)
    drive = np.where(finite[..., None], forward * np.where(finite, gain, 0.0)[..., None], 0.0)
    flat = lambda x: np.ascontiguousarray(x.reshape(-1, n))
    rate = np.broadcast_to(-lam_ok.real[..., None], probe.shape)
    detune = np.broadcast_to(lam_ok.imag[..., None], probe.shape)
    simulation = cavity_zoh(flat(drive.astype(np.complex128)), flat(rate), flat(detune),
                            np.full(drive.size // n, 0.5), sample_time,
                            np.ascontiguousarray(probe[..., 0].reshape(-1))).reshape(probe.shape)
    simulation[~finite] = np.nan
    return simulation, prediction


def _fits(probe, simulation, prediction, mask):
    return (nrmse_fit(_iq(probe), _iq(np.nan_to_num(prediction)), mask[..., None, :]),
            nrmse_fit(_iq(probe), _iq(np.nan_to_num(simulation)), mask[..., None, :]))


def _pair(w12, dw):
    return np.stack([-w12 + 1j * np.abs(dw), -w12 - 1j * np.abs(dw)], axis=-1)


def _prepare_forward(batch, calibration):
    """Forward signal to use: calibrated where needed (decided per pulse and cavity)."""
    forward = batch.forward
    if calibration is False or batch.reflected is None:
        return forward, None
    if calibration == "auto":
        needed = reference_plane_mismatch(batch.probe, batch.forward, batch.reflected) > 0.02
    else:
        needed = np.ones(batch.shape[:2], bool)
    if not needed.any():
        return forward, None
    amplitude = np.abs(np.nan_to_num(batch.forward))
    common = (amplitude / np.maximum(amplitude.max(-1, keepdims=True), 1e-300)).mean(axis=1, keepdims=True)
    on, decay = rf_windows(common)
    index = np.nonzero(needed)
    on_b = np.broadcast_to(on, batch.shape)[index]
    decay_b = np.broadcast_to(decay, batch.shape)[index]
    cal = calibrate(batch.probe[index], batch.forward[index], batch.reflected[index], batch.sample_time,
                    rf_mask=(on_b, decay_b))
    calibrated, _ = cal.apply(batch.forward[index], batch.reflected[index])
    forward = forward.copy()
    forward[index] = calibrated.astype(forward.dtype)
    return forward, (needed, cal)


def identify(batch: PulseBatch, method: str = "physics", *, calibration="auto", decimation=None,
             block_rows=5, order=2, window=None, drive_gain=None, keep_traces=False, fits=True,
             scan=None, cavity=None) -> Identification:
    """Identify every (pulse, cavity) of ``batch`` with one of ``METHODS``.

    Parameters
    ----------
    batch : PulseBatch
    method : {"subspace", "greybox", "physics", "inverse"}
    calibration : "auto", True, False
        Calibrate forward/reflected from the pulses (:func:`socc.sysid.calibrate`) before the
        estimators: ``"auto"`` when ``probe != forward + reflected`` by more than 2 %.
    decimation : int, optional
        Block averaging before ``subspace``/``greybox`` (default 32 us worth of samples for
        ``subspace``, 4 us for ``greybox``).
    block_rows, order : int
        Subspace parameters (default 5 block rows, see above; the paper's order 2).
    window : int, optional
        Window of the physics estimators (default 32 us worth of samples).
    drive_gain : complex array, optional
        Known drive gain for ``inverse`` (broadcast to (n_pulses, n_cavities)).
    keep_traces : bool
        Keep the intra-pulse traces of ``inverse`` in ``extra``.
    fits : bool
        Compute the fit to prediction and to simulation (default True; a detector that
        needs only the eigenvalues saves the simulation).
    scan : tuple, optional
        The result of :func:`socc.sysid.pulse_status.scan_pulses` for this batch, if the
        caller has it already (it only depends on the waveforms).
    cavity : CavityParameters, optional
        The cavity type (R/Q and active length; default TESLA), used when the batch carries a
        beam current: the beam is then a known input of every method (the term
        ``-k_b I e^(j phi)`` of the energy balance; for ``subspace``, the forward wave with the
        same effect is added to the forward wave).
    """
    if not isinstance(batch, PulseBatch):
        raise IdentificationError(f"identify needs a PulseBatch, got {type(batch).__name__}")
    if method not in METHODS:
        raise IdentificationError(f"unknown method {method!r}; expected one of {METHODS}")
    scan = scan_pulses(batch.probe, batch.forward) if scan is None else scan
    status = pulse_status(batch.probe, batch.forward, scan=scan)
    ok = status == STATUS_OK
    forward, cal = _prepare_forward(batch, calibration)
    if ok.all():
        probe = batch.probe
    else:  # bad pulses become zeros: no estimator reads NaN, their results are masked below
        probe = np.where(ok[..., None], batch.probe, 0)
        forward = np.where(ok[..., None], forward, 0)
    ts = batch.sample_time
    start, stop = scan[4], scan[5]
    extra = {}
    if cal is not None:
        extra["calibration"] = cal
    current, beam_h = _beam_inputs(batch, probe, cavity)
    if method in ("physics", "inverse", "greybox"):
        if method == "inverse" and drive_gain is not None:  # the gain is given: no fit needed for it
            w12 = dw = gain = None
        else:
            fit = physics_fit(probe, forward, ts, window=window, beam=current, beam_gain=beam_h)
            w12, dw, gain = fit["half_bandwidth"], fit["detuning"], fit["drive_gain"]
        if method == "greybox":
            w12, dw, gain = _greybox(probe, forward, ts, w12, dw, gain, ok, start, decimation)
        if method == "inverse":
            g = gain if drive_gain is None else _broadcast_gain(drive_gain, status.shape)
            (w12, dw, w12_late, dw_late), traces = inverse_summary(probe, forward, ts, g, start, stop,
                                                                    window=window, keep_traces=keep_traces,
                                                                    beam=current, beam_gain=beam_h)
            extra["half_bandwidth_late"], extra["detuning_late"] = w12_late, dw_late
            if keep_traces:
                extra["half_bandwidth_trace"], extra["detuning_trace"] = traces
            gain = g
        lam = -w12 + 1j * dw
        if fits:
            simulation, prediction = _complex_model_outputs(probe, forward, lam, gain, ts)
            record = np.arange(batch.n_samples) >= start[..., None]
            fit_prediction, fit_simulation = _fits(probe, simulation, prediction, record)
        else:
            fit_prediction = np.full(status.shape + (2,), np.nan)
            fit_simulation = fit_prediction.copy()
        eigenvalues = _pair(w12, dw)
    else:
        if current is not None:
            forward = _beam_free_forward(probe, forward, ts, window, current, beam_h)
        eigenvalues, w12, dw, fit_prediction, fit_simulation, model = _subspace(
            probe, forward, ts, start, ok, decimation, block_rows, order, fits)
        gain = np.full(status.shape, np.nan + 0j)
        extra["model"] = model
    bad = ~ok | ~np.isfinite(w12)
    for array in (w12, dw):
        array[bad] = np.nan
    eigenvalues[bad] = np.nan
    fit_prediction[bad] = np.nan
    fit_simulation[bad] = np.nan
    status = np.where(ok & ~np.isfinite(w12), "invalid", status)
    return Identification(method=method, eigenvalues=eigenvalues, half_bandwidth=w12, detuning=dw,
                          fit_prediction=fit_prediction, fit_simulation=fit_simulation, status=status,
                          drive_gain=np.asarray(gain), extra=extra)


def _beam_inputs(batch, probe, cavity):
    """Beam current per cavity (mA) and each cavity-pulse's beam gain, or (None, None)."""
    if not batch.has_beam:
        return None, None
    from ..cavity import TESLA
    from .physics import beam_constant, beam_gain

    cavity = TESLA if cavity is None else cavity
    current = np.broadcast_to(batch.beam_current[:, None, :], batch.shape)
    return current, beam_gain(probe, current, beam_constant(batch.f0_hz, cavity.r_over_q, cavity.active_length))


def _beam_free_forward(probe, forward, ts, window, current, beam_h):
    """The forward wave that drives the field as forward and beam together do: with
    ``dV/dt = lambda V + g F - h I``, ``F - (h / g) I`` (``g`` from the pulse's physics fit).
    The subspace model keeps its two inputs, block rows and decimation with and without beam,
    so its eigenvalues stay comparable with a reference learnt without beam."""
    g = physics_fit(probe, forward, ts, window=window, beam=current, beam_gain=beam_h)["drive_gain"]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(np.isfinite(beam_h) & (np.abs(g) > 0), beam_h / g, 0.0)
    return forward - ratio[..., None] * current


def _broadcast_gain(drive_gain, shape):
    try:
        return np.broadcast_to(np.asarray(drive_gain, complex), shape)
    except (ValueError, TypeError):
        raise IdentificationError(f"drive_gain shaped {np.shape(drive_gain)} does not broadcast to the batch's "
                                  f"(n_pulses, n_cavities) = {shape}") from None


def _decimate(x, q, start):
    """Block means of ``x[..., start:]`` (per entry start), shape (..., n_blocks)."""
    n = x.shape[-1]
    s0 = int(np.min(start)) if np.size(start) else 0
    # a common start keeps the batch rectangular; earlier samples only add zeros (RF off)
    n_blocks = (n - s0) // q
    flat = np.ascontiguousarray(x.reshape(-1, n))
    if flat.dtype not in (np.complex64, np.complex128):
        flat = flat.astype(np.complex128)
    out = np.empty((flat.shape[0], n_blocks), np.complex128)
    _block_means_runs(flat, s0, q, n_blocks, out, runs(flat.shape[0]))
    return out.reshape(x.shape[:-1] + (n_blocks,)), s0


def _block_means_runs(x, start, q, n_blocks, out, n_runs):
    for_runs(_block_means, x.shape[0], n_runs, x, int(start), int(q), int(n_blocks), out)


@njit(cache=True, nogil=True)
def _block_means(lo, hi, x, start, q, n_blocks, out):
    inv = 1.0 / q
    q4 = q // 4 * 4
    for b in range(lo, hi):
        for j in range(n_blocks):
            # four partial sums: one chain of q additions is bound by their latency
            r0 = r1 = r2 = r3 = i0 = i1 = i2 = i3 = 0.0
            first = start + j * q
            for k in range(first, first + q4, 4):
                v0, v1, v2, v3 = x[b, k], x[b, k + 1], x[b, k + 2], x[b, k + 3]
                r0 += v0.real
                r1 += v1.real
                r2 += v2.real
                r3 += v3.real
                i0 += v0.imag
                i1 += v1.imag
                i2 += v2.imag
                i3 += v3.imag
            for k in range(first + q4, first + q):
                r0 += x[b, k].real
                i0 += x[b, k].imag
            out[b, j] = complex(((r0 + r1) + (r2 + r3)) * inv, ((i0 + i1) + (i2 + i3)) * inv)


def _subspace(probe, forward, ts, start, ok, decimation, block_rows, order, fits=True):
    from .regression import estimate_initial_state
    from .subspace import minimum_samples, moesp

    q = max(1, int(round(32e-6 / ts))) if decimation is None else int(decimation)
    v, s0 = _decimate(probe, q, start)
    f, _ = _decimate(forward, q, start)
    needed = minimum_samples(block_rows, 2, 2)
    if v.shape[-1] < needed:
        raise IdentificationError(
            f"after decimation by {q} only {v.shape[-1]} samples remain; {block_rows} block rows need {needed}")
    u, y = _iq(f), _iq(v)
    model = moesp(u, y, order=order, block_rows=block_rows, sample_time=q * ts, input_matrices=fits,
                  all_singular_values=fits)
    if model.order == 2 and model.C.shape[-2] == 2:  # lambda_1 has the larger imaginary part
        shape = model.A.shape[:-2]
        flat = lambda x: np.ascontiguousarray(x.reshape((-1, 2, 2)))
        eig, sense = _order2_poles(flat(model.A), flat(model.C), model.sample_time)
        eig, sense = eig.reshape(shape + (2,)), sense.reshape(shape)
    else:
        eig = model.eigenvalues()
        eig = np.take_along_axis(eig, np.argsort(-eig.imag, axis=-1), axis=-1)
        # the sign of the detuning from the rotation sense in the output basis (C A C^-1)
        sense = _rotation_sense(model.A, model.C)
    w12 = -eig.real.mean(-1)
    dw = np.abs(eig[..., 0].imag) * np.where(sense == 0, 1, sense)
    valid = model.valid & ok
    fit_p = np.full(ok.shape + (2,), np.nan)
    fit_s = np.full(ok.shape + (2,), np.nan)
    if fits and np.any(valid):
        idx = np.nonzero(valid)
        sub = lambda a: a[idx]
        from .model import StateSpaceModel

        part = StateSpaceModel(**{k: sub(getattr(model, k)) for k in (
            "A", "B", "C", "D", "K", "state_covariance", "output_covariance", "cross_covariance",
            "innovation_covariance", "singular_values")}, sample_time=model.sample_time, valid=sub(model.valid))
        mask = np.ones(v.shape[-1], bool)
        has_k = np.all(np.isfinite(part.K), axis=(-2, -1))
        prediction = np.full(sub(y).shape, np.nan)
        if has_k.any():
            kpart = StateSpaceModel(**{k: getattr(part, k)[has_k] for k in (
                "A", "B", "C", "D", "K", "state_covariance", "output_covariance", "cross_covariance",
                "innovation_covariance", "singular_values")}, sample_time=part.sample_time)
            prediction[has_k] = kpart.predict(sub(u)[has_k], sub(y)[has_k])
        x0 = estimate_initial_state(part, sub(u), sub(y))
        simulation = part.simulate(sub(u), x0)
        fit_p[idx] = nrmse_fit(sub(y), np.nan_to_num(prediction), mask)
        fit_s[idx] = nrmse_fit(sub(y), simulation, mask)
    return eig, w12, dw, fit_p, fit_s, model


@njit(cache=True, nogil=True)
def _order2_poles(A, C, sample_time):
    """For 2 x 2 ``A`` and ``C`` (batch, 2, 2): the continuous poles ``log(z) / Ts`` with
    ``lambda_1`` the one of larger imaginary part (as ``StateSpaceModel.eigenvalues`` orders
    ``z``, then swapped where ``log`` reverses it), and :func:`_rotation_sense`, in one pass."""
    batch = A.shape[0]
    eig = np.empty((batch, 2), np.complex128)
    sense = np.zeros(batch)
    for b in range(batch):
        a, bb, c, d = A[b, 0, 0], A[b, 0, 1], A[b, 1, 0], A[b, 1, 1]
        root = cmath.sqrt(complex(0.25 * (a - d) ** 2 + bb * c, 0.0))
        half = 0.5 * (a + d)
        z0, z1 = half + root, half - root
        i0, i1 = round(z0.imag, 12), round(z1.imag, 12)
        if i1 < i0 or (i1 == i0 and z1.real < z0.real):
            z0, z1 = z1, z0
        if not (z0 == z0 and z1 == z1):  # NaN model (invalid pulse)
            eig[b, 0] = eig[b, 1] = complex(np.nan, np.nan)
            continue
        l0 = cmath.log(z0) / sample_time if z0 != 0 else complex(-np.inf, 0.0)
        l1 = cmath.log(z1) / sample_time if z1 != 0 else complex(-np.inf, 0.0)
        if l1.imag > l0.imag:
            l0, l1 = l1, l0
        eig[b, 0], eig[b, 1] = l0, l1
        c00, c01, c10, c11 = C[b, 0, 0], C[b, 0, 1], C[b, 1, 0], C[b, 1, 1]
        m00, m01 = c00 * a + c01 * c, c00 * bb + c01 * d  # C A
        m10, m11 = c10 * a + c11 * c, c10 * bb + c11 * d
        turn = (m10 * c11 - m11 * c10) - (m01 * c00 - m00 * c01)
        det = c00 * c11 - c01 * c10
        if turn == turn and det == det:
            sense[b] = np.sign(turn) * np.sign(det)
    return eig, sense


def _rotation_sense(A, C):
    """Sign of the rotation of ``C A C^-1`` (the dynamics in the I/Q output basis): +1 when
    the field turns counter-clockwise. For a square 2 x 2 ``C`` through its adjugate
    (``C^-1 = adj(C) / det C``), otherwise through the pseudo-inverse; 0 where undefined."""
    with np.errstate(all="ignore"):
        if C.shape[-2:] == (2, 2) and A.shape[-2:] == (2, 2):
            m = C @ A
            c00, c01, c10, c11 = C[..., 0, 0], C[..., 0, 1], C[..., 1, 0], C[..., 1, 1]
            # (C A adj C)[1, 0] - (C A adj C)[0, 1], adj C = [[c11, -c01], [-c10, c00]]
            turn = (m[..., 1, 0] * c11 - m[..., 1, 1] * c10) - (m[..., 0, 1] * c00 - m[..., 0, 0] * c01)
            sense = np.sign(turn) * np.sign(c00 * c11 - c01 * c10)
        else:
            physical = np.full(A.shape[:-2] + (C.shape[-2], C.shape[-2]), np.nan)
            finite = np.all(np.isfinite(C), axis=(-2, -1)) & np.all(np.isfinite(A), axis=(-2, -1))
            physical[finite] = C[finite] @ A[finite] @ np.linalg.pinv(C[finite])
            sense = np.sign(physical[..., 1, 0] - physical[..., 0, 1])
    return np.nan_to_num(sense)


def _greybox(probe, forward, ts, w12, dw, gain, ok, start, decimation):
    """Prediction-error fit of the constant-coefficient model per pulse (scipy least_squares)."""
    from scipy.optimize import least_squares

    from ..cavity._kernels import cavity_zoh

    q = max(1, int(round(4e-6 / ts))) if decimation is None else int(decimation)
    out_w12, out_dw, out_g = w12.copy(), dw.copy(), gain.copy()
    for index in zip(*np.nonzero(ok & np.isfinite(w12))):
        k0 = int(start[index])
        v = probe[index][k0:]
        f = forward[index][k0:]
        n = (v.size // q) * q
        v_blocks = v[:n].reshape(-1, q).mean(-1)
        f_blocks = f[:n].reshape(-1, q).mean(-1)
        v0 = v_blocks[0]

        def residual(theta):
            lam_re, lam_im, g_re, g_im = theta
            sim = cavity_zoh(np.ascontiguousarray(f_blocks[None] * complex(g_re, g_im)),
                             np.full((1, f_blocks.size), -lam_re), np.full((1, f_blocks.size), lam_im),
                             np.array([0.5]), q * ts, np.array([v0]))[0]
            err = sim - v_blocks
            return np.concatenate([err.real, err.imag])

        x0 = np.array([-w12[index], dw[index], gain[index].real, gain[index].imag])
        try:
            result = least_squares(residual, x0, x_scale=np.abs(x0) + 1.0, method="lm", max_nfev=200)
        except (ValueError, np.linalg.LinAlgError):
            continue
        out_w12[index], out_dw[index] = -result.x[0], result.x[1]
        out_g[index] = complex(result.x[2], result.x[3])
    return out_w12, out_dw, out_g
