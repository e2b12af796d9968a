"""One line on stderr the first time a command compiles socc's kernels.

numba compiles a kernel on its first call and keeps it in its disk cache (``__pycache__`` beside
the source, or ``NUMBA_CACHE_DIR``); later processes load it in milliseconds. Loading from the
cache raises no ``numba:compile`` event, so the notice appears only when compiling really happens:
on a fresh install, after an upgrade, or with a new cache folder.
"""

from __future__ import annotations

import sys

NOTICE = ("socc: compiling its kernels for this machine, once (about a minute on 2 cores for the whole "
          "toolkit; later runs load them from numba's cache)")


def install(stream=None) -> None:
    """Register the notice (idempotent). Imports numba: call it only for commands that compute."""
    from numba.core import event

    if getattr(install, "_done", False):
        return
    install._done = True

    class _Notice(event.Listener):
        said = False

        def on_start(self, ev):
            if not self.said and ev.data["dispatcher"].py_func.__module__.startswith("socc."):
                self.said = True
                print(NOTICE, file=stream or sys.stderr, flush=True)

        def on_end(self, ev):
            pass

    event.register("numba:compile", _Notice())
