"""`Detector(late_at_reference_gain=True)` on bench_beam's beam and coupler archives: false alarms.

Run: python benchmarks/bench_late_gain.py      (about 12 minutes)

The archives of `bench_beam.py` (same scenarios and seeds: beam 8 cavities x 12,550 pulses with
the current recorded, couplers 8 x 8,000 with Qext drifting and logged moves), judged pulse after
pulse by `Detector.update` with the events given, once by the default and once with the option.
"""

from __future__ import annotations

import tempfile
import time
import warnings
from pathlib import Path

from _report import write_section



from bench_beam import simulate_archive  # noqa: E402
from socc.detect import Detector  # noqa: E402
from socc.io import open_archive  # noqa: E402


def false_alarms(path, late):
    with open_archive(path) as archive, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        events, n, truth = archive.events(), archive.info.n_pulses, archive.truth()
        detector = Detector(late_at_reference_gain=late).fit(archive.batch(0, 50))
        alarms = nominal = 0
        for start in range(50, n, 64):
            part = archive.batch(start, min(start + 64, n))
            decisions = detector.update(part, events=[e for e in events if start <= e[0] < start + 64])
            label = truth.label[start:start + 64]
            nominal += int(((label == 0) & (decisions.status == "ok")).sum())
            alarms += int((decisions.alarm & (label == 0)).sum())
    return alarms, nominal


def main():
    lines = ["## The last quarter at the reference's drive gain on the beam and coupler archives "
             "(`benchmarks/bench_late_gain.py`)", "",
             "False alarms / nominal cavity-pulses, `Detector.update` with the events given.", "",
             "| archive | default | `late_at_reference_gain=True` | seconds (default, option) |",
             "| --- | ---: | ---: | ---: |"]
    with tempfile.TemporaryDirectory(prefix="socc-bench-late-") as folder:
        folder = Path(folder)
        for name, scenario, n_pulses, seed, options in (
                ("couplers.h5", "couplers", 8000, 8102, {}),
                ("beam.h5", "beam", 12_550, 8101, {"fraction": (0.6, 1.0)})):
            simulate_archive(folder / name, scenario, 8, n_pulses, seed, **options)
            results, seconds = [], []
            for late in (False, True):
                started = time.perf_counter()
                results.append(false_alarms(folder / name, late))
                seconds.append(time.perf_counter() - started)
            (a0, n0), (a1, n1) = results
            lines.append(f"| {scenario} | {a0} / {n0:,} | {a1} / {n1:,} | {seconds[0]:.0f}, {seconds[1]:.0f} |")
            (folder / name).unlink()
    write_section("bench_late_gain", "\n".join(lines))


if __name__ == "__main__":
    main()
