"""Detection targets: false alarms, early detection, false trips, the paper's table.

Run: python benchmarks/bench_detection.py      (10-20 minutes on one core)

Seeds 7001-7003 (the tests never use them). Archives are simulated in memory.
1. Nominal: 32 cavities x 3200 pulses (102,400 cavity-pulses) with set-point changes of
   +/-20 % around the reference and static detuning up to +/-50 Hz.
2. Quench ramps: 16 cavities x 1500 pulses.
3. Other faults: 8 cavities x 1500 pulses, faults on about 8 % of the pulses.
4. The paper's table: false alarms on 5,000 nominal cavity-pulses and detection of 15 quench
   events, for every method (physics, subspace with the paper's rule and SVM, loaded Q).
"""

from __future__ import annotations

import time

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

from socc import Truth, concatenate  # noqa: E402
from socc.cavity import Station, StationConfig  # noqa: E402
from socc.cavity.scenarios import QuenchRamp, Scenario, make_scenario, simulate  # noqa: E402
from socc.detect import Detector, score_decisions  # noqa: E402

REFERENCE = 50


def simulate_batch(config, scenario, n_pulses, rng):
    parts = list(simulate(scenario, Station(config, rng), n_pulses, chunk=64))
    return concatenate([p[0] for p in parts]), Truth.concatenate([p[1] for p in parts])


def run(spec, batch, truth, rng):
    method, _, evaluator = spec.partition(":")
    # warm-up: numba's compilation (a cold cache) is not part of the detection rate
    Detector(method, rng=np.random.default_rng(0)).fit(batch).decide(batch.select(slice(REFERENCE, REFERENCE + 2)))
    start = time.perf_counter()
    detector = Detector(method, evaluator or "threshold", rng=rng).fit(batch)
    decisions = detector.decide(batch.select(slice(REFERENCE, None)))
    elapsed = time.perf_counter() - start
    label = truth.label[REFERENCE:]
    score = score_decisions(label, decisions.alarm, decisions.score, decisions.status)
    nominal = (label == 0) & (decisions.status == "ok")
    return score, decisions, elapsed, float(np.max(decisions.score[nominal])) if nominal.any() else float("nan")


def nominal_case():
    rng = np.random.default_rng(7001)
    config = StationConfig.tesla(32, rng, tuner_offset_hz=50.0)
    scenario = Scenario(config, rng, setpoint_changes=True)
    scenario.plan_base = scenario.base.copy()
    batch, truth = simulate_batch(config, scenario, 3200 + REFERENCE, rng)
    return batch, truth


def main():
    lines = ["## Detection (`benchmarks/bench_detection.py`)", ""]
    batch, truth = nominal_case()
    sp = batch.setpoint_per_cavity()
    span = (sp / sp[:REFERENCE].mean(0)).ravel()
    score, decisions, seconds, worst = run("physics:threshold", batch, truth, np.random.default_rng(1))
    rate = decisions.alarm.size / seconds
    lines += [
        f"**Nominal:** {score.nominal_pulses:,} nominal cavity-pulses (32 cavities), set point "
        f"{span.min():.0%}-{span.max():.0%} of the reference's, static detuning up to "
        f"{np.abs(StationConfig.tesla(32, np.random.default_rng(7001), tuner_offset_hz=50.0).tuner_offset_hz).max():.0f} Hz: "
        f"false alarms **{score.false_alarms} / {score.nominal_pulses}** (physics, threshold 8 sigma); the largest "
        f"nominal score was {worst:.1f} sigma. Detection ran at {rate:,.0f} cavity-pulses/s.",
        "",
    ]
    del decisions
    score, decisions, seconds, worst = run("integral:threshold", batch, truth, np.random.default_rng(1))
    lines += [
        f"The same pulses with `integral` (the energy balance in integral form at the reference's drive gain, "
        f"spread floor 0.02 Hz, smallest rise 0.25 Hz): false alarms **{score.false_alarms} / {score.nominal_pulses}**, "
        f"largest nominal score {worst:.1f} sigma, {decisions.alarm.size / seconds:,.0f} cavity-pulses/s.",
        "",
    ]
    paper_nominal = (batch.select(slice(0, REFERENCE + 160)), Truth(
        label=truth.label[:REFERENCE + 160], q0_min=truth.q0_min[:REFERENCE + 160],
        half_bandwidth_hz=truth.half_bandwidth_hz[:REFERENCE + 160], detuning_hz=truth.detuning_hz[:REFERENCE + 160],
        quench_limit=truth.quench_limit, fault=truth.fault[:REFERENCE + 160]))
    del batch, decisions

    rng = np.random.default_rng(7002)
    config, _ = make_scenario("quench-ramp", 16, rng)
    ramp = QuenchRamp(config, rng)
    ramp_batch, ramp_truth = simulate_batch(config, ramp, 1500, rng)
    rng = np.random.default_rng(7003)
    config, faults = make_scenario("faults", 8, rng)
    fault_batch, fault_truth = simulate_batch(config, faults, 1500, rng)

    specs = ("physics:threshold", "physics:svm", "integral:threshold", "subspace:rule", "subspace:svm",
             "loaded-q:threshold")
    lines += ["**Quench ramps** (16 cavities x 1,450 scored pulses) and **other faults** (8 cavities x 1,450):", "",
              "| method | quench events detected | detected early | median lead | incipient episodes alarmed | "
              "ROC-AUC | false alarms (ramp archive) | false trips (fault archive) | cavity-pulses/s |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    table = []
    for spec in specs:
        q, _, seconds, _ = run(spec, ramp_batch, ramp_truth, np.random.default_rng(2))
        f, _, _, _ = run(spec, fault_batch, fault_truth, np.random.default_rng(3))
        speed = (ramp_batch.n_pulses - REFERENCE) * ramp_batch.n_cavities / seconds
        lines.append(f"| {spec} | {q.detected} / {q.quench_events} | {q.detected_early} / {q.quench_events} | "
                     f"{q.median_lead:.1f} | {q.incipient_alarmed} / {q.incipient_episodes} | {q.roc_auc:.3f} | "
                     f"{q.false_alarms} / {q.nominal_pulses} | {f.false_trips} / {f.fault_pulses} | {speed:,.0f} |")
        table.append((spec, q))
    # the paper's table: 5,000 nominal cavity-pulses and 15 quench events
    nominal_batch, nominal_truth = paper_nominal
    lines += ["", "**The paper's table, remade** (false alarms on 5,000 nominal cavity-pulses; the first 15 "
                  "quench events of the ramp archive):", "",
              "| method | false alarms | quench events detected |", "| --- | ---: | ---: |",
              "| paper (XFEL data, zero detuning) | 0 / 5000 | 15 / 15 |"]
    for spec, q in table:
        n, _, _, _ = run(spec, nominal_batch, nominal_truth, np.random.default_rng(4))
        first = q.events[:15]
        lines.append(f"| {spec} | {n.false_alarms} / {n.nominal_pulses} | "
                     f"{sum(e['detected'] for e in first)} / {len(first)} |")
    write_section("bench_detection", "\n".join(lines))


if __name__ == "__main__":
    main()
