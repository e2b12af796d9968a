"""Keep freed memory in the process instead of returning it to the system at once (glibc).

Each pulse allocates and frees a few MB of arrays (the simulator's waveforms, a batch's
features). glibc serves blocks above 128 kB by ``mmap`` and gives the top of the heap back
once more than 128 kB is free there, so those arrays come back as fresh pages on every pulse,
each one page-faulted on its first write: about half of the simulator's time per pulse
(7.1 -> 3.9 ms for 32 cavities, 1,163 page faults per pulse -> 0; ``benchmarks/bench_simulator.py``).
:func:`keep_freed_memory` raises both thresholds (``mallopt``), so memory freed by one pulse
is reused by the next; the process keeps its high-water mark (at most ``trim`` bytes above
what it uses) instead of shrinking between pulses.

The ``socc`` command calls it; a program using socc's Python API can call
``socc.keep_freed_memory()`` too, or set
glibc's own ``MALLOC_MMAP_THRESHOLD_``/``MALLOC_TRIM_THRESHOLD_``, which are then left alone.
Elsewhere (macOS, Windows, musl) it does nothing.
"""

from __future__ import annotations

import os
import sys

__all__ = ["keep_freed_memory"]

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h


def keep_freed_memory(mmap: int = 32 << 20, trim: int = 128 << 20) -> bool:
    """Serve blocks below ``mmap`` bytes from the heap and keep up to ``trim`` free bytes at
    its top. Returns True if the setting was made (Linux with glibc, neither variable set)."""
    if not sys.platform.startswith("linux"):
        return False
    if "MALLOC_MMAP_THRESHOLD_" in os.environ or "MALLOC_TRIM_THRESHOLD_" in os.environ:
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    return bool(mallopt(_M_MMAP_THRESHOLD, int(mmap))) and bool(mallopt(_M_TRIM_THRESHOLD, int(trim)))
