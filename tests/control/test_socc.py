"""The SOCC law: the paper's five rules, the safety limits, the audit, the refusals."""

import numpy as np
import pytest

from socc.control import FixedLimiter, LimitFinder, SlowWalk, SOCCController


def test_rises_with_steps_that_shrink_toward_the_limit():
    law = SOCCController(20.0, 25.0, approach=0.2, max_step=1.0, min_step=0.01, uncertainty=0.0, max_rise=2.0)
    steps = []
    for _ in range(10):
        before = law.setpoint
        steps.append(law.update(False) - before)
    assert all(b <= a + 1e-12 for a, b in zip(steps, steps[1:]))
    assert steps[0] == pytest.approx(0.2 * 5.0)


def test_a_quench_goes_back_two_steps_and_the_rise_resumes_smaller():
    law = SOCCController(24.0, 25.0, approach=0.5, min_step=0.05, max_step=1.0, uncertainty=0.0, min_back_off=0.0)
    s = [law.setpoint]
    for _ in range(3):
        s.append(law.update(False))
    step_before = s[-1] - s[-2]
    after = law.update(True)
    assert after == pytest.approx(s[-3])          # rule 2: the set point of two steps before
    assert law.audit[-1].reason.startswith("quench detected")
    rise = law.update(False) - after
    assert 0 < rise < step_before                 # rule 3: smaller steps after a quench


def test_three_quenches_in_a_row_lower_considerably_then_hold_and_reset():
    law = SOCCController(24.0, 25.0, recovery_drop=0.1, recovery_pulses=5)
    for _ in range(5):
        law.update(False)
    top = law.setpoint
    law.update(True)
    law.update(True)
    low = law.update(True)
    assert low < top - 0.1 * 0.9 * 25.0          # rule 4: considerably lower
    held = [law.update(False) for _ in range(5)]
    assert held == [low] * 5                      # the cavity recovers
    assert law.step_factor == 1.0                 # rule 5: reset
    assert law.update(False) > low                # and rise again


def test_safety_limits_no_rule_can_cross():
    law = SOCCController(20.0, 25.0, hard_max=25.5, max_rise=0.05, max_step=2.0, min_step=0.5, uncertainty=0.0)
    values = [law.update(False) for _ in range(200)]
    assert max(values) <= 25.5
    assert np.max(np.diff([20.0] + values)) <= 0.05 + 1e-12
    held = law.update(False, valid=False)
    assert held == values[-1]                     # invalid / no-RF: hold, never rise
    law.update(None)
    law.update(None)
    assert law.setpoint == held                   # missing decisions: hold first
    lowered = law.update(None)                    # then the watchdog lowers
    assert lowered < held
    assert "watchdog" in law.audit[-1].reason
    assert len(law.audit) == law.pulse


@pytest.mark.parametrize("kwargs, text", [
    (dict(setpoint=26.0, quench_limit=25.0), "below quench_limit"),
    (dict(setpoint=20.0, quench_limit=25.0, min_step=-0.1), "min_step"),
    (dict(setpoint=20.0, quench_limit=25.0, hard_max=24.0), "hard_max 24.0 is below quench_limit"),
    (dict(setpoint=20.0, quench_limit=25.0, recovery_pulses=0), "recovery_pulses"),
    (dict(setpoint=20.0, quench_limit=-1.0), "quench_limit must be positive"),
    (dict(setpoint=float("nan"), quench_limit=25.0), "setpoint must be a finite number"),
    (dict(setpoint=20.0, quench_limit=25.0, hard_max=float("nan")), "hard_max must be a finite number"),
    (dict(setpoint=20.0, quench_limit=25.0, floor=21.0), "at or above floor"),
])
def test_contradictory_parameters_are_refused(kwargs, text):
    with pytest.raises(ValueError, match=text):
        SOCCController(**kwargs)


def test_limit_finder_brackets_a_sharp_threshold():
    true = 24.3
    finder = LimitFinder(20.0, 25.0, onset_offset=0.0)
    for _ in range(500):
        finder.update(finder.setpoint > true)
        if finder.done:
            break
    limit, uncertainty = finder.estimate
    assert finder.done and finder.pulses < 300
    assert abs(limit - true) <= uncertainty + 1e-9
    assert uncertainty < 0.01 * true


def test_baselines():
    fixed = FixedLimiter(20.0, 25.0)
    assert fixed.update(True) == pytest.approx(22.5)
    walk = SlowWalk(20.0, 25.0, step=0.2, every=3)
    values = [walk.update(False) for _ in range(6)]
    assert values[-1] == pytest.approx(20.4)
    assert walk.update(True) == pytest.approx(20.0)


# -- safe to leave running for months (regressions of the review) -----------------------------

@pytest.mark.parametrize("quench", ["no", "yes", np.nan, 2, 0, 1.0, [False]])
def test_update_refuses_anything_but_booleans(quench):
    """Regression: "no", NaN and 2 counted as a quench, valid="no" as valid."""
    law = SOCCController(20.0, 25.0)
    with pytest.raises(TypeError, match="quench must be True, False or None"):
        law.update(quench)
    with pytest.raises(TypeError, match="valid must be True or False"):
        law.update(False, valid="no")
    assert law.pulse == 0 and law.setpoint == 20.0
    assert law.update(np.bool_(False)) > 20.0 and law.update(np.bool_(True), valid=np.bool_(True)) < 25.0


def test_memory_stays_bounded_over_half_a_million_updates():
    """Regression: history and audit grew by one entry per pulse (177 MB per million)."""
    seen = {"count": 0, "last": None}

    def sink(record):
        seen["count"] += 1
        seen["last"] = record

    law = SOCCController(20.0, 25.0, audit_size=500, audit_sink=sink)
    alarms = np.random.default_rng(0).random(500_000) < 0.01
    for alarm in alarms[:100_000]:
        law.update(bool(alarm))
    assert len(law.audit) == 500 and len(law.history) == 3 and len(law._clean) <= law.clean_pulses
    assert seen["count"] == 100_000 and seen["last"] is law.audit[-1]  # the sink saw every record
    import tracemalloc

    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for alarm in alarms[100_000:]:
        law.update(bool(alarm))
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(stat.size_diff for stat in after.compare_to(before, "filename")
                if "control/socc.py" in str(stat.traceback))
    assert grown < 200_000, grown  # a few records' worth, not 70 MB


@pytest.mark.parametrize("rate", [0.01, 0.05])
def test_random_false_alarms_do_not_walk_the_setpoint_down(rate):
    """Regression: 1 % random false alarms walked a 30 MV/m cavity down to 7.7 MV/m, 5 % to
    1 MV/m. Alarms below the proven gradient now hold the set point (state suspect)."""
    rng = np.random.default_rng(1)
    limit = 30.0
    law = SOCCController(0.85 * limit, limit)
    setpoints, states = [], set()
    for _ in range(100_000):  # about 3 hours at 10 Hz
        # the cavity itself never quenches below its limit; the detector alarms at random
        law.update(bool(law.setpoint > limit or rng.random() < rate))
        setpoints.append(law.setpoint)
        states.add(law.state)
    assert min(setpoints) >= law.floor
    assert np.mean(setpoints[-10_000:]) > 0.8 * limit
    assert "suspect" in states
    assert any(r.state == "suspect" and "detector suspect" in r.reason for r in law.audit)


def test_a_real_quench_below_the_proven_gradient_still_recovers():
    """Alarms in a row (thermal runaway) below the proven gradient are a real quench: rule 4."""
    law = SOCCController(24.0, 25.0, clean_pulses=10)
    for _ in range(30):
        law.update(False)
    proven = law.proven
    assert proven is not None and proven >= 24.0
    law._setpoint = proven - 0.5  # an operator lowered it; the cavity has degraded
    first = law.update(True)
    assert law.state == "suspect" and first == proven - 0.5
    law.update(True)
    third = law.update(True)
    assert law.state == "recovery" and third < proven - 0.5


def test_the_watchdog_never_goes_below_the_floor():
    law = SOCCController(20.0, 25.0, floor=15.0)
    for _ in range(100):
        law.update(None)
    assert law.setpoint == 15.0 and "floor" in law.audit[-1].reason


def test_the_proven_gradient_is_the_lowest_of_each_window_of_a_clean_run():
    """The O(1) sliding minimum gives what min() over the last clean_pulses set points gives."""
    rng = np.random.default_rng(3)
    law = SOCCController(20.0, 25.0, clean_pulses=7, proven=None)
    run, proven = [], None
    for setpoint in rng.uniform(15, 25, 400):
        if rng.random() < 0.03:
            law._end_clean_run()
            run = []
            continue
        law._note_clean(float(setpoint))
        run.append(float(setpoint))
        if len(run) >= 7:
            lowest = min(run[-7:])
            proven = lowest if proven is None else max(proven, lowest)
        assert law.proven == proven
