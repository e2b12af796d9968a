"""Many archives on Dask: serial in one process against 1 and 2 local workers, in the same run.

Run: python benchmarks/bench_scale.py [--archives 16]      (about 5 minutes)

16 archives of 8 cavities x 300 pulses (``socc simulate --scenario mixed``, seeds 8501-), each
detected (``socc.scale.detect_many``: physics, threshold, following drifts) into its table;
wall time from the call to the last table, cluster start-up included and reported apart. The
tables of every run are compared with the serial ones (identical, row for row). From the
measured cost per cavity-pulse of one worker, the number of such workers that replays one day
of the whole European XFEL (800 cavities x 10 Hz x 86,400 s) in one hour.
"""

from __future__ import annotations

import argparse
import filecmp
import tempfile
import time
from pathlib import Path

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

from socc.cavity import Station  # noqa: E402
from socc.cavity.scenarios import make_scenario, simulate  # noqa: E402
from socc.io import record  # noqa: E402
from socc.scale import _client, detect_many  # noqa: E402

CAVITIES, PULSES = 8, 300


def make_archives(folder, count):
    paths = []
    for k in range(count):
        rng = np.random.default_rng(8501 + k)
        config, scenario = make_scenario("mixed", CAVITIES, rng)
        path = folder / f"station{k:02d}.h5"
        record(simulate(scenario, Station(config, rng), PULSES, chunk=64), path, overwrite=True)
        paths.append(str(path))
    return paths


def _warm(path, folder):
    import os

    from socc.scale import detect_task

    os.makedirs(folder, exist_ok=True)
    detect_task(path, os.path.join(folder, f"{os.getpid()}.csv"), {})


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--archives", type=int, default=16)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="socc-bench-scale-") as folder:
        folder = Path(folder)
        paths = make_archives(folder, args.archives)
        detect_many(paths[:1], folder / "warm")           # kernels compiled and cached before timing
        cavity_pulses = len(paths) * CAVITIES * PULSES
        rows, outputs = [], {}
        started = time.perf_counter()
        detect_many(paths, folder / "serial")
        rows.append(("serial, this process", None, time.perf_counter() - started))
        outputs["serial"] = folder / "serial"
        for workers in (1, 2):
            started = time.perf_counter()
            with _client(workers, None, False) as client:
                from socc.scale import detect_task, outputs_for

                # every worker loads socc and its compiled kernels (numba's cache) once, first
                client.run(_warm, paths[0], str(folder / f"warm{workers}"))
                up = time.perf_counter() - started

                out = folder / f"workers{workers}"
                out.mkdir()
                targets = outputs_for(paths, out, ".csv")
                begun = time.perf_counter()
                futures = [client.submit(detect_task, p, targets[p], {}, pure=False) for p in paths]
                results = client.gather(futures)
                wall = time.perf_counter() - begun
            assert all("error" not in r for r in results), results
            rows.append((f"{workers} local worker{'s' if workers > 1 else ''}", up, wall))
            outputs[workers] = out
        same = all(filecmp.cmp(outputs["serial"] / Path(p).with_suffix(".csv").name,
                               outputs[w] / Path(p).with_suffix(".csv").name, shallow=False)
                   for w in (1, 2) for p in paths)
    one = dict((name, wall) for name, _, wall in rows)["1 local worker"]
    two = dict((name, wall) for name, _, wall in rows)["2 local workers"]
    per_worker = cavity_pulses / one                      # cavity-pulses/s of one worker
    day = 800 * 10 * 86_400
    needed = int(np.ceil(day / 3600.0 / per_worker))
    lines = ["## Many archives on Dask (`benchmarks/bench_scale.py`)", "",
             f"{len(paths)} archives of {CAVITIES} cavities x {PULSES} pulses (`mixed`), detected into their tables "
             "(physics, threshold, following drifts); kernels cached; one compiled-kernel thread per worker.", "",
             "| run | cluster start-up (workers started, socc loaded, kernels from the cache) | wall time (tasks) | cavity-pulses/s |", "| --- | ---: | ---: | ---: |"]
    for name, up, wall in rows:
        lines.append(f"| {name} | {'' if up is None else f'{up:.1f} s'} | {wall:.1f} s | {cavity_pulses / wall:,.0f} |")
    lines += ["", f"2 workers / 1 worker: **{one / two:.2f}x** (target >= 1.5x on this 2-core machine). Tables identical "
              f"to the serial run's: {'yes' if same else 'NO'}.", "",
              f"One worker detects {per_worker:,.0f} cavity-pulses/s (archive reading included), so one day of the "
              f"whole European XFEL (800 cavities x 10 Hz x 86,400 s = {day:,} cavity-pulses) replayed in one hour "
              f"needs about **{needed} such workers** (cores), e.g. `SLURMCluster(cores=1, processes=1, ...)` "
              f"scaled to {needed} jobs (docs/scale.md)."]
    write_section("bench_scale", "\n".join(lines))


if __name__ == "__main__":
    main()
