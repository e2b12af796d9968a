"""The nominal reference: robust per-cavity statistics of the features of nominal pulses.

The paper sets the nominal eigenvalues to the mean of 50 consecutive nominal pulses. socc
learns, per cavity and feature, the median and the spread (1.4826 x the median absolute
deviation, so that a few odd pulses among the reference cannot inflate or shift it), with a
floor on the spread (``min_spread``) so that a very quiet reference does not turn noise into
alarms. It can follow slow drifts by moving toward accepted nominal pulses (exponential
forgetting).

Flat residuals under set-point and detuning changes (the paper's open problem): the
``physics`` features do not depend on the detuning by construction (the energy balance of the
cavity equation), nor on the gradient (the cavity is linear below its quench limit), so one
reference holds across set-point changes of +/-20 % and static detuning of +/-50 Hz (measured
in benchmarks/bench_detection.py). The black-box eigenvalues do depend on both; for them the
reference is the paper's, and the detuning dependence shows in the evaluation. Slow drifts are
followed by :meth:`socc.detect.Detector.update` through :meth:`NominalReference.follow`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["NominalReference"]


def _robust(values):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(values, axis=0)
        spread = 1.4826 * np.nanmedian(np.abs(values - median), axis=0)
    return median, spread


@dataclass
class NominalReference:
    """Median and spread per cavity of each feature (dict of arrays shaped (n_cavities,))."""

    median: dict = field(default_factory=dict)
    spread: dict = field(default_factory=dict)
    count: np.ndarray | None = None

    @classmethod
    def learn(cls, features: dict, valid: np.ndarray, min_spread: dict | None = None):
        """Learn from ``features`` (name -> (n_pulses, n_cavities)) on the ``valid`` pulses."""
        reference = cls()
        min_spread = min_spread or {}
        for name, values in features.items():
            values = np.where(valid, values, np.nan)
            median, spread = _robust(values)
            complex_values = np.iscomplexobj(values)
            if complex_values:
                spread = np.abs(spread)
            floor = min_spread.get(name, 0.0)
            reference.median[name] = median
            reference.spread[name] = np.maximum(spread, floor) if not complex_values else spread
        reference.count = np.sum(valid, axis=0)
        return reference

    def z(self, name, values):
        """Standardised residual ``(values - median) / spread``."""
        return (values - self.median[name]) / self.spread[name]

    def follow(self, features: dict, accepted: np.ndarray, rate: float):
        """Follow slow drifts: move the medians of the ``accepted`` cavities (bool (n_cavities,))
        by ``rate`` (a number or one per cavity) of their difference to this pulse's
        ``features`` (name -> (1, n_cavities)); the spreads stay (a re-learn estimates them anew)."""
        for name in self.median:
            values = np.asarray(features[name])[0]
            ok = accepted & np.isfinite(values)
            if ok.any():
                self.median[name] = np.where(ok, self.median[name] + rate * (np.where(ok, values, 0) - self.median[name]),
                                             self.median[name])
