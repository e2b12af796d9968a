"""The compiled feature pass against the general path (the slow, obvious reference)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc import PulseBatch
from socc.detect import pulse_features

NAMES = ("half_bandwidth", "half_bandwidth_late", "half_bandwidth_decay", "detuning", "detuning_step",
         "loaded_q", "glitch", "drive_gain", "rf_stop")


def _narrow(batch):
    narrow = lambda x: None if x is None else x.astype(np.complex64)
    return PulseBatch(narrow(batch.forward), narrow(batch.probe), reflected=narrow(batch.reflected),
                      sample_rate_hz=batch.sample_rate_hz, pulse_id=batch.pulse_id, cavities=batch.cavities)


def _compare(batch, method):
    fast = pulse_features(batch, method, fast=True)
    slow = pulse_features(batch, method, fast=False)
    assert np.array_equal(fast.status, slow.status)
    ok = slow.status == "ok"
    assert ok.sum() > 0.8 * ok.size
    for name in NAMES:
        a, b = getattr(fast, name)[ok], getattr(slow, name)[ok]
        # the same row functions on complex128 waveforms: only the trace arithmetic of the
        # strided (fast) and full (general) traces differs, in the last digits
        assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.nanmax(np.abs(b)), err_msg=name)
    return fast


@pytest.mark.parametrize("dtype", ["complex128", "complex64"])
def test_fast_physics_features_equal_the_general_path(ramp, dtype):
    batch, _ = ramp
    batch = batch.select(slice(40, 140))
    _compare(batch if dtype == "complex128" else _narrow(batch), "physics")


@pytest.mark.parametrize("dtype", ["complex128", "complex64"])
def test_fast_features_with_faults_and_glitches(faulty, dtype):
    batch, truth = faulty
    rows = np.flatnonzero((truth.label == 5).any(axis=1))[:30]
    batch = batch.select(rows)
    if dtype == "complex64":
        batch = _narrow(batch)
    _compare(batch, "physics")
    _compare(batch, "loaded-q")


def test_complex64_and_complex128_give_the_same_features(ramp):
    """One conversion at the entry: an archive's complex64 waveforms are judged with the same
    arithmetic as the simulator's complex128 ones (only their rounding to float32 differs)."""
    batch, _ = ramp
    batch = batch.select(slice(60, 80))
    wide = pulse_features(_narrow(batch).__class__(batch.forward.astype(np.complex64).astype(np.complex128),
                                                   batch.probe.astype(np.complex64).astype(np.complex128),
                                                   reflected=batch.reflected.astype(np.complex64).astype(np.complex128),
                                                   sample_rate_hz=batch.sample_rate_hz, pulse_id=batch.pulse_id,
                                                   cavities=batch.cavities))
    narrow = pulse_features(_narrow(batch))
    for name in NAMES:
        assert_allclose(getattr(narrow, name), getattr(wide, name), rtol=0, atol=0, err_msg=name)
