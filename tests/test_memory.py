"""socc.keep_freed_memory: glibc's thresholds raised, so a pulse's arrays reuse freed pages."""

import os
import subprocess
import sys

import pytest

SCRIPT = """
import resource, sys
import numpy as np
import socc
made = socc.keep_freed_memory() if sys.argv[1] == "keep" else False
def pulse():
    arrays = [np.ones((32, 1820), complex) for _ in range(6)]  # 5.6 MB, freed at the end
    return sum(float(a[0, 0].real) for a in arrays)
pulse()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    pulse()
print(made, (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 50)
"""


def _faults(mode, **env):
    done = subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, check=True,
                          env={**os.environ, **env})
    made, faults = done.stdout.split()
    return made == "True", float(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a glibc setting")
def test_freed_arrays_are_reused_instead_of_faulted_in_again():
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    made, kept = _faults("keep", **env)
    if not made:
        pytest.skip("not glibc (mallopt unavailable)")
    _, default = _faults("default", MALLOC_TRIM_THRESHOLD_="131072", MALLOC_MMAP_THRESHOLD_="131072")
    assert default > 1000  # each pulse's 5.6 MB faulted in again: ~1,370 pages
    assert kept < 50


def test_glibc_variables_set_by_the_user_are_left_alone():
    made, _ = _faults("keep", MALLOC_TRIM_THRESHOLD_="131072")
    assert made is False
