"""Ctrl-C and SIGTERM end a command at a safe point, the same way.

Python's own Ctrl-C raises KeyboardInterrupt between any two bytecodes, including inside a
compiled kernel's dispatch, where it surfaces as a SystemError and can leave a file half
written. While :func:`deferred` is active, SIGINT and SIGTERM only record that a stop was asked
for; the loops over pulses (archive reading, recording, the closed loop) call :func:`check`
between chunks, which raises KeyboardInterrupt there. A second signal stops at once.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

__all__ = ["deferred", "check", "requested"]

_requested: list[str] = []


def requested() -> str | None:
    """Name of the signal that asked for a stop, or None."""
    return _requested[0] if _requested else None


def check() -> None:
    """Raise KeyboardInterrupt if a stop was asked for (a no-op otherwise, and outside the CLI)."""
    if _requested:
        raise KeyboardInterrupt(f"{_requested[0]} received")


def _handler(signum, frame):
    if _requested:
        raise KeyboardInterrupt(f"{signal.Signals(signum).name} received twice")
    _requested.append(signal.Signals(signum).name)


@contextmanager
def deferred():
    """Within the block, SIGINT and SIGTERM are recorded and raised by :func:`check`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    _requested.clear()
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _requested.clear()
