"""Detector.traces: the intra-pulse half bandwidth read at the reference's drive gain keeps its
level whether or not the pulse is nominal; a pulse's own fitted gain moves the whole trace."""

import numpy as np
import pytest

from socc import PulseBatch
from socc.cavity import simulate_cavity
from socc.detect import Detector
from socc.sysid import identify

TS = 1e-6
EXT = 2 * np.pi * 141.0          # external half bandwidth, rad/s
W12 = 2 * np.pi * 141.5          # nominal half bandwidth (Q0 ~ 1e10)
ONSET, STOP = 1000, 1420         # a quench zone from 1000 us to the end of the RF
RISE = 2 * np.pi * 20.0


def _forward(n_pulses, n_cavities=2):
    drive = np.r_[np.zeros(20), np.full(750, 24.0), np.full(650, 12.0), np.zeros(400)] + 0j
    return np.broadcast_to(drive, (n_pulses, n_cavities, drive.size)).copy()


def _batch(w12, rng, n_pulses):
    forward = _forward(n_pulses)
    probe = simulate_cavity(forward, w12, 2 * np.pi * 20.0, EXT, TS)
    noise = 2e-3 * (rng.standard_normal(probe.shape) + 1j * rng.standard_normal(probe.shape))
    return PulseBatch(forward, probe + noise, sample_rate_hz=1 / TS, pulse_id=np.arange(n_pulses))


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(5)
    detector = Detector(reference_pulses=30, calibration=False).fit(_batch(W12, rng, 30))
    w12 = np.full((2, 2, 1820), W12)
    w12[..., ONSET:STOP] += RISE
    return detector, _batch(w12, rng, 2)


def test_reference_gain_trace_reads_nominal_before_the_onset_and_the_rise_after(fitted):
    detector, quenching = fitted
    trace, detuning = detector.traces(quenching)
    assert trace.shape == quenching.probe.shape
    before = np.nanmean(trace[..., 300:ONSET - 40], axis=-1)
    after = np.nanmean(trace[..., ONSET + 40:STOP - 20], axis=-1)
    np.testing.assert_allclose(before, W12, atol=2 * np.pi * 0.2)
    np.testing.assert_allclose(after, W12 + RISE, atol=2 * np.pi * 0.3)
    np.testing.assert_allclose(np.nanmean(detuning[..., 300:STOP - 20], axis=-1), 2 * np.pi * 20.0,
                               atol=2 * np.pi * 0.5)
    assert np.all(np.isnan(trace[..., :15]))   # before the RF: no field, no trace


def test_a_pulse_own_gain_moves_the_trace_before_the_onset(fitted):
    detector, quenching = fitted
    own = identify(quenching, "inverse", calibration=False, keep_traces=True, fits=False)
    before = np.nanmean(own.extra["half_bandwidth_trace"][..., 300:ONSET - 40], axis=-1)
    assert np.all(np.abs(before - W12) > 2 * np.pi * 1.0)   # the fit's gain absorbed part of the rise


def test_traces_are_refused_for_pulses_of_another_station(fitted):
    detector, quenching = fitted
    with pytest.raises(ValueError, match="cavities"):
        detector.traces(quenching.replace(cavities=("A", "B")))


def test_pulse_figure_shows_the_trace_in_hz_against_the_reference(fitted, tmp_path):
    from socc.report import pulse_figure

    detector, quenching = fitted
    trace = detector.traces(quenching)[0][0, 1]
    fig = pulse_figure(quenching, 0, 1, half_bandwidth=trace, reference_half_bandwidth=W12,
                       path=tmp_path / "pulse.png")
    axes = fig.axes
    assert len(axes) == 3 and axes[2].get_ylabel() == "half bandwidth (Hz)"
    raw, smooth, reference = axes[2].lines
    np.testing.assert_allclose(raw.get_ydata(), trace / (2 * np.pi), equal_nan=True)
    # the 64 us running mean: nominal before the onset, the rise after it
    t = raw.get_xdata()
    before, after = (t > 300) & (t < ONSET - 64), (t > ONSET + 64) & (t < STOP - 64)
    assert np.nanmax(np.abs(smooth.get_ydata()[before] - W12 / (2 * np.pi))) < 1.0
    assert np.nanmin(smooth.get_ydata()[after]) > (W12 + RISE) / (2 * np.pi) - 1.0
    assert reference.get_ydata()[0] == pytest.approx(W12 / (2 * np.pi))
    assert (tmp_path / "pulse.png").stat().st_size > 10_000
    assert len(pulse_figure(quenching, 0, 1).axes) == 2   # without a trace: amplitude and phase


@pytest.mark.parametrize("rise_hz, onset", [(5.0, 1300), (2.0, 1000)])
def test_an_abrupt_q0_drop_within_the_flattop_alarms_with_the_late_quarter_at_the_reference_gain(rise_hz, onset):
    """A zone opening late in the pulse: the pulse's own fitted gain absorbs most of it, so the
    default detector misses it (a known limit, docs/methods.md); the option reads it in full."""
    rng = np.random.default_rng(9)
    reference = _batch(W12, rng, 30)
    default = Detector(reference_pulses=30, calibration=False).fit(reference)
    late = Detector(reference_pulses=30, calibration=False, late_at_reference_gain=True).fit(reference)
    w12 = np.full((2, 2, 1820), W12)
    w12[..., onset:STOP] += 2 * np.pi * rise_hz
    pulses = _batch(w12, rng, 2).replace(pulse_id=np.array([100, 101]))
    assert late.decide(pulses).alarm.all()
    assert not default.decide(pulses).alarm.any()
    nominal = _batch(W12, rng, 4).replace(pulse_id=np.arange(200, 204))
    assert not late.decide(nominal).alarm.any()
    assert late.decide(nominal).score.max() < 8


def test_late_at_reference_gain_is_for_the_physics_method_only():
    with pytest.raises(ValueError, match="physics"):
        Detector("loaded-q", late_at_reference_gain=True).fit(_batch(W12, np.random.default_rng(1), 50))
    with pytest.raises(ValueError, match="True or False"):
        Detector(late_at_reference_gain="yes").fit(_batch(W12, np.random.default_rng(1), 50))


def test_the_slope_reads_the_late_quarter_at_another_gain(fitted):
    from socc.detect.features import pulse_features

    detector, quenching = fitted
    g0 = detector.reference_.median["drive_gain"]
    g1 = g0 * 1.05 * np.exp(0.02j)
    at_g0 = pulse_features(quenching, "physics", calibration=False, drive_gain=g0)
    at_g1 = pulse_features(quenching, "physics", calibration=False, drive_gain=g1)
    read = at_g0.half_bandwidth_reference + np.real((g1 - g0) * at_g0.half_bandwidth_reference_slope)
    # linear in the gain but for the pole's (lambda Ts)^2 / 12 term
    np.testing.assert_allclose(read, at_g1.half_bandwidth_reference, rtol=1e-6)
    assert np.all(np.abs(at_g1.half_bandwidth_reference - at_g0.half_bandwidth_reference) > 2 * np.pi * 1.0)


def _moved_batch(rng, n_pulses, first_id, ext):
    forward = _forward(n_pulses)
    probe = simulate_cavity(forward, W12 + (ext - EXT), 2 * np.pi * 20.0, ext, TS)
    probe = probe + 2e-3 * (rng.standard_normal(probe.shape) + 1j * rng.standard_normal(probe.shape))
    return PulseBatch(forward, probe, sample_rate_hz=1 / TS, pulse_id=first_id + np.arange(n_pulses))


def test_after_a_logged_coupler_move_the_late_quarter_is_learnt_again_at_the_new_gain():
    rng = np.random.default_rng(11)
    detector = Detector(reference_pulses=30, calibration=False, late_at_reference_gain=True)
    detector.fit(_moved_batch(rng, 30, 0, EXT))
    moved = _moved_batch(rng, 140, 30, 1.05 * EXT)          # Qext 5 % down from pulse 30 on, logged
    decisions = detector.update(moved, events=[(30, name, "qext-move") for name in moved.cavities])
    assert not decisions.alarm.any()
    assert all(rows is None for rows in detector.relearning_)   # learnt again ...
    gain = detector.reference_.median["drive_gain"]
    np.testing.assert_allclose(np.abs(gain), 2 * 1.05 * EXT, rtol=0.01)   # ... at the new coupling
    later = detector.update(_moved_batch(rng, 20, 170, 1.05 * EXT))
    assert not later.alarm.any() and later.score.max() < 8
