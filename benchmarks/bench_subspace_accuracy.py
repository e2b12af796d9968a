"""MOESP against SLICOT on hard systems: eigenvalue agreement by singular-value band.

Run: python benchmarks/bench_subspace_accuracy.py        (about a minute)

500 random MIMO systems (order 2-5 identified, 1-2 inputs and outputs, 3000 samples, noise
1e-3 to 1e-1, ``block_rows = order + 4``), 125 in each band of ``sigma_(n+1) / sigma_n``, with
``sigma_n / sigma_1`` down to 1e-4: the generator of ``tests/sysid/random_systems.py``
(seed 20261217, as in the test). SLICOT is IB01AD + IB01BD (METH = 'M', ALG = 'C') through
``ctrlsys``. The distance is the largest eigenvalue difference relative to the spectral radius.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "sysid"))
from random_systems import RATIO_BANDS, systems_in_bands  # noqa: E402

from socc.sysid import moesp  # noqa: E402


def slicot(u, y, order, block_rows):
    import ctrlsys

    m, l = u.shape[1], y.shape[1]
    _, r, sv, _, _ = ctrlsys.ib01ad("M", "C", "N", "O", "N", "N", block_rows, m, l, np.asfortranarray(u),
                                    np.asfortranarray(y), 0.0, -1.0)
    A = ctrlsys.ib01bd("M", "C", "N", block_rows, order, m, l, u.shape[0], r, 0.0)[0]
    return np.linalg.eigvals(A), sv


def distance(ours, theirs):
    return np.max(np.abs(np.sort_complex(ours) - np.sort_complex(theirs))) / np.max(np.abs(theirs))


def main():
    start = time.perf_counter()
    items = systems_in_bands(np.random.default_rng(20261217), 125, lambda u, y, n, s: slicot(u, y, n, s)[1])
    rows = []
    for band, u, y, order, block_rows, sigma in items:
        theirs, _ = slicot(u, y, order, block_rows)
        default = moesp(u.T[None], y.T[None], order=order, block_rows=block_rows)
        every = moesp(u.T[None], y.T[None], order=order, block_rows=block_rows, tolerance=0.5)
        d_all = distance(every.eigenvalues(False)[0], theirs)
        rows.append((band, bool(default.valid[0]), distance(default.eigenvalues(False)[0], theirs)
                     if default.valid[0] else np.nan, d_all, d_all / every.error_bound[0], sigma[order - 1] / sigma[0],
                     every.error_bound[0]))
    rows = np.array(rows, dtype=float)
    lines = ["## MOESP against SLICOT on hard systems (`benchmarks/bench_subspace_accuracy.py`)", "",
             "500 random MIMO systems (order 2-5, 1-2 inputs and outputs, 3000 samples, noise 1e-3 to 1e-1, "
             "`block_rows = order + 4`), 125 per band of sigma_(n+1)/sigma_n, sigma_n/sigma_1 down to "
             f"{rows[:, 5].min():.1e}; SLICOT IB01AD/IB01BD (METH=M, ALG=C). Distance: the largest eigenvalue "
             "difference relative to the spectral radius. `valid` results are those with `error_bound` <= the "
             "default `tolerance` 1e-6; the flagged ones are also computed (tolerance 0.5) to show how far they are.", "",
             "| sigma_(n+1)/sigma_n | systems | flagged invalid | worst distance, valid | worst distance, all | "
             "largest distance / error bound |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for index, (lo, hi) in enumerate(RATIO_BANDS):
        r = rows[rows[:, 0] == index]
        valid = r[:, 1] == 1
        lines.append(f"| {lo:g}-{hi:g} | {len(r)} | {int((~valid).sum())} | {np.nanmax(r[valid, 2]):.1e} | "
                     f"{r[:, 3].max():.1e} | {r[:, 4].max():.2f} |")
    lines += ["", f"Before this check the subspace iteration stopped at 1e-12 of lambda_1 whatever the gap: eigenvalues "
                  "off SLICOT's by up to 1.6e-1, all returned valid. The median error bound is "
                  f"{np.median(rows[:, 6]):.1e}; on simulated cavity pulses it is 1e-12 to 1e-10 "
                  f"({time.perf_counter() - start:.0f} s for this table)."]
    write_section("bench_subspace_accuracy", "\n".join(lines))


if __name__ == "__main__":
    main()
