"""Per-pulse system identification: subspace methods and physics-based estimators."""

from .model import StateSpaceModel
from .riccati import kalman_gain
from .subspace import minimum_samples, moesp, n4sid

__all__ = ["StateSpaceModel", "moesp", "n4sid", "minimum_samples", "kalman_gain"]
