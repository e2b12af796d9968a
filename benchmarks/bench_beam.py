"""A machine with beam and moving couplers: socc's default, the paper's method and loaded Q.

Run: python benchmarks/bench_beam.py [--quick]      (about 15 minutes on one core; --quick: 2)

Seeds 8101-8103 (the tests never use them). Each part simulates an archive (in a temporary
folder) and scores it with ``socc.pipelines.evaluate_archive``, the code of ``socc evaluate``:
the reference follows slow drifts (``Detector.update``) and, "with events", the archive's logged
coupler moves re-learn their cavity.

1. Beam: 8 cavities x 12,550 pulses (100,000 nominal cavity-pulses after the reference), set
   points at 60-100 % of the limits, beam switched on/off and its current changed (0.5-5 mA)
   at random pulses, 95 % beam-loading compensation; scored with the beam current recorded,
   and on the same pulses without it.
2. Couplers: quench ramps (half of 8 cavities) through coupler heating drift of 1 %/h (the
   clock compressed 10x) and 5 % Qext moves of random cavities (one every ~600 pulses); with
   and without the events.
3. A day: 4 cavities x 86,400 pulses (a day at 10 Hz, clock compressed 10x): set-point changes,
   beam on/off and charge changes, coupler drift, a logged 5 % move, microphonic bursts, a
   temperature cycle of the tuners, two cavities ramped into a quench.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

from socc.cavity import PulseTiming, Station  # noqa: E402
from socc.cavity.scenarios import make_scenario, simulate  # noqa: E402
from socc.detect.scoring import CAUSES  # noqa: E402
from socc.io import record  # noqa: E402
from socc.pipelines import evaluate_archive  # noqa: E402

SPECS = ["physics:threshold", "subspace:svm", "subspace:rule", "loaded-q:threshold"]
NAMES = {"physics:threshold": "socc (physics, threshold)", "subspace:svm": "paper (subspace + SVM)",
         "subspace:rule": "paper (subspace + rule)", "loaded-q:threshold": "loaded Q (XFEL today)"}


def simulate_archive(path, scenario_name, n_cavities, n_pulses, seed, drop_beam=False, **options):
    rng = np.random.default_rng(seed)
    config, scenario = make_scenario(scenario_name, n_cavities, rng, timing=PulseTiming())
    for name, value in options.items():
        setattr(scenario, name, value)
    if "fraction" in options:   # set points drawn anew in the asked range
        scenario.base = config.quench_limit * rng.uniform(*options["fraction"], n_cavities)
        scenario.setpoint = scenario.base.copy()
    chunks = simulate(scenario, Station(config, rng), n_pulses, chunk=64)
    if drop_beam:
        chunks = ((b.replace(beam_current=None), t) for b, t in chunks)
    record(chunks, path, overwrite=True,
           events=lambda: [(i, config.names[c], kind) for i, c, kind in scenario.events])


def rows(evaluation, label):
    out = []
    for spec, score in evaluation.scores.items():
        causes = evaluation.causes[spec]
        by_cause = ", ".join(f"{name} {causes[name][0]}/{causes[name][1]}" for name in CAUSES if causes[name][1])
        abrupt = f" ({score.abrupt} abrupt)" if score.abrupt else ""
        events = (f"{score.detected}/{score.quench_events}, early {score.detected_early}/{score.quench_events}{abrupt}, "
                  f"lead {score.median_lead:.1f}") if score.quench_events else "none"
        out.append(f"| {NAMES.get(spec, spec)} | {label} | {score.false_alarms} / {score.nominal_pulses} | "
                   f"{by_cause} | {evaluation.decay_only[spec]} | {events} |")
    return out


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="smaller archives (a check, not the figures)")
    args = parser.parse_args()
    scale = 0.1 if args.quick else 1.0
    lines = ["## Beam, couplers and a day (`benchmarks/bench_beam.py`)", "",
             "Scored by `socc evaluate`'s code (`evaluate_archive`, reference following on). False alarms by "
             "cause: alarms / nominal cavity-pulses that went through it (`socc.detect.scoring.condition_of`). "
             "\"decay only\": cavity-pulses judged on their decays alone (a beam nobody told the detector about, "
             "`beam-unrecorded`). \"abrupt\": quench events with no incipient or soft pulse before the collapse "
             "(set points at the limit): no method can see those early.", "",
             "| method | data | false alarms | by cause | decay only | quench events (detected, early, median lead) |",
             "| --- | --- | ---: | --- | ---: | --- |"]
    timings = []
    with tempfile.TemporaryDirectory(prefix="socc-bench-beam-") as folder:
        folder = Path(folder)
        n_beam = int(12_550 * scale)
        started = time.perf_counter()
        simulate_archive(folder / "beam.h5", "beam", 8, n_beam, 8101, fraction=(0.6, 1.0))
        simulate_archive(folder / "blind.h5", "beam", 8, n_beam, 8101, drop_beam=True, fraction=(0.6, 1.0))
        timings.append(("simulate beam (x2)", time.perf_counter() - started))
        for name, label in (("beam.h5", "beam current recorded"), ("blind.h5", "beam current not recorded")):
            started = time.perf_counter()
            lines += rows(evaluate_archive(folder / name, SPECS), f"beam, {label}")
            timings.append((f"evaluate {name}", time.perf_counter() - started))
        started = time.perf_counter()
        simulate_archive(folder / "couplers.h5", "couplers", 8, int(8000 * scale), 8102)
        timings.append(("simulate couplers", time.perf_counter() - started))
        for use_events, label in ((True, "couplers, events given"), (False, "couplers, no events")):
            lines += rows(evaluate_archive(folder / "couplers.h5", SPECS, use_events=use_events), label)
        started = time.perf_counter()
        day = max(int(86_400 * scale), 1000)
        simulate_archive(folder / "day.h5", "day", 4, day, 8103)
        timings.append(("simulate day", time.perf_counter() - started))
        for use_events, label in ((True, "a day, events given"), (False, "a day, no events")):
            lines += rows(evaluate_archive(folder / "day.h5", SPECS, use_events=use_events), label)
    lines += ["", "Targets: beam (current given) 0 false alarms per 100,000 nominal cavity-pulses for socc's default; "
              "Qext drift and 5 % steps with events: 0 false alarms, every quench event detected, >= 95 % early.", "",
              "Run time: " + ", ".join(f"{name} {seconds:.0f} s" for name, seconds in timings) + "."]
    if args.quick:
        print("\n".join(lines))
    else:
        write_section("bench_beam", "\n".join(lines))


if __name__ == "__main__":
    main()
