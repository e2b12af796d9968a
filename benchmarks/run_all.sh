#!/usr/bin/env bash
# Run every benchmark in turn (about 2 hours on a 2-core machine); each writes its section of
# docs/benchmarks.md. Run on a quiet machine: the figures are wall-clock times.
# bench_service needs p4p and loopback networking; bench_startup clones this repository.
set -euo pipefail
cd "$(dirname "$0")"
for bench in bench_simulator.py bench_sysid.py bench_subspace_accuracy.py bench_precision.py bench_trace_gain.py bench_late_gain.py bench_detection.py \
             bench_socc.py bench_vector_sum.py validation_flash.py bench_beam.py bench_scale.py bench_startup.py bench_service.py; do
    echo "== $bench"
    python "$bench"
done
