"""Artificial quenches made from recorded nominal pulses (paper section III.D, Fig. 4).

A Q0 drop is imposed from some point of the pulse through the cavity equation on the
*measured* forward signal: with the pulse's identified half bandwidth ``w12``, detuning and
drive gain (``physics_fit``), the cavity is simulated twice on the measured forward wave, once
with the nominal ``w12`` and once with ``w12 + w0/2 (1/Q0(t) - 1/Q0_nominal)``; their
difference is added to the measured probe. Noise, detuning and calibration of the recording
are kept, so this works on any archive, real ones included.

Stages (Q0 falls exponentially from ``onset`` to its final value at the end of the RF pulse):

=====  ============  ==================================
stage  final Q0      onset (fraction of the RF pulse)
=====  ============  ==================================
1      3e8           0.70 (incipient: late, small)
2      3e7           0.60 (soft quench)
3      3e6           0.50 (hard: the field breaks down)
=====  ============  ==================================
"""

from __future__ import annotations

import numpy as np

from ..cavity._kernels import cavity_zoh
from ..pulses import PulseBatch
from ..sysid import physics_fit
from ..sysid.pulse_status import scan_pulses

__all__ = ["artificial_quench", "STAGES"]

STAGES = {1: (3e8, 0.70), 2: (3e7, 0.60), 3: (3e6, 0.50)}


def artificial_quench(batch: PulseBatch, stage: int, *, intrinsic_q=1e10, rng=None) -> PulseBatch:
    """A copy of ``batch`` in which every cavity quenches with the given stage (1, 2 or 3).

    ``rng`` (a numpy Generator) jitters the onset by +/-5 % of the pulse, if given.
    """
    if stage not in STAGES:
        raise ValueError(f"stage must be 1, 2 or 3, got {stage!r}")
    final_q, onset = STAGES[stage]
    ts = batch.sample_time
    w0 = 2 * np.pi * batch.f0_hz
    from .features import beam_inputs

    current, beam_h = beam_inputs(batch)   # the beam, if recorded, drives the model too
    fit = physics_fit(batch.probe, batch.forward, ts, beam=current, beam_gain=beam_h)
    w12 = np.nan_to_num(fit["half_bandwidth"], nan=2 * np.pi * 141)
    dw = np.nan_to_num(fit["detuning"])
    gain = np.nan_to_num(fit["drive_gain"], nan=2 * w0 / (2 * 4.6e6))
    _, _, _, _, start, stop = scan_pulses(batch.probe, batch.forward)
    n = batch.n_samples
    index = np.arange(n)
    length = np.maximum(stop - start, 1)
    jitter = 0.0 if rng is None else rng.uniform(-0.05, 0.05, size=start.shape)
    t_onset = start + (onset + jitter) * length
    # 1/Q0 grows exponentially from 1/intrinsic_q at the onset to 1/final_q at the RF stop,
    # and the zone lingers into the decay with a 200 us collapse time
    span = np.maximum(stop - t_onset, 1)[..., None]
    x = np.clip((index - t_onset[..., None]) / span, 0, None)
    growth = np.where(index < stop[..., None], np.expm1(np.log(intrinsic_q / final_q) * np.minimum(x, 1.0)),
                      (intrinsic_q / final_q - 1) * np.exp(-(index - stop[..., None]) * ts / 200e-6))
    extra = 0.5 * w0 / intrinsic_q * np.where(index >= t_onset[..., None], growth, 0.0)
    drive = (batch.forward * gain[..., None]).astype(np.complex128)
    if current is not None:
        drive = drive - np.nan_to_num(beam_h)[..., None] * current
    flat = lambda a: np.ascontiguousarray(np.broadcast_to(a, batch.shape).reshape(-1, n))
    v0 = np.ascontiguousarray(batch.probe[..., 0].reshape(-1).astype(np.complex128))
    half = np.full(drive.size // n, 0.5)
    nominal = cavity_zoh(flat(drive), flat(w12[..., None]), flat(dw[..., None]), half, ts, v0)
    quenched = cavity_zoh(flat(drive), flat(w12[..., None] + extra), flat(dw[..., None]), half, ts, v0)
    probe = batch.probe + (quenched - nominal).reshape(batch.shape).astype(batch.probe.dtype)
    reflected = None if batch.reflected is None else batch.reflected + (probe - batch.probe)
    return batch.replace(probe=probe, reflected=reflected)
