"""How compiled batch kernels share their pulses among numba's threads.

A kernel over a batch takes ``n_runs = runs(batch)`` (computed here, in Python: a compiled
call of ``numba.get_num_threads`` would keep the kernel out of numba's disk cache) and splits
the batch into that many contiguous runs, one per thread, each allocating its scratch arrays
once. The thread count is numba's: all cores unless ``NUMBA_NUM_THREADS`` or
``numba.set_num_threads`` say otherwise (the benchmarks' single-core figures set 1). Pulses are
independent, so results do not depend on the number of threads (tested).

Each parallel kernel therefore carries the same few lines (``if n_runs == 1`` call the run
function directly, else ``prange`` over the runs), written out per kernel on purpose: one generic
driver taking the run function as an argument, or built per function, is not reloaded from
numba's disk cache: it is compiled again in every new process.
"""

from __future__ import annotations

from numba import get_num_threads, njit


def runs(batch: int) -> int:
    """Number of runs for a batch: one per thread, never more than the items (at least 1)."""
    return max(1, min(int(batch), get_num_threads()))


@njit(cache=True, nogil=True)
def run_bounds(run, n_runs, batch):
    """``[lo, hi)`` of run ``run`` of ``n_runs`` over ``batch`` items."""
    return run * batch // n_runs, (run + 1) * batch // n_runs
