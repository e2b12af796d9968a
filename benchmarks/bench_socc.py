"""SOCC targets: one cavity with an unknown limit, a 32-cavity station, find-limit, loop speed.

Run: python benchmarks/bench_socc.py        (about 15 minutes on one core)

Seeds 8001+ (the tests never use them).
"""

from __future__ import annotations

import time

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

from socc import keep_freed_memory  # noqa: E402
from socc.cavity import StationConfig  # noqa: E402
from socc.control import ClosedLoop  # noqa: E402


def one_cavity(offset, seed, policy="socc", pulses=1500):
    rng = np.random.default_rng(seed)
    config = StationConfig.tesla(1, rng, quench_limit=[25.0])
    loop = ClosedLoop(config, rng, policy=policy, limiter=config.quench_limit * (1 + offset))
    result = loop.run(pulses).arrays()
    field = result["field"][:, 0]
    reached = np.flatnonzero(field >= 0.95 * 25.0)
    return {"hard": int((result["label"] == 3).sum()), "mean": field[-500:].mean() / 25.0,
            "reach": int(reached[0]) if reached.size else None, "alarms": int(result["alarm"].sum())}


def station(pulses, seed=8101):
    rng = np.random.default_rng(seed)
    config = StationConfig.tesla(32, rng, limit_range=(22.0, 32.0))
    limiter = config.quench_limit * (1 + rng.uniform(-0.05, 0.05, 32))
    out = {}
    for policy in ("socc", "limiter"):
        loop = ClosedLoop(config, np.random.default_rng(seed + 1), policy=policy, limiter=limiter)
        start = time.perf_counter()
        result = loop.run(pulses).arrays()
        out[policy] = (result, time.perf_counter() - start)
    return config, out


def false_alarms(rate, seed=8301, pulses=20000, limit=30.0):
    """One cavity (limit 30 MV/m) under SOCC while the detector's decisions also carry random
    alarms at ``rate`` per pulse."""
    rng = np.random.default_rng(seed)
    config = StationConfig.tesla(1, rng, quench_limit=[limit])
    loop = ClosedLoop(config, rng, false_alarm_rate=rate, false_alarm_rng=np.random.default_rng(seed + 1))
    result = loop.run(pulses).arrays()
    law = loop.controllers[0]
    setpoint = result["setpoint"][:, 0]
    return {"mean": setpoint[-5000:].mean(), "min": setpoint.min(), "hard": int((result["label"] == 3).sum()),
            "alarms": int(result["alarm"].sum()), "floor": law.floor, "proven": law.proven}


def find_limits(seed=8201, cavities=32):
    rng = np.random.default_rng(seed)
    config = StationConfig.tesla(cavities, rng)
    limiter = config.quench_limit * (1 + rng.uniform(-0.05, 0.05, cavities))
    loop = ClosedLoop(config, np.random.default_rng(seed + 1), policy="find-limit", limiter=limiter)
    result = loop.run(3000).arrays()
    found = np.array([c.estimate for c in loop.controllers])
    return config, found, result, loop


def main():
    keep_freed_memory()  # as `socc run` does (socc/_memory.py)
    lines = ["## SOCC (`benchmarks/bench_socc.py`)", "",
             "**One cavity, limit 25 MV/m, limiter value off by -5 % .. +5 %** (1,500 controlled pulses each):", "",
             "| limiter error | seed | hard quenches | mean field, last 500 pulses | 95 % of the limit reached at pulse | detections |",
             "| ---: | ---: | ---: | ---: | ---: | ---: |"]
    for offset in (-0.05, -0.025, 0.0, 0.025, 0.05):
        for seed in (8001, 8002):
            r = one_cavity(offset, seed)
            lines.append(f"| {offset:+.1%} | {seed} | {r['hard']} | {r['mean']:.1%} | {r['reach']} | {r['alarms']} |")
    walk = one_cavity(0.0, 8001, policy="walk")
    lines += ["", f"The LCLS-II-style walk (0.2 MV/m every 30 s) on the same cavity: 95 % reached at pulse "
                  f"{walk['reach']}, mean field over the last 500 pulses {walk['mean']:.1%}.", ""]
    lines += ["**Random false alarms** (one cavity, limit 30 MV/m, 20,000 controlled pulses = 33 minutes at 10 Hz; "
              "the detector's decisions also alarm at random on the given share of pulses, whatever the gradient). "
              "Before the proven-gradient hold the law walked this cavity down to 7.7 MV/m at 1 % and 1 MV/m at 5 %:", "",
              "| false-alarm rate | alarms | mean set point, last 5,000 pulses | lowest set point | hard quenches |",
              "| ---: | ---: | ---: | ---: | ---: |"]
    for rate in (0.0, 0.001, 0.01, 0.05):
        r = false_alarms(rate)
        lines.append(f"| {rate:.1%} | {r['alarms']} | {r['mean']:.2f} MV/m ({r['mean'] / 30:.1%}) | "
                     f"{r['min']:.2f} MV/m | {r['hard']} |")
    lines += ["", f"The law's floor is {r['floor']:.1f} MV/m (half the limiter value); alarms at or below the proven "
                  "gradient (the start, or the last that ran 100 pulses clean) hold the set point, state `suspect`.", ""]
    pulses = 10000
    config, runs = station(pulses)
    socc, seconds = runs["socc"]
    limiter, _ = runs["limiter"]
    tail = slice(pulses - 2000, pulses)
    ratio = socc["field"][tail].mean(axis=0) / config.quench_limit
    gain = socc["field"][tail].mean() - limiter["field"][tail].mean()
    lines += [f"**32-cavity station, limits {config.quench_limit.min():.1f}-{config.quench_limit.max():.1f} MV/m, "
              f"limiter values off by up to 5 %, {pulses:,} pulses:** hard quenches {int((socc['label'] == 3).sum())}; "
              f"every cavity's mean field over the last 2,000 pulses at {ratio.min():.1%} to {ratio.max():.1%} of its "
              f"own limit; mean gradient {socc['field'][tail].mean():.2f} MV/m against {limiter['field'][tail].mean():.2f} "
              f"MV/m for the fixed limiter at 90 % of the tested value: **{gain:+.2f} MV/m ({gain / limiter['field'][tail].mean():+.1%})**. "
              f"Detections: {int(socc['alarm'].sum())}. The loop (simulator + detector + 32 controllers) ran at "
              f"{pulses / seconds:.1f} pulses/s = **{pulses / seconds / 10:.1f}x real time** on one core.", ""]
    config, found, result, loop = find_limits()
    error = found[:, 0] / config.quench_limit - 1
    lines += [f"**find-limit, 32 cavities:** largest error {np.max(np.abs(error)):.2%} (mean {np.mean(error):+.2%}), "
              f"median stated uncertainty {np.median(found[:, 1] / config.quench_limit):.2%}; "
              f"{sum(c.done for c in loop.controllers)} of 32 converged in {result['setpoint'].shape[0]} pulses; "
              f"hard quenches {int((result['label'] == 3).sum())}."]
    write_section("bench_socc", "\n".join(lines))


if __name__ == "__main__":
    main()
