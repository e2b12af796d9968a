"""Detector.update: the streaming form shared by the service and the archive tools."""

import copy

import numpy as np
import pytest

from socc.detect import Detector


@pytest.fixture(scope="module")
def fitted(ramp):
    batch, _ = ramp
    return Detector().fit(batch)


def test_chunked_and_pulse_by_pulse_updates_decide_alike(ramp, fitted):
    batch, _ = ramp
    part = batch.select(slice(50, 170))
    whole = copy.deepcopy(fitted).update(part)
    single = copy.deepcopy(fitted)
    one_by_one = [single.update(part.select(p)) for p in range(part.n_pulses)]
    assert np.array_equal(whole.alarm, np.concatenate([d.alarm for d in one_by_one]))
    assert np.array_equal(whole.status, np.concatenate([d.status for d in one_by_one]))
    assert np.allclose(whole.score, np.concatenate([d.score for d in one_by_one]), rtol=0, atol=0)


def test_decide_stays_pure(ramp, fitted):
    batch, _ = ramp
    detector = copy.deepcopy(fitted)
    before = copy.deepcopy(detector.reference_.median)
    detector.decide(batch.select(slice(60, 120)))
    assert all(np.array_equal(before[k], detector.reference_.median[k]) for k in before)


def test_a_quench_ramp_does_not_enter_the_reference(ramp, fitted):
    """Through 370 pulses of quench ramps the ramping cavities' half-bandwidth reference
    moves by less than one robust sigma: the pulses that rise toward an alarm are not accepted."""
    batch, truth = ramp
    detector = copy.deepcopy(fitted)
    start = detector.reference_.median["half_bandwidth"].copy()
    decisions = detector.update(batch.select(slice(50, None)))
    moved = np.abs(detector.reference_.median["half_bandwidth"] - start) / detector.reference_.spread["half_bandwidth"]
    assert decisions.alarm.any() and (truth.label[50:] >= 2).any()
    assert moved.max() < 1.0, moved
    assert (detector.updates_ > 50).all()  # nominal stretches were followed


def test_relearn_takes_the_next_pulses_of_the_named_cavities(ramp, fitted):
    batch, _ = ramp
    detector = copy.deepcopy(fitted).relearn([batch.cavities[1]])
    decisions = detector.update(batch.select(slice(60, 130)))
    status = decisions.status
    assert (status[:50, 1] == "reference").sum() == (status[:50, 1] != "no-rf").sum() - (status[:50, 1] == "invalid").sum()
    assert (status[:, 0] != "reference").all()
    assert not decisions.alarm[:50, 1].any()
    assert detector.relearning_[1] is None  # done: the new reference is in place
    with pytest.raises(ValueError, match="unknown cavity"):
        detector.relearn(["C9.M9"])


def test_the_late_quarter_is_read_at_the_followed_gain_alike_in_chunks_and_pulse_by_pulse(ramp):
    batch, _ = ramp
    fitted = Detector(late_at_reference_gain=True).fit(batch)
    part = batch.select(slice(50, 130))
    whole = copy.deepcopy(fitted)
    decisions = whole.update(part)
    single = copy.deepcopy(fitted)
    one_by_one = [single.update(part.select(p)) for p in range(part.n_pulses)]
    assert np.array_equal(decisions.alarm, np.concatenate([d.alarm for d in one_by_one]))
    assert np.allclose(decisions.score, np.concatenate([d.score for d in one_by_one]), rtol=1e-12, atol=0)
    # the reference's drive gain has moved from the one learnt in fit, and the reading with it
    moved = whole.reference_.median["drive_gain"] - whole.drive_gain_
    assert np.all(np.abs(moved) > 0)
    assert np.allclose(whole.reference_.median["half_bandwidth_reference"],
                       single.reference_.median["half_bandwidth_reference"], rtol=1e-12)
