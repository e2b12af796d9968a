"""Residual evaluation: from residuals to an anomaly score and an alarm.

* :class:`ThresholdEvaluator` (socc's default): the largest standardised increase of the
  quench evidence (:func:`quench_evidence`) over the nominal reference; alarm above
  ``threshold`` sigmas and ``min_shift_hz`` Hz.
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

from .._params import Params, clone
from ..errors import NotFittedError

__all__ = ["ThresholdEvaluator", "PaperRule", "SVMEvaluator", "EVALUATORS", "DEFAULT_EVALUATOR", "applicable",
           "make_evaluator", "quench_evidence", "explained"]

TWO_PI = 2 * np.pi


def _positive(name, value, *, allow_zero=False):
    """A finite number > 0 (>= 0 with ``allow_zero``), or ValueError naming the parameter."""
    if isinstance(value, (str, bytes, bool, np.bool_)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(number) or number < 0 or (number == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return number


def quench_evidence(features, reference):
    """``(z, shift)`` per quench feature, name -> (n_pulses, n_cavities): its standardised rise
    over the reference and its rise as a half bandwidth, rad/s."""
    evidence = {}
    for name, value in features.quench_features().items():
        z = reference.z(name, value)
        shift = value - reference.median[name]
        if name == "inverse_loaded_q":  # 1/QL: the shift as a half bandwidth
            shift = shift * np.pi * features.f0_hz
        evidence[name] = (z, shift)
    return evidence


def explained(features, reference, accept_sigmas):
    """Per (pulse, cavity): no quench feature ``accept_sigmas`` or more above the reference, the
    pulses that may move it (:meth:`socc.detect.Detector.update`).

    One-sided on purpose: a quench only ever raises the evidence, so a cavity that drifts the
    other way (a coupler warming to a higher Qext narrows the bandwidth) is followed however
    far it has gone; a two-sided gate locks the reference out of such a drift for good, and the
    growing offset then hides the next quench onset until the field collapses."""
    quiet = None
    for z, _ in quench_evidence(features, reference).values():
        ok = np.isfinite(z) & (z < accept_sigmas)
        quiet = ok if quiet is None else quiet & ok
    return quiet


#: the smallest rise of a feature quieter than the half bandwidth (noise floor 0.15 Hz), as a
#: share of ``min_shift_hz``: its floor over the half bandwidth's (0.05 / 0.15 Hz)
SHIFT_SCALE = {"intrinsic_half_bandwidth": 1.0 / 3.0}


class ThresholdEvaluator(Params):
    """Alarm when a quench feature rises ``threshold`` robust sigmas and ``min_shift_hz`` above nominal.

    Parameters
    ----------
    threshold : float
        Robust standard deviations (1.4826 MAD of the reference) above the median, > 0.
    min_shift_hz : float
        Smallest rise of the half bandwidth, Hz, >= 0 (so a very quiet reference does not turn
        noise into alarms); a quieter feature's is a share of it (:data:`SHIFT_SCALE`).
    """

    name = "threshold"
    applies_to = ("physics", "subspace", "greybox", "loaded-q", "integral")

    def __init__(self, threshold: float = 8.0, min_shift_hz: float = 1.0):
        self.threshold = threshold
        self.min_shift_hz = min_shift_hz

    def fit(self, reference, nominal_residuals=None, quench_residuals=None):
        self.threshold_ = _positive("threshold", self.threshold)
        self.min_shift_hz_ = _positive("min_shift_hz", self.min_shift_hz, allow_zero=True)
        self.reference_ = reference
        return self

    def evaluate(self, features, residuals, only=None):
        """Score and alarm per (pulse, cavity); ``only`` names the quench features to use
        (default all of the method's)."""
        if not hasattr(self, "reference_"):
            raise NotFittedError("ThresholdEvaluator is not fitted; call fit first")
        scores, alarms = [], []
        for name, (z, shift) in quench_evidence(features, self.reference_).items():
            if only is not None and name not in only:
                continue
            scores.append(z)
            alarms.append((z > self.threshold_) & (shift > TWO_PI * self.min_shift_hz_ * SHIFT_SCALE.get(name, 1.0)))
        stacked = np.stack(scores)
        score = np.max(np.where(np.isfinite(stacked), stacked, -np.inf), axis=0)
        score = np.where(np.isfinite(score), score, 0.0)
        alarm = np.any(np.stack(alarms), axis=0)
        return np.nan_to_num(score, nan=0.0), alarm


class PaperRule(Params):
    """Paper III.E: ``r_1 > sigmas * sigma(Re lambda_1)`` or ``Im(lambda_1) != 0``.

    It applies to the black-box ``subspace`` model only: its second condition presumes
    identified poles that are real when the cavity is nominal, which the physics and grey-box
    eigenvalues ``-w12 + j dw`` (with the cavity's real detuning) never are.
    """

    name = "rule"
    applies_to = ("subspace",)

    def __init__(self, sigmas: float = 2.0, imag_tolerance: float = 1e-9):
        self.sigmas = sigmas
        self.imag_tolerance = imag_tolerance

    def fit(self, reference, nominal_residuals=None, quench_residuals=None):
        self.sigmas_ = _positive("sigmas", self.sigmas)
        self.imag_tolerance_ = _positive("imag_tolerance", self.imag_tolerance, allow_zero=True)
        self.reference_ = reference
        return self

    def evaluate(self, features, residuals):
        if not hasattr(self, "reference_"):
            raise NotFittedError("PaperRule is not fitted; call fit first")
        sigma = self.reference_.spread["eigenvalue_real"]
        score = residuals["r1"] / sigma
        imaginary = np.abs(features.eigenvalue.imag) > self.imag_tolerance_ * np.abs(features.eigenvalue)
        alarm = (score > self.sigmas_) | imaginary
        return np.nan_to_num(score, nan=0.0), alarm


class SVMEvaluator(Params):
    """Linear SVM (scikit-learn ``LinearSVC``) on the standardised residuals ``(r_1, r_2)``.

    It applies to the methods with an eigenvalue (``physics``, ``subspace``, ``greybox``).
    """

    name = "svm"
    applies_to = ("physics", "subspace", "greybox", "integral")

    def __init__(self, C: float = 1.0):
        self.C = C

    def _plane(self, residuals):
        s1 = self.reference_.spread["eigenvalue_real"]
        s2 = np.maximum(self.reference_.spread["eigenvalue_imag"], 1e-12)
        return np.stack([residuals["r1"] / s1, residuals["r2"] / s2], axis=-1)

    def fit(self, reference, nominal_residuals, quench_residuals):
        from sklearn.svm import LinearSVC

        C = _positive("C", self.C)
        self.reference_ = reference
        x0 = self._plane(nominal_residuals).reshape(-1, 2)
        x1 = self._plane(quench_residuals).reshape(-1, 2)
        x = np.concatenate([x0, x1])
        y = np.r_[np.zeros(len(x0)), np.ones(len(x1))]
        keep = np.all(np.isfinite(x), axis=1)
        if keep.sum() < 4 or len(np.unique(y[keep])) < 2:
            raise ValueError("the SVM needs finite residuals of nominal pulses and of artificial quenches")
        self.model_ = LinearSVC(C=C, class_weight="balanced", dual="auto").fit(x[keep], y[keep])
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

#: the evaluator each method uses unless told otherwise (the same in every command and the API)
DEFAULT_EVALUATOR = {"physics": "threshold", "subspace": "rule", "greybox": "threshold", "loaded-q": "threshold",
                     "integral": "threshold"}


def applicable(method):
    """Names of the evaluators that apply to ``method``."""
    return [name for name, cls in EVALUATORS.items() if method in cls.applies_to]


#: per method, the defaults of an evaluator given by name (the user's options win): the integral
#: half bandwidth is some ten times quieter, so its smallest rise is 0.25 Hz rather than 1 Hz
METHOD_OPTIONS = {("integral", "threshold"): {"min_shift_hz": 0.25}}


def make_evaluator(evaluator, method, **options):
    """A fresh, unfitted evaluator for ``method``: ``evaluator`` is a name of :data:`EVALUATORS`
    (None: the method's default) or an evaluator object, which is cloned (never fitted in
    place). An evaluator that does not apply to the method is refused."""

    if evaluator is None:
        evaluator = DEFAULT_EVALUATOR[method]
    if isinstance(evaluator, str):
        if evaluator not in EVALUATORS:
            raise ValueError(f"unknown evaluator {evaluator!r}; expected one of {sorted(EVALUATORS)}")
        options = {**METHOD_OPTIONS.get((method, evaluator), {}), **options}
        try:
            instance = EVALUATORS[evaluator](**options)
        except TypeError as error:
            raise ValueError(f"evaluator {evaluator!r} options {sorted(options)} do not fit: {error}") from None
    else:
        if options:
            raise ValueError("evaluator_options are for an evaluator given by name; set them on the object")
        if not all(hasattr(evaluator, attr) for attr in ("fit", "evaluate")):
            raise TypeError(f"an evaluator needs fit and evaluate methods, got {type(evaluator).__name__}")
        instance = clone(evaluator)
    accepted = getattr(instance, "applies_to", None)
    if accepted is not None and method not in accepted:
        raise ValueError(f"evaluator {getattr(instance, 'name', type(instance).__name__)!r} does not apply to method "
                         f"{method!r}; applicable: {applicable(method)}")
    return instance
