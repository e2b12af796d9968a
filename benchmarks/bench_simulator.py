"""Simulator speed: a 32-cavity station must run at >= 10x real time (100 pulses <= 1 s).

Run: python benchmarks/bench_simulator.py
Peer: llrflibs (PSI) one-cavity Euler step ``sim_scav_step`` in a Python loop, as a user of
that library would simulate a pulse.
"""

from __future__ import annotations

import subprocess
import sys
import time

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

from socc import keep_freed_memory  # noqa: E402
from socc.cavity import PulseTiming, Station, StationConfig  # noqa: E402


def station_rate(n_cavities, n_pulses=100, sample_rate_hz=1e6):
    rng = np.random.default_rng(11)
    config = StationConfig.tesla(n_cavities, rng, timing=PulseTiming(sample_rate_hz=sample_rate_hz))
    station = Station(config, rng)
    setpoint = 0.9 * config.quench_limit
    station.step(setpoint)  # compile
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(n_pulses):
            station.step(setpoint)
        best = min(best, time.perf_counter() - start)
    return best / n_pulses


def llrflibs_rate():
    try:
        from llrflibs.rf_sim import sim_scav_step
    except ImportError:
        return None
    forward = np.r_[np.full(770, 24.0 + 0j), np.full(650, 12.0 + 0j), np.zeros(400)]
    start = time.perf_counter()
    vc = 0j
    for f in forward:
        _, vc, _, _, _ = sim_scav_step(888.0, 0.0, 0.0, f, 0.0, vc, 1e-6, beta=3000)
    return time.perf_counter() - start


def _glibc_defaults_rate():
    """32 cavities at 1 MHz in a fresh process that leaves glibc's malloc thresholds alone."""
    done = subprocess.run([sys.executable, __file__, "--glibc-defaults"], capture_output=True, text=True, check=True)
    return float(done.stdout.split()[-1])


def main():
    if "--glibc-defaults" in sys.argv:
        print(station_rate(32))
        return
    untuned = _glibc_defaults_rate()
    keep_freed_memory()  # as the socc command does
    rows = []
    for n, rate in ((1, 1e6), (8, 1e6), (32, 1e6), (32, 9.03e6)):
        per_pulse = station_rate(n, n_pulses=100 if rate == 1e6 else 10, sample_rate_hz=rate)
        rows.append((n, rate, per_pulse))
    peer = llrflibs_rate()
    lines = [
        "## Simulator (`benchmarks/bench_simulator.py`)",
        "",
        "Target: a 32-cavity station at >= 10x real time on one core (100 pulses in <= 1 s).",
        "Each pulse: vector-sum PI loop, klystron saturation, LFD (3 modes), quench physics,",
        "noise on three channels, 1820 samples at 1 MHz. Through `Station.step`, in one process that",
        "keeps freed memory as the `socc` command does (`socc.keep_freed_memory`, docs/architecture.md).",
        "",
        "| cavities | sample rate | time per pulse | 100 pulses | x real time (10 Hz) |",
        "| ---: | ---: | ---: | ---: | ---: |",
    ]
    for n, rate, per_pulse in rows:
        lines.append(f"| {n} | {rate / 1e6:g} MHz | {per_pulse * 1e3:.2f} ms | {per_pulse * 100:.2f} s | "
                     f"{0.1 / per_pulse:.0f}x |")
    lines += ["", f"The same 32 cavities at 1 MHz with glibc's malloc left alone (a fresh process): "
                  f"{untuned * 1e3:.2f} ms per pulse, {0.1 / untuned:.0f}x real time (each pulse's arrays "
                  f"are faulted in anew)."]
    if peer is not None:
        lines += ["", f"Peer: llrflibs `sim_scav_step` in a Python loop, one cavity, no feedback: "
                      f"{peer * 1e3:.1f} ms per pulse ({0.1 / peer:.0f}x real time for one cavity, "
                      f"about {0.1 / peer / 32:.1f}x for 32)."]
    write_section("bench_simulator", "\n".join(lines))


if __name__ == "__main__":
    main()
