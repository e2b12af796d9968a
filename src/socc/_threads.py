"""How compiled batch kernels share their pulses among threads.

A kernel over a batch takes ``n_runs = runs(batch)`` and splits the batch into that many
contiguous runs. Each run is one call of a compiled *run function* ``run(lo, hi, *args)``
(``nogil=True``, allocating its scratch arrays once) writing its pulses' rows of preallocated
outputs; :func:`for_runs` makes the calls, the first in the calling thread and the others on a
shared pool of Python threads, which run truly in parallel because the compiled code releases
the GIL. The thread count is numba's: all cores unless ``NUMBA_NUM_THREADS`` or
``numba.set_num_threads`` say otherwise (the benchmarks' single-core figures set 1). Pulses are
independent, so results do not depend on the number of threads (tested).

Why not numba's ``parallel=True`` and ``prange``: each such kernel costs about 5 s more to
compile (the parfor passes), ten of them a minute of a new user's first run, for no speed a
batch of independent pulses needs (``benchmarks/bench_startup.py``). The one kernel that keeps
``prange`` is MOESP's observability kernel, which takes LAPACK's function pointers.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

from numba import config, get_num_threads, njit

_POOL = None
_POOL_LOCK = threading.Lock()


def _pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max(1, config.NUMBA_NUM_THREADS - 1), thread_name_prefix="socc-kernel")
        return _POOL


def for_runs(run, batch: int, n_runs: int, *args) -> None:
    """Call the compiled ``run(lo, hi, *args)`` on ``n_runs`` contiguous runs of ``range(batch)``,
    in parallel; returns when all are done (an exception in one is raised here)."""
    if n_runs <= 1 or batch <= 1:
        run(0, batch, *args)
        return
    bounds = [(r * batch // n_runs, (r + 1) * batch // n_runs) for r in range(n_runs)]
    futures = [_pool().submit(run, lo, hi, *args) for lo, hi in bounds[1:]]
    try:
        run(*bounds[0], *args)
    finally:
        for future in futures:
            future.result()


def runs(batch: int) -> int:
    """Number of runs for a batch: one per thread, never more than the items (at least 1)."""
    return max(1, min(int(batch), get_num_threads()))


@njit(cache=True, nogil=True)
def run_bounds(run, n_runs, batch):
    """``[lo, hi)`` of run ``run`` of ``n_runs`` over ``batch`` items."""
    return run * batch // n_runs, (run + 1) * batch // n_runs


def read_ahead(items, depth: int = 2):
    """Iterate over ``items`` produced on a second thread, up to ``depth`` items ahead.

    For a producer whose work is compiled code that releases the GIL (the simulator's station
    kernel), so that it runs while the consumer writes the previous items (HDF5). An exception
    of the producer is raised here, in the consumer, at the item where it happened. Closing the
    generator (the consumer stopped: Ctrl-C, an error, ``break``) stops the producer after the
    item it is making. With one core (``NUMBA_NUM_THREADS=1``) it is plain iteration.
    """
    if config.NUMBA_NUM_THREADS <= 1 or depth < 1:
        yield from items
        return
    import queue

    buffer = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def produce():
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        buffer.put((item, None), timeout=0.05)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            outcome = (done, None)
        except BaseException as error:  # raised in the consumer
            outcome = (done, error)
        finally:
            close = getattr(items, "close", None)
            if close is not None:  # a generator's own clean-up, on this thread
                close()
        while not stop.is_set():
            try:
                buffer.put(outcome, timeout=0.05)
                return
            except queue.Full:
                continue

    producer = threading.Thread(target=produce, name="socc-read-ahead", daemon=True)
    producer.start()
    try:
        while True:
            item, error = buffer.get()
            if item is done:
                if error is not None:
                    raise error
                return
            yield item
    finally:
        stop.set()
        producer.join()
