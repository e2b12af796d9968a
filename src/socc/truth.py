"""`Truth`: what a simulator knows about each pulse (the `/truth` group of an archive)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Truth"]


@dataclass(frozen=True)
class Truth:
    """Contents of the `/truth` group, arrays shaped (n_pulses, n_cavities).

    Attributes
    ----------
    label : int8
        0 nominal, 1 incipient quench, 2 soft quench, 3 hard quench, 4 RF off or cavity
        taken out, 5 other fault (not a quench).
    q0_min : float
        Lowest intrinsic quality factor during the pulse.
    half_bandwidth_hz, detuning_hz : float
        Means during the pulse, Hz.
    quench_limit : float, shape (n_cavities,)
        Field above which each cavity starts to quench, MV/m.
    fault : str, optional
        Name of the non-quench fault where label is 5, else "".
    external_q : float, optional
        Each cavity's external Q during the pulse (couplers move and drift).
    beam_ma : float, shape (n_pulses,), optional
        Bunch-train current of the pulse, mA (0 without beam), whether or not the archive
        records the beam current.
    """

    label: np.ndarray
    q0_min: np.ndarray
    half_bandwidth_hz: np.ndarray
    detuning_hz: np.ndarray
    quench_limit: np.ndarray
    fault: np.ndarray | None = None
    external_q: np.ndarray | None = None
    beam_ma: np.ndarray | None = None

    def select(self, pulses) -> "Truth":
        pick = lambda x: None if x is None else x[pulses]
        return Truth(
            label=self.label[pulses], q0_min=self.q0_min[pulses],
            half_bandwidth_hz=self.half_bandwidth_hz[pulses], detuning_hz=self.detuning_hz[pulses],
            quench_limit=self.quench_limit, fault=pick(self.fault), external_q=pick(self.external_q),
            beam_ma=pick(self.beam_ma),
        )

    @classmethod
    def from_records(cls, records, quench_limit) -> "Truth":
        """Stack per-pulse simulator records (objects with label, q0_min, ... fields)."""
        return cls(
            label=np.stack([r.label for r in records]).astype(np.int8),
            q0_min=np.stack([r.q0_min for r in records]),
            half_bandwidth_hz=np.stack([r.half_bandwidth_hz for r in records]),
            detuning_hz=np.stack([r.detuning_hz for r in records]),
            quench_limit=np.asarray(quench_limit, float),
            fault=np.stack([r.fault for r in records]).astype(str),
            external_q=(np.stack([r.external_q for r in records])
                        if all(getattr(r, "external_q", None) is not None for r in records) else None),
            beam_ma=np.array([0.0 if getattr(r, "beam_current", None) is None else float(np.max(r.beam_current))
                              for r in records]),
        )

    @staticmethod
    def concatenate(parts) -> "Truth":
        parts = list(parts)
        has_fault = all(p.fault is not None for p in parts)
        join = lambda name: (np.concatenate([getattr(p, name) for p in parts])
                             if all(getattr(p, name) is not None for p in parts) else None)
        return Truth(
            label=np.concatenate([p.label for p in parts]),
            q0_min=np.concatenate([p.q0_min for p in parts]),
            half_bandwidth_hz=np.concatenate([p.half_bandwidth_hz for p in parts]),
            detuning_hz=np.concatenate([p.detuning_hz for p in parts]),
            quench_limit=parts[0].quench_limit,
            fault=np.concatenate([p.fault for p in parts]) if has_fault else None,
            external_q=join("external_q"), beam_ma=join("beam_ma"),
        )
