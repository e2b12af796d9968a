"""Detector: reference, residuals, evaluators, statuses, streaming equivalence, scoring."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc import PulseBatch
from socc.detect import Detector, artificial_quench, score_decisions
from socc.errors import NotFittedError


def test_quench_ramp_is_detected_early_without_false_alarms(ramp):
    batch, truth = ramp
    decisions = Detector().fit(batch).decide(batch)
    score = score_decisions(truth.label[50:], decisions.alarm[50:], decisions.score[50:], decisions.status[50:])
    assert score.quench_events >= 2
    assert score.detected == score.quench_events
    assert score.detected_early == score.quench_events
    assert score.false_alarms == 0
    assert score.roc_auc > 0.95


def test_reference_pulses_are_marked_and_never_alarm(ramp):
    batch, _ = ramp
    decisions = Detector(reference_pulses=40).fit(batch).decide(batch.select(slice(0, 60)))
    assert np.all(decisions.status[:40] == "reference")
    assert not decisions.alarm[:40].any()
    assert np.all(decisions.status[40:] != "reference")


def test_pulse_by_pulse_equals_whole_batch(ramp):
    batch, _ = ramp
    detector = Detector().fit(batch)
    part = batch.select(slice(280, 330))
    whole = detector.decide(part)
    for k in range(0, 50, 7):
        one = detector.decide(part.select(k))
        assert np.array_equal(one.alarm[0], whole.alarm[k])
        assert_allclose(one.score[0], whole.score[k], rtol=1e-12)
        assert np.array_equal(one.status[0], whole.status[k])


def test_other_faults_do_not_raise_the_quench_alarm_and_are_named(faulty):
    batch, truth = faulty
    decisions = Detector().fit(batch).decide(batch)
    fault_pulses = (truth.label == 5) & (decisions.status == "ok")
    assert fault_pulses.sum() > 10
    assert decisions.alarm[fault_pulses].mean() <= 0.1
    named = decisions.fault[fault_pulses] != ""
    assert named.mean() > 0.5
    assert (decisions.fault[(truth.label == 0) & (decisions.status == "ok")] != "").mean() < 0.01


def test_bad_pulses_get_a_status_and_no_alarm(ramp):
    batch, _ = ramp
    detector = Detector().fit(batch)
    probe = batch.probe[51:55].copy()
    forward = batch.forward[51:55].copy()
    probe[0, 1, 300] = np.nan
    forward[1] = 0.0
    probe[1] = 1e-4
    probe[2, 0].real[probe[2, 0].real > 0.9 * probe[2, 0].real.max()] = 0.9 * probe[2, 0].real.max()
    bad = PulseBatch(forward, probe, sample_rate_hz=batch.sample_rate_hz, cavities=batch.cavities,
                     pulse_id=batch.pulse_id[51:55])
    decisions = detector.decide(bad)
    assert decisions.status[0, 1] == "invalid"
    assert np.all(decisions.status[1] == "no-rf")
    assert decisions.status[2, 0] == "invalid"
    assert not decisions.alarm[:3].any()
    assert np.all(decisions.status[3] == "ok")


@pytest.mark.parametrize("stage", [2, 3])
def test_artificial_quenches_raise_the_alarm(ramp, stage):
    batch, _ = ramp
    detector = Detector().fit(batch)
    nominal = batch.select(slice(51, 59))  # after the reference, before the ramps start
    assert not detector.decide(nominal).alarm.any()
    assert detector.decide(artificial_quench(nominal, stage)).alarm.all()


def test_svm_and_paper_rule_evaluators_run(ramp):
    batch, truth = ramp
    svm = Detector(evaluator="svm", rng=np.random.default_rng(0)).fit(batch)
    w1, w2, b = svm.evaluator_.boundary_
    assert w1 > 0  # a larger half bandwidth (r1 > 0 means Re lambda fell) is the quench side
    rule = Detector("subspace", evaluator="rule").fit(batch).decide(batch.select(slice(60, 120)))
    assert rule.alarm.shape == (60, batch.n_cavities) and np.isfinite(rule.score).all()


@pytest.mark.parametrize("method, evaluator", [("physics", "rule"), ("greybox", "rule"), ("loaded-q", "svm"),
                                               ("loaded-q", "rule")])
def test_an_evaluator_that_does_not_apply_to_a_method_is_refused(ramp, method, evaluator):
    """Regression: the paper's rule (Im(lambda_1) != 0) ran on the physics and grey-box
    eigenvalues, whose imaginary part is the cavity's real detuning: 100 % alarms."""
    batch, _ = ramp
    with pytest.raises(ValueError, match="does not apply to method"):
        Detector(method, evaluator).fit(batch)


def test_loaded_q_baseline_reports_the_decay_q(ramp):
    batch, _ = ramp
    decisions = Detector("loaded-q").fit(batch).decide(batch.select(slice(60, 70)))
    assert_allclose(np.nanmedian(decisions.loaded_q), 4.6e6, rtol=0.05)


def test_unfitted_and_bad_arguments(ramp):
    batch, _ = ramp
    with pytest.raises(NotFittedError):
        Detector().decide(batch)
    with pytest.raises(ValueError, match="unknown method"):
        Detector("magic").fit(batch)
    with pytest.raises(ValueError, match="at least 50 pulses"):
        Detector().fit(batch.select(slice(0, 10)))


def test_scoring_follows_the_contract():
    label = np.array([[0, 1, 2, 3, 4, 4, 0, 1, 1, 0, 5, 0, 2, 4, 3]]).T
    alarm = np.array([[0, 0, 1, 1, 0, 1, 0, 1, 0, 0, 1, 1, 0, 0, 1]]).T.astype(bool)
    score = score_decisions(label, alarm, score=alarm.astype(float))
    assert score.quench_events == 2
    assert score.detected == 2 and score.detected_early == 1
    assert score.leads == [1, 0]
    assert score.incipient_episodes == 1 and score.incipient_alarmed == 1
    assert score.false_alarms == 1 and score.nominal_pulses == 4
    assert score.false_trips == 1 and score.fault_pulses == 1
    assert score.as_row()["false alarms"] == "1 / 4"
    assert score.abrupt == 0
    # a collapse from a nominal pulse (0, 3): no precursor, counted as abrupt
    sudden = score_decisions(np.array([[0, 0, 3, 4, 0, 1, 2, 3]]).T, np.array([[0, 0, 1, 0, 0, 0, 1, 1]]).T.astype(bool))
    assert sudden.quench_events == 2 and sudden.abrupt == 1 and sudden.detected_early == 1
    assert sudden.as_row()["detected early"] == "1 / 2 (1 abrupt)"


# -- no silent blind spots (regressions of the review) ---------------------------------------

def _with_probe(batch, probe):
    from socc import PulseBatch

    return PulseBatch(batch.forward, probe, reflected=batch.reflected, sample_rate_hz=batch.sample_rate_hz,
                      pulse_id=batch.pulse_id, cavities=batch.cavities)


@pytest.fixture(scope="module")
def nominal_station():
    from socc.cavity import Station, StationConfig
    from socc.cavity.scenarios import records_to_batch

    rng = np.random.default_rng(3)
    config = StationConfig.tesla(4, rng)
    station = Station(config, rng)
    return records_to_batch([station.step(0.85 * config.quench_limit) for _ in range(64)], config), config


@pytest.mark.parametrize("method", ["physics", "subspace", "greybox", "loaded-q"])
def test_probe_glitches_and_clips_raise_no_quench_alarm_in_any_method(nominal_station, method):
    """Regression: subspace and greybox alarmed on one-sample probe glitches that the fault
    namer recognised; physics and loaded-q on glitches in the decay. Every method now bridges
    them before identifying, and an ADC clip (a component stuck at its extreme) is invalid."""
    batch, config = nominal_station
    reference, base = batch.select(slice(0, 60)), batch.select(slice(60, 61))
    probes = []
    for position in (300, 700, 900, 1200, 1450, 1600):  # fill, flattop, decay
        for size in (-0.3, -0.05, 0.05, 0.3):
            probe = base.probe[0].copy()
            probe[:, position] += size * config.quench_limit
            probes.append(probe)
    glitches = len(probes)
    for length in (2, 3, 10, 100):  # ADC saturation of I at the record's extreme
        probe = base.probe[0].copy()
        top = probe.real.max(axis=1, keepdims=True)
        window = slice(1100, 1100 + length)
        probe[:, window] = np.maximum(probe[:, window].real, top) + 1j * probe[:, window].imag
        probes.append(probe)
    n = len(probes)
    from socc import PulseBatch

    faulty = PulseBatch(np.repeat(base.forward, n, 0), np.stack(probes), reflected=np.repeat(base.reflected, n, 0),
                        sample_rate_hz=base.sample_rate_hz, pulse_id=100 + np.arange(n), cavities=base.cavities)
    decisions = Detector(method).fit(reference).decide(faulty)
    assert not decisions.alarm.any(), np.argwhere(decisions.alarm)
    assert (decisions.fault[:glitches] == "probe-glitch").mean() > 0.9
    assert (decisions.status[-2:] == "invalid").all()  # stuck for 10 and 100 samples


@pytest.mark.parametrize("options", [{"threshold": np.nan}, {"threshold": np.inf}, {"threshold": -1.0},
                                     {"threshold": 0.0}, {"min_shift_hz": np.nan}, {"threshold": "8"}])
def test_meaningless_evaluator_parameters_are_refused_by_name(ramp, options):
    """Regression: threshold=nan disabled every alarm."""
    batch, _ = ramp
    name = next(iter(options))
    with pytest.raises(ValueError, match=name):
        Detector(evaluator_options=options).fit(batch)
    from socc.detect import PaperRule, SVMEvaluator

    with pytest.raises(ValueError, match="sigmas"):
        Detector("subspace", PaperRule(sigmas=np.nan)).fit(batch)
    with pytest.raises(ValueError, match="C must"):
        Detector(evaluator=SVMEvaluator(C=np.nan)).fit(batch)


def test_pulses_of_another_rate_or_length_are_refused(ramp):
    """Regression: a 9.03 MHz batch judged against a 1 MHz reference alarmed on every pulse,
    a 0.5 MHz one never."""
    from socc import PulseBatch

    batch, _ = ramp
    detector = Detector().fit(batch)
    part = batch.select(slice(60, 62))
    other_rate = PulseBatch(part.forward, part.probe, sample_rate_hz=9.03e6, cavities=part.cavities)
    with pytest.raises(ValueError, match="9.03e\\+06 Hz.*1e\\+06 Hz"):
        detector.decide(other_rate)
    shorter = PulseBatch(part.forward[..., :1000], part.probe[..., :1000], sample_rate_hz=1e6, cavities=part.cavities)
    with pytest.raises(ValueError, match="1000 samples.*1820-sample"):
        detector.decide(shorter)


def test_detector_is_a_scikit_learn_estimator(ramp):
    from sklearn.base import clone

    from socc.detect import ThresholdEvaluator

    batch, _ = ramp
    given = ThresholdEvaluator(threshold=6.0)
    detector = Detector("physics", given, reference_pulses=40)
    assert detector.get_params()["reference_pulses"] == 40
    copy = clone(detector).set_params(reference_pulses=45)
    assert copy.reference_pulses == 45 and detector.reference_pulses == 40
    detector.fit(batch)
    assert not hasattr(given, "reference_")  # the passed evaluator is not fitted in place
    assert detector.evaluator_ is not given and detector.evaluator_.threshold_ == 6.0
    part = batch.select(slice(60, 70))
    assert np.array_equal(detector.score(part).alarm, detector.decide(part).alarm)  # alias kept


def test_one_name_means_one_detector_in_detect_and_evaluate(tmp_path, ramp):
    """Regression: `socc evaluate --methods greybox` ran the paper's rule, `socc detect
    --method greybox` the threshold: now both use the method's default evaluator."""
    from socc.detect import DEFAULT_EVALUATOR
    from socc.io import ArchiveWriter, read_detections
    from socc.pipelines import detect_archive, evaluate_archive, parse_method

    batch, truth = ramp
    path = tmp_path / "ramp.h5"
    part, part_truth = batch.select(slice(0, 90)), truth.select(slice(0, 90))
    with ArchiveWriter(path, part.cavities, part.n_samples, truth=True, quench_limit=truth.quench_limit) as writer:
        writer.append(part, part_truth)
    for method in ("physics", "loaded-q"):
        assert parse_method(method) == (method, DEFAULT_EVALUATOR[method])
        detect_archive(path, tmp_path / f"{method}.csv", method=method)
        table = read_detections(tmp_path / f"{method}.csv")
        evaluation = evaluate_archive(path, [method])
        scored = table["status"] != "reference"
        assert np.array_equal(table["alarm"][scored].reshape(-1, 4)[-40:].astype(bool),
                              evaluation.alarm[method][-40:])
    with pytest.raises(ValueError, match="does not apply"):
        parse_method("greybox:rule")


def test_the_integral_method_sees_quenches_earlier_at_the_reference_drive_gain(ramp, beamy):
    batch, truth = ramp
    scores = {}
    for method in ("physics", "integral"):
        detector = Detector(method).fit(batch)
        decisions = detector.update(batch.select(slice(50, None)))
        scores[method] = score_decisions(truth.label[50:], decisions.alarm)
    integral, physics = scores["integral"], scores["physics"]
    assert integral.false_alarms == 0 and integral.detected_early == integral.quench_events > 0
    assert integral.median_lead >= physics.median_lead
    assert integral.incipient_alarmed >= physics.incipient_alarmed
    assert detector.drive_gain_.shape == (batch.n_cavities,) and np.all(np.isfinite(detector.drive_gain_))
    # with the beam current given, beam switching stays nominal for it too
    batch, truth = beamy
    decisions = Detector("integral").fit(batch).update(batch)
    assert not decisions.alarm.any()
