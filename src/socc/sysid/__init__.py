"""Per-pulse system identification: subspace methods and physics-based estimators."""

from .model import StateSpaceModel
from .riccati import kalman_gain
from .subspace import minimum_samples, moesp, n4sid

__all__ = ["StateSpaceModel", "moesp", "n4sid", "minimum_samples", "kalman_gain"]

from .calibration import Calibration, calibrate, rf_windows  # noqa: E402
from .identification import METHODS, Identification, identify, nrmse_fit  # noqa: E402
from .integral import integral_fit  # noqa: E402
from .observer import observer_traces  # noqa: E402
from .physics import inverse_traces, physics_fit  # noqa: E402
from .pulse_status import pulse_status  # noqa: E402
from .regression import estimate_initial_state, regress_input_matrices  # noqa: E402

__all__ += [
    "identify", "Identification", "METHODS", "nrmse_fit", "calibrate", "Calibration", "rf_windows",
    "physics_fit", "integral_fit", "inverse_traces", "observer_traces", "pulse_status", "regress_input_matrices", "estimate_initial_state",
]
