"""Quench detection: features, nominal reference, residuals (eq. 6), evaluators, scoring."""

from .artificial import STAGES, artificial_quench
from .detector import METHODS, Decisions, Detector
from .evaluators import DEFAULT_EVALUATOR, EVALUATORS, PaperRule, SVMEvaluator, ThresholdEvaluator, applicable
from .features import PulseFeatures, decay_loaded_q, pulse_features
from .reference import NominalReference
from .scoring import Score, score_decisions

__all__ = [
    "Detector", "Decisions", "METHODS", "pulse_features", "PulseFeatures", "decay_loaded_q",
    "NominalReference", "ThresholdEvaluator", "PaperRule", "SVMEvaluator", "EVALUATORS", "DEFAULT_EVALUATOR", "applicable",
    "artificial_quench", "STAGES", "score_decisions", "Score",
]
