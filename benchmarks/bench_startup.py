"""A new user's first run: whole commands from a fresh clone with an empty compile cache.

Run: python benchmarks/bench_startup.py [--suite]      (about 6 minutes; --suite adds the test
suite on the clean clone, about 5 more)

The working tree is cloned (``git clone``) into a temporary folder and run from there with this
interpreter (``PYTHONPATH`` = the clone's ``src``), with ``NUMBA_CACHE_DIR`` pointing at an empty
folder, so that every kernel is compiled as on a fresh install. Each figure is one whole process
(``python -m socc ...``), from exec to exit, as a user meets it:

- ``socc --help`` and ``socc detect --help``;
- the first ``socc simulate`` (4 cavities x 80 pulses) and the first ``socc detect`` on it, each
  with the compile cache as the commands before left it, then both again warm;
- ``socc simulate --cavities 32 --pulses 300`` warm, as real-time factor (30 s of pulses at 10 Hz);
- ``socc demo`` on its own empty cache (every compilation included) and what it writes;
- the compile time per kernel (numba's event API, ``numba:compile``), from the first detect.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _report import write_section

ROOT = Path(__file__).resolve().parents[1]

KERNEL_TIMES = r"""
import json, sys, time
from numba.core import event
times, starts = {}, {}
class Timer(event.Listener):
    def on_start(self, ev):
        starts.setdefault(id(ev.data["dispatcher"]), []).append(time.perf_counter())
    def on_end(self, ev):
        d = ev.data["dispatcher"]
        name = d.py_func.__module__.replace("socc.", "") + "." + d.py_func.__qualname__
        times[name] = times.get(name, 0.0) + time.perf_counter() - starts[id(d)].pop()
event.register("numba:compile", Timer())
from socc.cli import main
code = 0
try:
    code = main(sys.argv[2:])
except SystemExit as stop:
    code = stop.code
json.dump(times, open(sys.argv[1], "w"))
sys.exit(code or 0)
"""


def _run(command, clone, cache, cwd, script=None):
    env = dict(os.environ, PYTHONPATH=str(clone / "src"), NUMBA_CACHE_DIR=str(cache), PYTHONDONTWRITEBYTECODE="1")
    argv = [sys.executable, "-c", script, *command] if script else [sys.executable, "-m", "socc.cli", *command]
    started = time.perf_counter()
    done = subprocess.run(argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return wall, done


def _size(folder):
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--suite", action="store_true", help="also the test suite on the clean clone")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="socc-bench-startup-") as tmp:
        tmp = Path(tmp)
        clone = tmp / "socc"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        cache, demo_cache, work = tmp / "cache", tmp / "demo-cache", tmp / "work"
        for folder in (cache, demo_cache, work):
            folder.mkdir()
        rows = []
        help_wall, _ = _run(["--help"], clone, cache, work)
        rows.append(("`socc --help`", help_wall, "<= 0.5 s"))
        detect_help, _ = _run(["detect", "--help"], clone, cache, work)
        rows.append(("`socc detect --help`", detect_help, "<= 0.5 s"))
        small = ["simulate", "--cavities", "4", "--pulses", "80", "--seed", "3", "-o", "small.h5", "--overwrite"]
        first_sim, _ = _run(small, clone, cache, work)
        rows.append(("first `socc simulate --cavities 4 --pulses 80` (empty cache)", first_sim, "<= 6 s"))
        times_file = tmp / "kernels.json"
        first_detect, _ = _run([str(times_file), "detect", "small.h5", "-o", "small.csv", "--overwrite"], clone, cache,
                               work, script=KERNEL_TIMES)
        rows.append(("first `socc detect small.h5` (kernels of simulate cached)", first_detect, "<= 10 s"))
        warm_sim, _ = _run(small, clone, cache, work)
        rows.append(("`socc simulate --cavities 4 --pulses 80`, warm", warm_sim, ""))
        warm_detect, _ = _run(["detect", "small.h5", "-o", "small.csv", "--overwrite"], clone, cache, work)
        rows.append(("`socc detect small.h5`, warm", warm_detect, ""))
        big = ["simulate", "--cavities", "32", "--pulses", "300", "--seed", "4", "-o", "big.h5", "--overwrite"]
        _run(big, clone, cache, work)
        big_wall, _ = _run(big, clone, cache, work)
        rows.append((f"`socc simulate --cavities 32 --pulses 300`, warm: {30.0 / big_wall:.1f}x real time", big_wall,
                     ">= 10x (<= 3 s)"))
        demo_dir = work / "demo"
        demo_wall, demo = _run(["demo", "--output", str(demo_dir)], clone, demo_cache, work)
        rows.append(("`socc demo` (its own empty cache: every compilation)", demo_wall, "<= 60 s"))
        demo_size = _size(demo_dir)
        suite = None
        if args.suite:
            started = time.perf_counter()
            done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"], cwd=clone,
                                  env=dict(os.environ, PYTHONPATH=str(clone / "src"),
                                           NUMBA_CACHE_DIR=str(tmp / "suite-cache")),
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            suite = (time.perf_counter() - started, done.returncode, done.stdout.strip().splitlines()[-1])
        kernels = json.loads(times_file.read_text())

    lines = ["## First run (`benchmarks/bench_startup.py`)", "",
             "Whole commands (`python -m socc.cli ...`, exec to exit) from a fresh `git clone` with an empty numba "
             "cache (`NUMBA_CACHE_DIR`), in the order a new user meets them; the cache is shared by the rows in "
             "order, except the demo's, which starts empty.", "",
             "| command | wall time | target |", "| --- | ---: | --- |"]
    lines += [f"| {name} | {wall:.2f} s | {target} |" for name, wall, target in rows]
    lines += ["", f"`socc demo` wrote {demo_size / 1e6:.0f} MB in its folder (target <= 100 MB). Its last lines:", "",
              "```", *demo.stdout.strip().splitlines()[-3:], "```", ""]
    if suite is not None:
        lines += [f"Test suite on the clean clone (empty cache): {suite[0]:.0f} s, exit {suite[1]} "
                  f"(`{suite[2]}`; target <= 180 s).", ""]
    total = sum(kernels.values())
    lines += [f"Compile time of the first `socc detect` by kernel (numba's `numba:compile` events, nested "
              f"compilations counted in their callers too; {total:.1f} s summed):", "",
              "| kernel | compile time |", "| --- | ---: |"]
    top = sorted(kernels.items(), key=lambda kv: -kv[1])[:12]
    lines += [f"| `{name}` | {seconds:.1f} s |" for name, seconds in top]
    lines += ["", "Where the first run's time goes: numba compiles each kernel function it meets (type inference and "
              "LLVM), 0.3-1 s per function for socc's ~35 detection functions whatever their size; numba's "
              "`parallel=True` added ~5 s per kernel and is gone (thread runs, `socc/_threads.py`), scikit-learn "
              "and scipy.linalg are no longer imported by every command. numba compiles one function at a time "
              "per process: `socc detect`, `evaluate`, `run` and `demo` compile the largest kernel "
              "(`_features_run`, met last) in a second process while the first compiles the scan and the energy "
              "fit (`socc/_background_compile.py`; 12.3 s -> 7.3 s for the first detect, 45.7 s -> 40.7 s for "
              "the demo); this table is the first process's. An ahead-of-time compiled extension would "
              "remove the compile altogether (proposed, not built)."]
    body = "\n".join(lines)
    print(body)
    write_section("bench_startup", body)


if __name__ == "__main__":
    main()
