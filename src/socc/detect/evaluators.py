"""Residual evaluation: from residuals to an anomaly score and an alarm.

* :class:`ThresholdEvaluator` (socc's default): the largest standardised increase of the
  quench features over the nominal reference; alarm above ``threshold`` sigmas and
  ``min_shift_hz`` Hz.
* :class:`PaperRule`: the paper's practical rule (section III.E), implemented as written:
  alarm when ``Re(lambda_1)`` falls more than ``sigmas`` (2) standard deviations below its
  nominal value (``r_1 > 2 sigma``), or when ``Im(lambda_1) != 0``. The second condition
  suits a black-box model whose nominal poles are real; on a cavity with a physical
  detuning it fires on every pulse, and 2 sigma alone fires on about 2 % of nominal pulses
  (one-sided Gaussian tail): the evaluation shows both.
* :class:`SVMEvaluator`: the paper's linear support-vector machine (scikit-learn) in the
  standardised residual plane ``(r_1, r_2)``, trained on nominal pulses and artificial
  quenches (stages 1-3); the score is the signed distance to the boundary.
"""

from __future__ import annotations

import numpy as np

from ..errors import NotFittedError

__all__ = ["ThresholdEvaluator", "PaperRule", "SVMEvaluator", "EVALUATORS", "make_evaluator"]

TWO_PI = 2 * np.pi


class ThresholdEvaluator:
    """Alarm when a quench feature rises ``threshold`` robust sigmas and ``min_shift_hz`` above nominal."""

    name = "threshold"

    def __init__(self, threshold: float = 8.0, min_shift_hz: float = 1.0):
        if threshold <= 0 or min_shift_hz < 0:
            raise ValueError(f"threshold must be > 0 and min_shift_hz >= 0, got {threshold}, {min_shift_hz}")
        self.threshold = float(threshold)
        self.min_shift_hz = float(min_shift_hz)

    def fit(self, reference, nominal_residuals=None, quench_residuals=None):
        self.reference_ = reference
        return self

    def evaluate(self, features, residuals):
        if not hasattr(self, "reference_"):
            raise NotFittedError("ThresholdEvaluator is not fitted; call fit first")
        scores, alarms = [], []
        for name, values in features.quench_features().items():
            z = self.reference_.z(name, values)
            shift = values - self.reference_.median[name]
            if name == "inverse_loaded_q":  # 1/QL: convert the shift to a half bandwidth
                shift = shift * np.pi * features.f0_hz
            scores.append(z)
            alarms.append((z > self.threshold) & (shift > TWO_PI * self.min_shift_hz))
        stacked = np.stack(scores)
        score = np.max(np.where(np.isfinite(stacked), stacked, -np.inf), axis=0)
        score = np.where(np.isfinite(score), score, 0.0)
        alarm = np.any(np.stack(alarms), axis=0)
        return np.nan_to_num(score, nan=0.0), alarm


class PaperRule:
    """Paper III.E: ``r_1 > sigmas * sigma(Re lambda_1)`` or ``Im(lambda_1) != 0``."""

    name = "rule"

    def __init__(self, sigmas: float = 2.0, imag_tolerance: float = 1e-9):
        self.sigmas = float(sigmas)
        self.imag_tolerance = float(imag_tolerance)

    def fit(self, reference, nominal_residuals=None, quench_residuals=None):
        self.reference_ = reference
        return self

    def evaluate(self, features, residuals):
        if not hasattr(self, "reference_"):
            raise NotFittedError("PaperRule is not fitted; call fit first")
        sigma = self.reference_.spread["eigenvalue_real"]
        score = residuals["r1"] / sigma
        imaginary = np.abs(features.eigenvalue.imag) > self.imag_tolerance * np.abs(features.eigenvalue)
        alarm = (score > self.sigmas) | imaginary
        return np.nan_to_num(score, nan=0.0), alarm


class SVMEvaluator:
    """Linear SVM (scikit-learn ``LinearSVC``) on the standardised residuals ``(r_1, r_2)``."""

    name = "svm"

    def __init__(self, C: float = 1.0):
        self.C = float(C)

    def _plane(self, residuals):
        s1 = self.reference_.spread["eigenvalue_real"]
        s2 = np.maximum(self.reference_.spread["eigenvalue_imag"], 1e-12)
        return np.stack([residuals["r1"] / s1, residuals["r2"] / s2], axis=-1)

    def fit(self, reference, nominal_residuals, quench_residuals):
        from sklearn.svm import LinearSVC

        self.reference_ = reference
        x0 = self._plane(nominal_residuals).reshape(-1, 2)
        x1 = self._plane(quench_residuals).reshape(-1, 2)
        x = np.concatenate([x0, x1])
        y = np.r_[np.zeros(len(x0)), np.ones(len(x1))]
        keep = np.all(np.isfinite(x), axis=1)
        if keep.sum() < 4 or len(np.unique(y[keep])) < 2:
            raise ValueError("the SVM needs finite residuals of nominal pulses and of artificial quenches")
        self.model_ = LinearSVC(C=self.C, class_weight="balanced", dual="auto").fit(x[keep], y[keep])
        return self

    @property
    def boundary_(self):
        """``(w1, w2, b)`` of the boundary ``w1 r1/s1 + w2 r2/s2 + b = 0``."""
        return (*self.model_.coef_[0], self.model_.intercept_[0])

    def evaluate(self, features, residuals):
        if not hasattr(self, "model_"):
            raise NotFittedError("SVMEvaluator is not fitted; call fit first")
        x = self._plane(residuals)
        flat = x.reshape(-1, 2)
        ok = np.all(np.isfinite(flat), axis=1)
        score = np.zeros(len(flat))
        if ok.any():
            score[ok] = self.model_.decision_function(flat[ok])
        score = score.reshape(x.shape[:-1])
        return score, score > 0


EVALUATORS = {cls.name: cls for cls in (ThresholdEvaluator, PaperRule, SVMEvaluator)}


def make_evaluator(evaluator, **options):
    if isinstance(evaluator, str):
        if evaluator not in EVALUATORS:
            raise ValueError(f"unknown evaluator {evaluator!r}; expected one of {sorted(EVALUATORS)}")
        return EVALUATORS[evaluator](**options)
    return evaluator
