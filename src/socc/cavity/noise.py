"""Fast measurement noise: 16-bit quantiles of the standard normal distribution.

Drawing normal numbers with numpy's Generator would take half of the simulator's time budget
(three channels x 32 cavities x 1820 samples per pulse). Measurement noise is instead drawn as ``Phi^-1((i + 1/2) / 65536)`` with ``i``
uniform on 16 bits taken from the Generator's raw output: a normal distribution
quantised to 65536 levels and cut at +/-4.3 sigma, indistinguishable from a Gaussian
for ADC noise (which is itself quantised) and much cheaper.
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np

__all__ = ["gaussian_noise", "noise_indices", "TABLE"]

_LEVELS = 1 << 16
# the lower half from the standard library's quantile (Wichura's AS 241, to 1e-16; 12 ms, where
# scipy.special's import alone costs a command 0.1-0.2 s), the upper half by symmetry
_LOWER = np.array([NormalDist().inv_cdf((i + 0.5) / _LEVELS) for i in range(_LEVELS // 2)])
_TABLE = np.concatenate([_LOWER, -_LOWER[::-1]])
_TABLE /= _TABLE.std()  # unit variance exactly


TABLE = _TABLE


def noise_indices(rng: np.random.Generator, shape) -> np.ndarray:
    """Uniform uint16 indices into ``TABLE`` (the compiled simulator looks them up itself)."""
    size = int(np.prod(shape))
    raw = rng.bit_generator.random_raw((size + 3) // 4)
    return np.asarray(raw, dtype=np.uint64).view(np.uint16)[:size].reshape(shape)


def gaussian_noise(rng: np.random.Generator, shape) -> np.ndarray:
    """Standard-normal noise of ``shape`` (float64) drawn from ``rng``'s bit generator."""
    size = int(np.prod(shape))
    raw = rng.bit_generator.random_raw((size + 3) // 4)
    index = np.asarray(raw, dtype=np.uint64).view(np.uint16)[:size]
    return _TABLE[index].reshape(shape)
