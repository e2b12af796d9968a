"""The service soak: socc ioc -> socc serve --mode control on loopback, 32 cavities at 10 Hz.

Run: python benchmarks/bench_service.py [--minutes 10] [--cavities 32]      (minutes + ~1)

Two processes, as on a real machine: the simulated station (``socc ioc``, with --write-config
for the tested limits and --truth for the evaluation) and the service (``socc serve --mode
control``). This process watches the service's PVs (LATENCY, MISSED, STATE) as an operator
display would, samples the service's CPU and memory (psutil), and at the end stops both with
SIGTERM and scores the SOCC result from the truth file: every cavity's mean flattop field over
the last 2 minutes against its true limit, and the hard quenches.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _report import write_section

from socc.service.loopback import free_port, loopback_environment

PREFIX = "BENCH:A1:"


def _stopped(process, name, work, timeout=60.0):
    """Wait for ``process`` to exit; on a hang, dump its threads' stacks (py-spy) and kill it."""
    try:
        return process.wait(timeout)
    except subprocess.TimeoutExpired:
        dump = subprocess.run(["py-spy", "dump", "--pid", str(process.pid)], capture_output=True, text=True)
        process.kill()
        process.wait()
        raise RuntimeError(f"{name} did not exit within {timeout:.0f} s of SIGTERM; its threads:\n{dump.stdout}"
                           f"{dump.stderr}\nits log: {work}") from None


def main(argv=None):
    import psutil
    from p4p.client.thread import Context

    from socc.io.truth_file import read_truth_file

    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--cavities", type=int, default=32)
    parser.add_argument("--seed", type=int, default=8401)
    parser.add_argument("--no-archive", dest="archive", action="store_false",
                        help="run socc serve without --archive (to tell the recorder's share of the latency)")
    parser.add_argument("--no-pin", dest="pin", action="store_false",
                        help="let the IOC and the service share the cores (default: one core each)")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="socc-bench-service-"))
    broadcast = free_port(socket.SOCK_DGRAM)
    ioc_env, serve_env = loopback_environment(free_port(), broadcast), loopback_environment(free_port(), broadcast)
    config, truth = work / "station.toml", work / "truth.h5"
    ioc = subprocess.Popen([sys.executable, "-m", "socc.cli", "ioc", "--prefix", PREFIX, "--cavities",
                            str(args.cavities), "--seed", str(args.seed), "--write-config", str(config),
                            "--truth", str(truth)], env=ioc_env, stdout=(work / "ioc.out").open("wb"),
                           stderr=subprocess.STDOUT)
    while not config.exists():
        time.sleep(0.1)
    serve = subprocess.Popen([sys.executable, "-m", "socc.cli", "serve", "--prefix", PREFIX, "--config", str(config),
                              "--mode", "control", "--audit", str(work / "audit.jsonl")]
                             + (["--archive", str(work / "archive")] if args.archive else []),
                             env=serve_env, stdout=(work / "serve.out").open("wb"), stderr=subprocess.STDOUT)
    # (logs to files: a pipe nobody reads fills after some 64 kB and blocks the writer)
    service = psutil.Process(serve.pid)
    pinned = args.pin and len(os.sched_getaffinity(0)) >= 2
    if pinned:   # the station IOC is another machine on a real site: give each its own core
        psutil.Process(ioc.pid).cpu_affinity([0])
        service.cpu_affinity([1])   # the recorder process it starts inherits it (and runs niced)
    latencies, state = [], {"value": "starting", "missed": 0}
    client_env = loopback_environment(free_port(), broadcast)
    with Context("pva", conf={k: v for k, v in client_env.items() if k.startswith("EPICS_PVA_")}, useenv=False) as ctx:
        def on_latency(value):
            if getattr(value, "raw", None) is not None and state["value"] == "running":
                latencies.append((time.monotonic(), float(value)))

        def on_state(value):
            if getattr(value, "raw", None) is not None:
                state["value"] = str(value)

        def on_missed(value):
            if getattr(value, "raw", None) is not None:
                state["missed"] = int(value)

        subscriptions = [ctx.monitor(PREFIX + "SOCC:LATENCY", on_latency), ctx.monitor(PREFIX + "SOCC:STATE", on_state),
                         ctx.monitor(PREFIX + "SOCC:MISSED", on_missed)]
        started = time.monotonic()
        while state["value"] != "running":
            if serve.poll() is not None:
                raise RuntimeError((work / "serve.out").read_text())
            time.sleep(0.2)
        ready = time.monotonic() - started
        memory_start = service.memory_info().rss
        cpu_start = sum(service.cpu_times()[:2])
        wall_start = time.monotonic()
        missed_start = state["missed"]
        samples = []
        while time.monotonic() - wall_start < args.minutes * 60:
            time.sleep(5)
            samples.append(service.memory_info().rss)
        cpu = (sum(service.cpu_times()[:2]) - cpu_start) / (time.monotonic() - wall_start)
        memory_end = service.memory_info().rss
        missed = state["missed"] - missed_start
        for s in subscriptions:
            s.close()
    stopping = time.monotonic()
    serve.send_signal(signal.SIGTERM)
    shutdown = _stopped(serve, "socc serve", work)
    shutdown_s = time.monotonic() - stopping
    ioc.send_signal(signal.SIGTERM)
    _stopped(ioc, "socc ioc", work)
    pulse_id, _, setpoint, labels, field = read_truth_file(truth, field=True)
    tail = slice(len(pulse_id) - 1200, len(pulse_id))
    ratio = field[tail].mean(axis=0) / labels.quench_limit
    hard = int((labels.label == 3).sum())
    shutil.rmtree(work)   # the archives of 10 minutes are some 8 GB (kept, with the logs, when a step fails)
    when = np.array([t for t, _ in latencies])
    latency = np.array([v for _, v in latencies])
    first = when[0] if len(when) else 0.0
    settled = latency[when >= first + 10.0]  # after the reference fit (one-off, at the end of learning)
    transition = latency[when < first + 10.0]
    if os.environ.get("SOCC_BENCH_DUMP"):
        np.save(os.environ["SOCC_BENCH_DUMP"], np.stack([when - first, latency]))
    lines = ["## Service soak (`benchmarks/bench_service.py`)", "",
             f"`socc ioc` ({args.cavities} cavities, 10 Hz) and `socc serve --mode control{' --archive' if args.archive else ''}` as two processes "
             f"on loopback for {args.minutes:g} minutes ({len(latency):,} decided pulses after the {ready:.1f} s start-up, "
             "kernels cached); this process watched the service's PVs. "
             + ("The IOC and the service were pinned to one core each (on a site the IOC is another machine)."
                if pinned else "The IOC and the service shared the cores."), "",
             "| figure | value | target |", "| --- | ---: | ---: |",
             f"| missed pulses (`MISSED` over the run) | {missed} | 0 |",
             f"| latency p50 (`LATENCY`: last waveform in -> decisions out) | {np.percentile(settled, 50):.2f} ms | |",
             f"| latency p99 | {np.percentile(settled, 99):.2f} ms | < 20 ms |",
             f"| latency max | {settled.max():.2f} ms | |",
             f"| latency max in the 10 s after learning (the reference fit) | {transition.max():.0f} ms | |",
             f"| CPU of the service (cores, user + system) | {cpu:.2f} | one core |",
             f"| memory of the service at start / end | {memory_start / 1e6:.0f} / {memory_end / 1e6:.0f} MB "
             f"(largest {max(samples) / 1e6:.0f}) | flat |",
             f"| every cavity's mean field over the last 2 minutes / its true limit | {ratio.min():.1%} .. {ratio.max():.1%} "
             "| >= 97 % |",
             f"| hard quenches | {hard} | 0 |",
             f"| SIGTERM to exit of `socc serve` (archive closed) | {shutdown_s:.1f} s, exit status {shutdown} | "
             "seconds, 0 |", "",
             "Where the latency went in an earlier run (a trace of the engine thread, 32 cavities, p50 10.8 ms: this VM's speed varies by up to 2x between runs): deciding 7.4 ms (features 3.3, "
             "the laws and the assembly into a batch the rest), posting the ~160 decision PVs 2.5 ms, the wait "
             "for the engine thread 0.8 ms. The two cores of this machine share hardware: the decision slows from "
             "4.5 to 7.3 ms in-process while the other core multiplies matrices. Until the IOC wrote each pulse's "
             "truth (an HDF5 append) just before firing the next, rather than right after publishing it, that "
             "append ran while the service decided and doubled the decision time on some 30 % of pulses "
             "(p99 21.6 ms)."]
    if args.minutes >= 10:
        write_section("bench_service", "\n".join(lines))
    else:   # a check, not the figures
        print("\n".join(lines))


if __name__ == "__main__":
    main()
