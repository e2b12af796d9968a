"""PulseBatch validation (property-based) and selection."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from socc import PulseBatch, concatenate
from socc.errors import PulseShapeError, PulseValueError

shapes = st.tuples(st.integers(1, 4), st.integers(1, 3), st.integers(2, 16))


@given(shapes)
@settings(max_examples=40, deadline=None)
def test_valid_batches_are_accepted_and_keep_their_data(shape):
    rng = np.random.default_rng(0)
    probe = rng.normal(size=shape) + 1j * rng.normal(size=shape)
    batch = PulseBatch(probe * 0.5, probe, sample_rate_hz=1e6)
    assert batch.shape == shape
    assert np.array_equal(batch.probe, probe)
    assert batch.pulse_id.tolist() == list(range(shape[0]))
    assert len(batch.cavities) == shape[1]


@given(shapes, shapes)
@settings(max_examples=40, deadline=None)
def test_mismatched_shapes_name_the_argument_and_shapes(a, b):
    if a == b:
        return
    with pytest.raises(PulseShapeError, match=r"forward has shape .* expected"):
        PulseBatch(np.zeros(b, complex), np.zeros(a, complex), sample_rate_hz=1e6)


@given(st.lists(st.integers(-5, 5), min_size=2, max_size=6))
def test_pulse_ids_must_increase_strictly(ids):
    n = len(ids)
    data = np.zeros((n, 1, 4), complex)
    if np.all(np.diff(ids) > 0):
        assert PulseBatch(data, data, sample_rate_hz=1e6, pulse_id=ids).pulse_id.tolist() == ids
    else:
        with pytest.raises(PulseValueError, match="strictly increasing"):
            PulseBatch(data, data, sample_rate_hz=1e6, pulse_id=ids)


def test_two_dimensional_arrays_are_one_cavity():
    batch = PulseBatch(np.ones((5, 10)), np.ones((5, 10)), sample_rate_hz=1e6)
    assert batch.shape == (5, 1, 10)
    assert batch.probe.dtype == np.complex128


@pytest.mark.parametrize(
    "kwargs, error, text",
    [
        (dict(sample_rate_hz=0), PulseValueError, "sample_rate_hz must be positive"),
        (dict(sample_rate_hz="fast"), PulseValueError, "sample_rate_hz must be a number"),
        (dict(sample_rate_hz=1e6, cavities=["A"]), PulseShapeError, "cavities has 1 names, expected 2"),
        (dict(sample_rate_hz=1e6, cavities=["A", "A"]), PulseValueError, "unique"),
        (dict(sample_rate_hz=1e6, cavities="AB"), PulseValueError, "single string"),
        (dict(sample_rate_hz=1e6, setpoint=np.ones(7)), PulseShapeError, "setpoint has shape"),
        (dict(sample_rate_hz=1e6, timestamp=np.ones(2)), PulseShapeError, "timestamp has shape"),
        (dict(sample_rate_hz=1e6, pulse_id=[0.5, 1, 2]), PulseValueError, "integers"),
    ],
)
def test_bad_metadata_is_refused_with_a_message(kwargs, error, text):
    data = np.zeros((3, 2, 8), complex)
    with pytest.raises(error, match=text):
        PulseBatch(data, data, **kwargs)


def test_non_numeric_and_wrong_rank_are_refused():
    with pytest.raises(PulseValueError, match="probe must hold numbers"):
        PulseBatch(np.zeros((2, 4)), np.array([["a"] * 4] * 2), sample_rate_hz=1e6)
    with pytest.raises(PulseShapeError, match="n_pulses, n_cavities, n_samples"):
        PulseBatch(np.zeros(4), np.zeros(4), sample_rate_hz=1e6)


def test_nan_samples_are_kept_for_a_per_pulse_status():
    # a bad pulse must not fail the batch: NaN is stored as given and flagged later
    probe = np.ones((2, 1, 8), complex)
    probe[1, 0, 3] = np.nan
    batch = PulseBatch(probe, probe, sample_rate_hz=1e6)
    assert np.isnan(batch.probe[1, 0, 3])


def test_select_and_concatenate_round_trip():
    rng = np.random.default_rng(1)
    probe = rng.normal(size=(6, 3, 10)) + 0j
    batch = PulseBatch(probe, probe, sample_rate_hz=1e6, pulse_id=np.arange(6) * 2,
                       setpoint=rng.uniform(size=(6, 3)), cavities=["a", "b", "c"])
    head, tail = batch.select(slice(0, 2)), batch.select(slice(2, None))
    joined = concatenate([head, tail])
    assert np.array_equal(joined.probe, batch.probe)
    assert np.array_equal(joined.pulse_id, batch.pulse_id)
    assert np.array_equal(joined.setpoint, batch.setpoint)
    one = batch.select(3, [0, 2])
    assert one.shape == (1, 2, 10) and one.cavities == ("a", "c") and one.pulse_id.tolist() == [6]


def test_beam_current_is_checked_selected_and_concatenated():
    probe = np.ones((3, 2, 10), complex)
    beam = np.zeros((3, 10))
    beam[1, 3:7] = 4.5
    batch = PulseBatch(probe / 2, probe, 1e6, beam_current=beam)
    assert batch.has_beam and batch.beam_current.dtype == np.float64
    assert not batch.select([0, 2]).has_beam and batch.select([1]).beam_current[0, 4] == 4.5
    joined = concatenate([batch, PulseBatch(probe / 2, probe, 1e6, pulse_id=[3, 4, 5])])
    assert joined.beam_current.shape == (6, 10) and not joined.beam_current[3:].any()  # no beam: zero current
    assert batch.replace(beam_current=None).beam_current is None
    for bad, text in ((np.zeros((3, 9)), "beam_current has shape"), (np.full((3, 10), -1.0), ">= 0 mA"),
                      (np.full((3, 10), np.nan), "finite"), (np.full((3, 10), "x"), "numbers")):
        with pytest.raises(ValueError, match=text):
            PulseBatch(probe / 2, probe, 1e6, beam_current=bad)
