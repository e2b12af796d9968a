"""Physics-based estimators of half bandwidth and detuning, batched.

Both rest on the cavity equation ``dV/dt = (-w12 + j dw) V + g F`` (``g = 2 w12ext`` for
calibrated signals; socc estimates it, complex, so a forward-calibration error does not bias
``w12``). Sample by sample, the exact zero-order-hold step ``V[j+1] = exp(lambda Ts) V[j] +
(exp(lambda Ts) - 1)/lambda g F[j]`` is the trapezoidal relation
``V[j+1] - V[j] = Ts lambda (V[j] + V[j+1])/2 + Ts g F[j]`` up to ``(lambda Ts)^2 / 12`` relative,
with a constant ``g`` even when ``lambda`` changes from sample to sample (the pole it gives,
``(2/Ts) tanh(lambda Ts/2)``, is mapped back exactly; the plain form
``V[j+1] - V[j] = (exp(lambda Ts) - 1) V[j] + ...`` has a drive gain that moves with the detuning,
which biased ``w12`` by 0.1-0.25 Hz under a 400 Hz Lorentz-force swing). Summed over a window
of ``W`` samples centred at ``k``::

    D[k] = (V[k+h] - V[k-h]) / (W Ts) = lambda Vm[k] + g Fbar[k],   Vm = Vbar + D Ts / 2,

with the window means ``Vbar``, ``Fbar`` over ``[k-h, k-h+W)`` (``h = W // 2``; ``V[k+h]`` reads
``V[k-h+W]`` for an odd ``W``) and ``Vm`` the mean of the step midpoints. Multiplying
by ``conj(Vm)`` and taking the real part removes the detuning exactly (the energy balance
``d|V|^2/dt / 2 = -w12 |V|^2 + Re(g V* F)``)::

    Re(Vm* D) = -w12 |Vm|^2 + Re(g) Re(Vm* Fbar) - Im(g) Im(Vm* Fbar).

What is left of a fast detuning change is the variation of ``lambda`` within the window, a bias
that grows with ``W^2`` (0.03 Hz at 32 us for a 400 Hz swing, noise-free).

* ``physics``: least squares of this real equation over the pulse (fill, flattop and decay,
  where ``|Vbar|`` exceeds 5 % of its peak) for ``w12``, ``Re g``, ``Im g``; the detuning
  follows from the imaginary part, ``Im(Vm* (D - g Fbar)) = dw |Vm|^2``. Because the
  detuning drops out, a Lorentz-force swing of hundreds of Hz within the pulse does not bias
  ``w12``. The window averages the probe noise (the noise bias of ``|Vbar|^2`` is
  ``sigma^2 / W``, below 1e-7 relative), so no instrument is needed.
* ``inverse``: the same equations solved sample by sample with ``g`` known (from the
  reference pulses or the pulse's own fit): intra-pulse ``w12(t)`` and ``dw(t)``
  (Bellandi et al., IEEE TNS 68 (2021) 385), which show a quench growing within one pulse.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..errors import IdentificationError
from .._threads import for_runs, runs
from ._energy_fit import _fit_kernel
from ._inverse_trace import PEAK_STRIDE, trace_row, trace_scratch

__all__ = ["physics_fit", "inverse_traces", "default_window", "beam_gain", "beam_constant"]


def beam_constant(f0_hz=1.3e9, r_over_q=1036.0, active_length=1.038) -> float:
    """``k_b = w0 (R/Q) / (2 L)``: the beam's term of the cavity equation per unit current,
    (MV/m)/s per mA (R/Q in linac convention, ohm; L the active length, m; 4,076 for TESLA).

    With ``dV/dt = (-w12 + j dw) V + 2 w12ext F - k_b I e^(j phi)`` (V in MV/m, I in mA), the
    beam takes ``V I`` of power on crest, and its steady field on resonance is ``(R/Q) Q_L I / L``.
    """
    return 2.0 * np.pi * float(f0_hz) * float(r_over_q) / (2.0 * float(active_length)) * 1e-9


def beam_gain(probe, beam, constant):
    """``h = k_b u`` of every waveform, ``u`` the unit phasor of its field while the beam passes
    (the beam is on crest: its term points along the field the regulation holds). ``probe``
    (..., n) complex, ``beam`` broadcastable to it (mA); NaN where there is no beam."""
    probe = np.asarray(probe)
    beam = np.broadcast_to(np.asarray(beam, float), probe.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        weighted = np.sum(np.nan_to_num(probe) * beam, axis=-1)
        return constant * weighted / np.abs(weighted)


def _beam_arrays(beam, gain, shape, n):
    """Flattened beam current (batch, n) float and gain (batch,) complex for the kernels, or
    the placeholders of a pulse without beam; and whether there is beam."""
    if beam is None:
        return np.zeros((1, 1)), np.zeros(1, np.complex128), False
    try:
        flat = np.ascontiguousarray(np.broadcast_to(np.asarray(beam, float), shape + (n,)).reshape(-1, n))
    except ValueError:
        raise IdentificationError(f"beam current shaped {np.shape(beam)} does not broadcast to the waveforms' "
                                  f"{shape + (n,)}") from None
    if not np.all(np.isfinite(flat)):
        raise IdentificationError("the beam current holds non-finite samples")
    if gain is None:
        raise IdentificationError("a beam current needs its gain (beam_gain: k_b times the field's phasor)")
    g = _per_waveform(gain, shape, "beam_gain", np.complex128)
    g = np.where(np.isfinite(g), g, 0.0)  # no beam on that pulse: no term
    return flat, np.ascontiguousarray(g), bool(np.any(flat != 0) and np.any(g != 0))


def default_window(sample_rate_hz: float) -> int:
    """Window of about 32 us (32 samples at 1 MHz), even, at least 4 samples.

    Shorter windows follow a fast Lorentz-force detuning better (the residual bias grows
    with the square of the window); longer ones average more noise. 32 us keeps the bias
    near 0.03 Hz for a 400 Hz swing (16 us: 0.007 Hz, 64 us: 0.1 Hz; noise-free pulses) and
    the spread below 0.2 Hz at 1e-3 noise.
    """
    return max(4, 2 * int(round(16e-6 * sample_rate_hz)))


def physics_fit(probe, forward, sample_time, *, window=None, threshold=0.05, stride=None, beam=None,
                beam_gain=None):
    """Half bandwidth, detuning and drive gain of every pulse (see module notes).

    Parameters
    ----------
    probe, forward : array_like, complex, shape (..., n_samples)
        Calibrated (or at least consistently scaled) probe and forward waveforms.
    sample_time : float
        Ts, s.
    window : int, optional
        Window length in samples (default :func:`default_window`).
    threshold : float
        Samples count where the windowed field exceeds this fraction of its peak.
    stride : int, optional
        Use every ``stride``-th window (default ``window // 8``): neighbouring windows
        share almost all their samples, so this costs little precision and saves time.
    beam : array_like, optional
        Beam current, mA, broadcastable to the waveforms: a known input of the cavity
        equation ``dV/dt = lambda V + g F - h I``.
    beam_gain : array_like of complex, optional
        ``h`` per waveform (:func:`beam_gain`); needed with ``beam``.

    Returns
    -------
    dict of arrays shaped (...): ``half_bandwidth``, ``detuning`` (rad/s), ``drive_gain``
    (complex, 1/s; ``2 w12ext`` when calibrated), ``samples_used``, ``residual``.
    """
    p, f, sample_time, window, shape = _waveforms(probe, forward, sample_time, window)
    stride = max(1, window // 8) if stride is None else max(1, int(stride))
    b, h, has_beam = _beam_arrays(beam, beam_gain, shape, p.shape[1])
    raw = _fit_kernel(p, f, sample_time, window, float(threshold), stride, runs(p.shape[0]), b, h, has_beam)
    # the trapezoidal pole is (2/Ts) tanh(lambda Ts / 2): exact for constant coefficients
    with np.errstate(invalid="ignore"):
        lam = np.arctanh((-raw[:, 0] + 1j * raw[:, 3]) * (0.5 * sample_time)) * (2.0 / sample_time)
    w12, dw = -lam.real, lam.imag
    return {
        "half_bandwidth": w12.reshape(shape),
        "detuning": dw.reshape(shape),
        "drive_gain": (raw[:, 1] + 1j * raw[:, 2]).reshape(shape),
        "samples_used": np.nan_to_num(raw[:, 4]).astype(int).reshape(shape),
        "residual": raw[:, 5].reshape(shape),
    }


def _waveforms(probe, forward, sample_time, window):
    """Checked, flattened, C-contiguous complex ``(batch, n_samples)`` copies-if-needed of probe
    and forward, the window in samples and the batch shape; IdentificationError names what is wrong."""
    probe = np.asarray(probe)
    forward = np.asarray(forward)
    for name, value in (("probe", probe), ("forward", forward)):
        if value.dtype.kind not in "biufc":
            raise IdentificationError(f"{name} must hold numbers, got dtype {value.dtype}")
        if value.ndim < 1 or value.shape[-1] < 1:
            raise IdentificationError(f"{name} shaped {value.shape} holds no samples")
    if probe.shape != forward.shape:
        raise IdentificationError(f"probe shaped {probe.shape} and forward shaped {forward.shape} must match")
    ts = float(sample_time)
    if not (ts > 0 and np.isfinite(ts)):
        raise IdentificationError(f"sample_time must be a positive number of seconds, got {sample_time!r}")
    n = probe.shape[-1]
    window = default_window(1.0 / ts) if window is None else window
    if not isinstance(window, (int, np.integer)) or not 2 <= window:
        raise IdentificationError(f"window must be an integer number of samples >= 2, got {window!r}")
    dtype = np.complex64 if probe.dtype == np.complex64 and forward.dtype == np.complex64 else np.complex128
    p = np.ascontiguousarray(probe.reshape(-1, n), dtype=dtype)
    f = np.ascontiguousarray(forward.reshape(-1, n), dtype=dtype)
    return p, f, ts, int(window), probe.shape[:-1]


def _per_waveform(value, shape, name, dtype):
    try:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype), shape).reshape(-1))
    except ValueError:
        raise IdentificationError(f"{name} shaped {np.shape(value)} does not broadcast to the waveforms' "
                                  f"{shape}") from None


def _inverse_kernel(probe, forward, sample_time, window, threshold, gain, w12, dw, n_runs, beam, beam_gain, has_beam):
    for_runs(_inverse_run, probe.shape[0], n_runs, probe, forward, float(sample_time), int(window), float(threshold),
             gain, w12, dw, beam, beam_gain, bool(has_beam))


@njit(cache=True, nogil=True)
def _inverse_run(lo, hi, probe, forward, sample_time, window, threshold, gain, w12, dw, beam, beam_gain, has_beam):
    blk, grid = trace_scratch(probe.shape[1], window)
    for b in range(lo, hi):
        i = b if has_beam else 0
        trace_row(probe[b], forward[b], sample_time, window, threshold, gain[b], w12[b], dw[b], 1, blk, grid,
                  beam[i], beam_gain[i], has_beam)


def _inverse_summary_kernel(probe, forward, sample_time, window, threshold, gain, start, stop, w12, dw, out,
                            n_runs, beam, beam_gain, has_beam):
    """Traces into ``w12``/``dw`` (one row per waveform; with a single row given, a scratch
    row per thread instead), and the ``|V|^2``-weighted means over ``[start, stop)`` and over
    its last quarter into ``out``."""
    keep = w12.shape[0] == probe.shape[0]
    for_runs(_inverse_summary_run, probe.shape[0], n_runs, probe, forward, float(sample_time), int(window),
             float(threshold), gain, start, stop, w12, dw, out, bool(keep), beam, beam_gain, bool(has_beam))


@njit(cache=True, nogil=True)
def _inverse_summary_run(lo, hi, probe, forward, sample_time, window, threshold, gain, start, stop, w12, dw, out,
                         keep, beam, beam_gain, has_beam):
    if not keep:  # a scratch row of this run's own
        w12 = np.empty((1, probe.shape[1]))
        dw = np.empty((1, probe.shape[1]))
    blk, grid = trace_scratch(probe.shape[1], window)
    half = window // 2
    # the means take every PEAK_STRIDE-th trace sample (the trace is correlated over the
    # window): without kept traces only those are computed
    stride = 1 if keep else PEAK_STRIDE
    for b in range(lo, hi):
        row = b if keep else 0
        w12[row, :] = np.nan
        dw[row, :] = np.nan
        i = b if has_beam else 0
        trace_row(probe[b], forward[b], sample_time, window, threshold, gain[b], w12[row], dw[row], stride, blk, grid,
                  beam[i], beam_gain[i], has_beam)
        s_w = s_x = s_y = l_w = l_x = l_y = 0.0
        begin, end = start[b], stop[b]
        first = half + ((max(begin, half) - half + PEAK_STRIDE - 1) // PEAK_STRIDE) * PEAK_STRIDE
        late = 0.75 * (end - begin)
        for k in range(first, end, PEAK_STRIDE):
            x = w12[row, k]
            if np.isfinite(x):
                v = probe[b, k]
                weight = v.real * v.real + v.imag * v.imag
                s_w += weight
                s_x += weight * x
                s_y += weight * dw[row, k]
                if k + 1 - begin > late:
                    l_w += weight
                    l_x += weight * x
                    l_y += weight * dw[row, k]
        out[b, 0] = s_x / s_w if s_w > 0 else np.nan
        out[b, 1] = s_y / s_w if s_w > 0 else np.nan
        out[b, 2] = l_x / l_w if l_w > 0 else np.nan
        out[b, 3] = l_y / l_w if l_w > 0 else np.nan


def inverse_summary(probe, forward, sample_time, drive_gain, start, stop, *, window=None, threshold=0.05,
                    keep_traces=False, beam=None, beam_gain=None):
    """Pulse-level values of the inverse traces: ``|V|^2``-weighted means of ``w12(t)``, ``dw(t)``
    over the RF pulse ``[start, stop)`` and over its last quarter (the noise of the trace
    scales as ``1/|V|``, so this is the minimum-variance average), in one compiled pass. The
    means take the trace samples ``k = half + 4 i`` (``half = window // 2``): neighbouring
    samples share all but a few of their window's samples, so the others add no information.

    Returns ``(w12, dw, w12_late, dw_late)`` shaped ``probe.shape[:-1]`` and, with
    ``keep_traces``, the traces (else None).
    """
    p, f, sample_time, window, shape = _waveforms(probe, forward, sample_time, window)
    n = p.shape[1]
    gain = _per_waveform(drive_gain, shape, "drive_gain", np.complex128)
    start, stop = _per_waveform(start, shape, "start", np.int64), _per_waveform(stop, shape, "stop", np.int64)
    rows = p.shape[0] if keep_traces else 1
    w12 = np.empty((rows, n))
    dw = np.empty((rows, n))
    out = np.empty((p.shape[0], 4))
    b, h, has_beam = _beam_arrays(beam, beam_gain, shape, n)
    _inverse_summary_kernel(p, f, sample_time, window, float(threshold), gain, np.clip(start, 0, n),
                            np.clip(stop, 0, n), w12, dw, out, runs(p.shape[0]), b, h, has_beam)
    values = tuple(out[:, i].reshape(shape) for i in range(4))
    traces = (w12.reshape(shape + (n,)), dw.reshape(shape + (n,))) if keep_traces else None
    return values, traces


def inverse_traces(probe, forward, sample_time, drive_gain, *, window=None, threshold=0.05, beam=None,
                   beam_gain=None):
    """Intra-pulse half bandwidth ``w12(t)`` and detuning ``dw(t)`` (rad/s), shape (..., n_samples).

    ``drive_gain`` (complex, broadcastable to probe.shape[:-1]) is ``g`` of the cavity
    equation. Samples where the windowed field is below ``threshold`` of its peak, or too
    close to the ends for a full window, are NaN.
    """
    p, f, sample_time, window, shape = _waveforms(probe, forward, sample_time, window)
    gain = _per_waveform(drive_gain, shape, "drive_gain", np.complex128)
    w12 = np.full(p.shape, np.nan)
    dw = np.full(p.shape, np.nan)
    b, h, has_beam = _beam_arrays(beam, beam_gain, shape, p.shape[1])
    _inverse_kernel(p, f, sample_time, window, float(threshold), gain, w12, dw, runs(p.shape[0]), b, h, has_beam)
    return w12.reshape(shape + p.shape[1:]), dw.reshape(shape + p.shape[1:])
