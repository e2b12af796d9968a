"""Naming non-quench faults from the pulse features (what trips real stations falsely).

Each test compares a fault-specific feature with the nominal reference:

=====================  ======================================================================
fault                  evidence
=====================  ======================================================================
klystron-dropout       the drive stops more than 10 us before the reference's RF stop
qext-change            the drive gain's magnitude differs from the reference by more than 3 %
                       (its phase by less than 0.03 rad) and the loaded half bandwidth moved
                       with the coupling ``|g|/2``: the coupler moved, not the cavity
forward-calibration    the pulse's drive gain differs from the reference by more than 3 %
                       (or 0.03 rad) otherwise: the forward signal changed, not the cavity
detuning-jump          the detuning of the last quarter of the pulse differs from the second
                       quarter by more than 30 Hz beyond the nominal
probe-glitch           a probe second difference 25 times above the robust noise level
=====================  ======================================================================

The ``physics`` features are built to be insensitive to all four (they use the pulse's own
drive gain, the detuning-free energy balance, glitches bridged before identification and
outlier-cleaned means): a faulted pulse does not raise the quench alarm because its half
bandwidth did not change, and the fault name tells the operator what was seen instead.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fault_features", "name_faults"]


def fault_features(features) -> dict:
    return {
        "rf_stop": features.rf_stop,
        "drive_gain": features.drive_gain,
        "detuning_step": features.detuning_step,
        "glitch": features.glitch,
    }


def name_faults(features, reference, sample_time) -> np.ndarray:
    """Name of the fault seen on each (pulse, cavity), "" where none."""
    names = np.full(features.status.shape, "", dtype="<U20")
    early = features.rf_stop < reference.median["rf_stop"] - 10e-6 / sample_time
    with np.errstate(all="ignore"):
        gain = features.drive_gain / reference.median["drive_gain"]
        calibration = (np.abs(np.abs(gain) - 1) > 0.03) | (np.abs(np.angle(gain)) > 0.03)
        qext = calibration & (np.abs(np.angle(gain)) <= 0.03) & _moved_with_coupling(features, reference)
        step = np.abs(features.detuning_step - reference.median["detuning_step"])
        jump = step > 2 * np.pi * 30 + 6 * reference.spread["detuning_step"]
        glitch = features.glitch > np.maximum(25.0, 3 * reference.median["glitch"])
    names[calibration] = "forward-calibration"
    names[qext] = "qext-change"
    names[jump] = "detuning-jump"
    names[glitch] = "probe-glitch"
    names[early] = "klystron-dropout"
    names[features.status != "ok"] = ""
    return names


def _moved_with_coupling(features, reference):
    """The loaded half bandwidth moved by the coupling's change ``d(|g|/2)`` (within a quarter
    of it): a coupler (Qext) change, which moves both alike, not a calibration change."""
    if "half_bandwidth" not in reference.median or features.method != "physics":
        return np.zeros(features.status.shape, bool)
    coupling = np.abs(features.drive_gain) / 2 - np.abs(reference.median["drive_gain"]) / 2
    loaded = features.half_bandwidth - reference.median["half_bandwidth"]
    return np.abs(loaded - coupling) < 0.25 * np.abs(coupling) + 6 * reference.spread["half_bandwidth"]
