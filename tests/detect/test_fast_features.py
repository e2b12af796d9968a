"""The compiled feature pass against the general numpy path (the slow, obvious reference)."""

import numpy as np
from numpy.testing import assert_allclose

from socc.detect import pulse_features


def _compare(batch, method):
    fast = pulse_features(batch, method, fast=True)
    slow = pulse_features(batch, method, fast=False)
    assert np.array_equal(fast.status, slow.status)
    ok = slow.status == "ok"
    for name in ("half_bandwidth", "half_bandwidth_late", "half_bandwidth_decay", "detuning", "detuning_step",
                 "loaded_q", "glitch", "drive_gain", "rf_stop"):
        a, b = getattr(fast, name)[ok], getattr(slow, name)[ok]
        # float32 vs float64 weights and summation order: agreement to 1e-6 relative
        assert_allclose(a, b, rtol=1e-6, atol=1e-6 * np.nanmax(np.abs(b)) if name == "detuning" else 1e-9,
                        err_msg=name)


def test_fast_physics_features_equal_the_general_path(ramp):
    batch, _ = ramp
    _compare(batch.select(slice(40, 140)), "physics")


def test_fast_features_with_faults_and_glitches(faulty):
    batch, truth = faulty
    rows = np.flatnonzero((truth.label == 5).any(axis=1))[:30]
    _compare(batch.select(rows), "physics")
    _compare(batch.select(rows), "loaded-q")
