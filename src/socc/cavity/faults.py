"""Non-quench faults injectable into a simulated pulse.

These are what make real quench detectors trip stations falsely: each changes the
measured waveforms in a way a naive detector can mistake for a change of the cavity's
half bandwidth. Times are measured from the start of the RF pulse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import PulseValueError

__all__ = ["Fault", "FAULT_KINDS", "random_fault"]

#: Fault kinds and what ``magnitude`` means for each.
FAULT_KINDS = {
    "klystron-dropout": "no meaning (the klystron output stops at `start`)",
    "detuning-jump": "detuning step, Hz (e.g. a microphonic event or piezo failure)",
    "probe-glitch": "probe-channel spike, relative to the full-scale field, lasting `duration`",
    "forward-calibration": "relative change of the forward-signal gain (phase moves by the same in rad)",
}


@dataclass(frozen=True)
class Fault:
    """One fault in one pulse.

    Parameters
    ----------
    kind : str
        One of ``FAULT_KINDS``.
    cavity : int or None
        Cavity index, or None for station-wide faults (klystron dropout).
    start : float
        Onset, s after the start of the RF pulse.
    magnitude : float
        See ``FAULT_KINDS``.
    duration : float
        Length of a probe glitch, s.
    """

    kind: str
    cavity: int | None = None
    start: float = 0.0
    magnitude: float = 0.0
    duration: float = 20e-6

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise PulseValueError(f"unknown fault kind {self.kind!r}; expected one of {sorted(FAULT_KINDS)}")
        if self.kind != "klystron-dropout" and self.cavity is None:
            raise PulseValueError(f"fault {self.kind!r} needs a cavity index")
        if self.start < 0 or self.duration <= 0:
            raise PulseValueError(f"fault times must be positive, got start={self.start}, duration={self.duration}")

    def affects(self, cavity: int) -> bool:
        return self.cavity is None or self.cavity == cavity


def random_fault(rng: np.random.Generator, n_cavities: int, fill_time: float, flattop_time: float) -> Fault:
    """Draw one fault of a random kind with plausible parameters."""
    kind = list(FAULT_KINDS)[rng.integers(len(FAULT_KINDS))]
    cavity = int(rng.integers(n_cavities))
    onset = fill_time + rng.uniform(0.05, 0.9) * flattop_time
    if kind == "klystron-dropout":
        return Fault(kind, None, start=onset)
    if kind == "detuning-jump":
        size = rng.uniform(40.0, 200.0) * rng.choice([-1.0, 1.0])
        return Fault(kind, cavity, start=rng.uniform(0.2, 0.95) * (fill_time + flattop_time), magnitude=size)
    if kind == "probe-glitch":
        return Fault(kind, cavity, start=onset, magnitude=rng.uniform(0.02, 0.3) * rng.choice([-1.0, 1.0]),
                     duration=rng.uniform(2e-6, 50e-6))
    return Fault(kind, cavity, start=0.0, magnitude=rng.uniform(0.03, 0.15) * rng.choice([-1.0, 1.0]))
