#!/usr/bin/env bash
# Run every benchmark in turn (about 40 minutes on one core); each writes its section of
# docs/benchmarks.md. Run on a quiet machine: the figures are wall-clock times.
set -euo pipefail
cd "$(dirname "$0")"
for bench in bench_simulator.py bench_sysid.py bench_subspace_accuracy.py bench_detection.py bench_socc.py validation_flash.py; do
    echo "== $bench"
    python "$bench"
done
