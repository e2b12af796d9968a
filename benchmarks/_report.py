"""Write one benchmark's section of docs/benchmarks.md (between its own markers)."""

from __future__ import annotations

import os
import platform
import re
from datetime import date
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
HEADER = """# Benchmarks

Measured by the scripts in `benchmarks/`, each run with one command (given in its section);
peers are measured in the same run on the same machine. Single-threaded BLAS
(`OMP_NUM_THREADS=1`, `OPENBLAS_NUM_THREADS=1`) and compiled kernels (`numba.set_num_threads(1)`)
unless a column says otherwise. The test suite
never asserts a wall-clock time; these figures are the speed record. `bash benchmarks/run_all.sh`
runs them all (about 2 hours). The machine is a shared 2-core VM: the same code measured
between runs varies by up to a factor 1.5 (SLICOT itself gave 2,800-5,900 pulses/s), so compare
the rows of one table, measured in the same run, rather than tables of different runs.
"""


def single_thread() -> None:
    """One thread for BLAS and for socc's compiled kernels (numba's pool keeps all cores, so a
    benchmark can ask for more with :func:`threads`)."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    import numba

    numba.set_num_threads(1)


def threads(count: int):
    """Context manager: ``count`` threads (at most the cores) for the compiled kernels."""
    import contextlib

    import numba

    @contextlib.contextmanager
    def scope():
        before = numba.get_num_threads()
        numba.set_num_threads(min(count, numba.config.NUMBA_NUM_THREADS))
        try:
            yield numba.get_num_threads()
        finally:
            numba.set_num_threads(before)

    return scope()


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def write_section(name: str, body: str) -> None:
    DOC.parent.mkdir(exist_ok=True)
    text = DOC.read_text() if DOC.exists() else HEADER
    section = f"<!-- {name} -->\n{body.strip()}\n\n_{date.today().isoformat()}, {machine()}_\n<!-- /{name} -->"
    pattern = re.compile(rf"<!-- {name} -->.*?<!-- /{name} -->", re.S)
    text = pattern.sub(section, text) if pattern.search(text) else text.rstrip() + "\n\n" + section + "\n"
    DOC.write_text(text)
    print(body)
