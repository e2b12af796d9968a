"""Per-pulse data checks before identification: ``ok``, ``no-rf`` or ``invalid``.

* ``invalid``: a non-finite sample (NaN/Inf) in probe or forward, or a clipped probe (an I or
  Q component stuck at its extreme value for ``clip_run`` consecutive samples, as an
  ADC in saturation gives).
* ``no-rf``: the probe never exceeds ``min_field`` MV/m or the forward ``min_forward`` MV/m
  (RF off, cavity detuned out).
"""

from __future__ import annotations

import numpy as np

__all__ = ["pulse_status", "STATUS_OK", "STATUS_NO_RF", "STATUS_INVALID"]

STATUS_OK, STATUS_NO_RF, STATUS_INVALID = "ok", "no-rf", "invalid"


def _longest_run_at_extreme(x, run):
    """True where a real array (..., n) holds its max or min for >= run consecutive samples."""
    out = np.zeros(x.shape[:-1], bool)
    for extreme in (np.max(x, axis=-1, keepdims=True), np.min(x, axis=-1, keepdims=True)):
        at = x == extreme
        if run <= 1:
            out |= at.any(-1)
            continue
        # a run of `run` equal samples: the windowed sum reaches `run`
        cs = np.cumsum(at, axis=-1, dtype=np.int32)
        windowed = cs[..., run - 1:] - np.concatenate([np.zeros(cs.shape[:-1] + (1,), np.int32), cs[..., :-run]], -1)
        out |= np.any(windowed >= run, axis=-1) & (np.abs(extreme[..., 0]) > 0)
    return out


def pulse_status(probe, forward, *, min_field=0.5, min_forward=0.05, clip_run=4):
    """Status string per pulse and cavity, shape ``probe.shape[:-1]``."""
    probe = np.asarray(probe)
    forward = np.asarray(forward)
    finite = np.all(np.isfinite(probe), axis=-1) & np.all(np.isfinite(forward), axis=-1)
    status = np.full(probe.shape[:-1], STATUS_OK, dtype=object)
    with np.errstate(invalid="ignore"):
        peak_field = np.nanmax(np.abs(probe), axis=-1) if probe.size else np.zeros(probe.shape[:-1])
        peak_forward = np.nanmax(np.abs(forward), axis=-1) if forward.size else np.zeros(probe.shape[:-1])
    status[(peak_field < min_field) | (peak_forward < min_forward)] = STATUS_NO_RF
    clean = np.where(np.isfinite(probe), probe, 0)
    clipped = _longest_run_at_extreme(clean.real, clip_run) | _longest_run_at_extreme(clean.imag, clip_run)
    status[clipped & (peak_field >= min_field)] = STATUS_INVALID
    status[~finite] = STATUS_INVALID
    return status.astype(str)
