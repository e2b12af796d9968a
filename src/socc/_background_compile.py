"""Compile the detector's largest kernel in a second process while this one compiles the others.

numba compiles one function at a time per process. On a first run (empty compile cache) a
command that detects meets the pulse scan and the energy fit first and the fused feature kernel
(``socc.detect._fast._features_run``, the largest, ~4 s) last; a child process compiling that one
kernel meanwhile writes it to numba's cache, from which this process then loads it. The child
calls :func:`socc.detect._fast.fused_features` with the argument types the detector passes
(tested: it adds no specialisation to a detector's), so what it compiles is what is loaded.

Best effort: nothing happens on one core, when the kernel is cached already, or with
``SOCC_BACKGROUND_COMPILE=0``; a child that fails costs nothing but its compile (numba writes
cache files whole, so two processes compiling the same kernel cannot corrupt the cache).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

__all__ = ["start", "compile_features"]


def _cached(dispatcher) -> bool:
    try:
        return Path(dispatcher._cache._cache_file._index_path).exists()
    except AttributeError:   # another numba's internals: do as if cached (no child)
        return True


def start():
    """Start the child if it can help (a process handle, or None)."""
    if os.environ.get("SOCC_BACKGROUND_COMPILE", "1") == "0" or len(os.sched_getaffinity(0)) < 2:
        return None
    from .detect import _fast

    if _cached(_fast._features_run):
        return None
    try:
        return subprocess.Popen([sys.executable, "-c", "from socc._background_compile import compile_features; "
                                 "compile_features()"], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except OSError:
        return None


def compile_features() -> None:
    """Call the fused feature kernel once on a small first-order pulse (compiling it)."""
    from .detect._fast import fused_features

    n, ts = 256, 1e-6
    forward = np.zeros((2, n), np.complex128)
    forward[:, 20:200] = 1.0
    probe = np.zeros((2, n), np.complex128)
    for k in range(n - 1):
        probe[:, k + 1] = probe[:, k] * (1 - 900.0 * ts) + 1800.0 * ts * forward[:, k]
    fused_features(probe, forward, np.full(2, 1800.0 + 0j), np.full(2, 20, np.int64), np.full(2, 200, np.int64),
                   np.ones(2, bool), ts, 32, 1.3e9, 150, 300, 4, 1, np.zeros((1, 1)), np.zeros(1, np.complex128),
                   False)
