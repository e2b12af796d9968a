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
def test_an_abrupt_q0_drop_within_the_flattop_alarms(fitted, rise_hz, onset):
    """A zone opening late in the pulse: the pulse's own fitted gain absorbs most of it (these
    alarmed on neither pulse before the last quarter was also read at the reference's gain)."""
    detector, _ = fitted
    rng = np.random.default_rng(9)
    w12 = np.full((2, 2, 1820), W12)
    w12[..., onset:STOP] += 2 * np.pi * rise_hz
    pulses = _batch(w12, rng, 2).replace(pulse_id=np.array([100, 101]))
    decisions = detector.decide(pulses)
    assert decisions.alarm.all()
    own_only = detector.evaluator_.evaluate(
        *_features_and_residuals(detector, pulses), only=("half_bandwidth", "half_bandwidth_late",
                                                          "half_bandwidth_decay", "inverse_loaded_q",
                                                          "intrinsic_half_bandwidth"))[1]
    assert not own_only.any()
    nominal = detector.decide(_batch(W12, rng, 4).replace(pulse_id=np.arange(200, 204)))
    assert not nominal.alarm.any()


def _features_and_residuals(detector, pulses):
    from socc.detect.features import pulse_features

    features = pulse_features(pulses, "physics", calibration=False, drive_gain=detector.drive_gain_)
    return features, detector._residuals(features)
