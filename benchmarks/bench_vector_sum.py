"""SOCC on a vector-sum station (issue 18): 32 cavities, one klystron, a fixed distribution.

Limits 22-32 MV/m, limiter values off by up to 5 %, 10,000 controlled pulses, the same station
(seed) for every policy: the fixed limiter (the vector-sum set point at 90 % of the weakest
cavity's limiter value), SOCC on the station set point, and SOCC with the loaded-Q loop on.

Run: python benchmarks/bench_vector_sum.py [pulses]     (about 15 minutes on one core)

Seeds 8801+ (the tests never use them).
"""

from __future__ import annotations

import sys
import time

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

from socc.cavity import StationConfig  # noqa: E402
from socc.control import ClosedLoop  # noqa: E402


def run(policy, pulses, seed=8801, coupler_loop="off"):
    rng = np.random.default_rng(seed)
    config = StationConfig.tesla(32, rng, limit_range=(22.0, 32.0), station_type="vector-sum")
    limiter = config.quench_limit * (1 + rng.uniform(-0.05, 0.05, 32))
    loop = ClosedLoop(config, np.random.default_rng(seed + 1), policy=policy, limiter=limiter,
                      coupler_loop=coupler_loop)
    start = time.perf_counter()
    result = loop.run(pulses).arrays()
    return config, loop, result, time.perf_counter() - start


def main(pulses=10_000):
    tail = slice(-2000, None)
    rows, totals = [], {}
    for name, policy, couplers in (("fixed limiter (90 % of the weakest)", "limiter", "off"),
                                   ("SOCC on the vector-sum set point", "socc", "off"),
                                   ("SOCC + loaded-Q loop (on)", "socc", "on")):
        config, loop, result, seconds = run(policy, pulses, coupler_loop=couplers)
        field = result["field"][tail].mean(axis=0)
        ratio = field / config.quench_limit
        total = field.sum() * config.cavity.active_length
        totals[name] = total
        law, q_loop = loop.station_law, loop.coupler_loop
        limiting = int(np.argmax(ratio))
        moves = f"{q_loop.moves} ({len(q_loop.audit)} audited; sensitivity {q_loop.sensitivity:+.3f})" \
            if couplers != "off" else "-"
        rows.append(f"| {name} | {int((result['label'] == 3).sum())} | {int(result['alarm'].sum())} | "
                    f"{config.names[limiting]} {ratio[limiting]:.1%} | {np.min(ratio):.1%} | {np.mean(ratio):.1%} | "
                    f"{np.mean(result['station_setpoint'][tail]):.2f} | {total:.1f} | "
                    f"{total / totals[next(iter(totals))] - 1:+.1%} | {moves} | {pulses / seconds:.0f} |")
        if law is not None:
            print(name, "limiting by the law:", law.names[law.limiting], "state", law.state)
    lines = [f"32-cavity vector-sum station (limits 22-32 MV/m, limiter values off by up to 5 %, fixed distribution "
             f"set to the tested limits within 5 %), {pulses:,} controlled pulses after 50 reference pulses; "
             "figures over the last 2,000 pulses. `python benchmarks/bench_vector_sum.py`", "",
             "| policy | hard quenches | detections | limiting cavity, of its own limit | lowest cavity | mean of limits "
             "| vector-sum set point (MV/m) | station voltage (MV) | against the limiter | coupler moves | pulses/s |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |", *rows, "",
             "Station voltage: the sum of the cavities' mean flattop fields times the active length (1.038 m). The "
             "loaded-Q loop learns from its first moves how far Qext moves the flattop field on this pulse (fill "
             "750 us against a field time constant 2 QL / w0 of about 1.1 ms: a higher Qext also fills more slowly, so the "
             "flattop mean hardly moves, its tilt does) and stands still below a sensitivity of 0.1 (docs/model.md)."]
    write_section("bench_vector_sum", "\n".join(lines))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000)
