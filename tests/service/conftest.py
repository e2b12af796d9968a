"""Isolated PV Access servers on loopback (random ports): a simulated station and socc serve."""

import threading
import time

import numpy as np
import pytest

pytest.importorskip("p4p", reason="p4p (PV Access) is needed for the service tests")


class Running:
    """A service or IOC object running ``run()`` in a thread, stopped on exit."""

    def __init__(self, target):
        self.target = target
        self.thread = threading.Thread(target=target.run, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self.target

    def __exit__(self, *exc):
        self.target.stop()
        self.thread.join(30)
        assert not self.thread.is_alive(), "did not stop within 30 s"


def wait_for(predicate, timeout=60.0, step=0.05, what="the condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"{what} did not happen within {timeout} s")


@pytest.fixture
def running():
    return Running


@pytest.fixture
def until():
    return wait_for


def service_config(ioc, **changes):
    from socc.service.config import ServiceConfig

    tested = getattr(ioc, "tested", None)
    limits = {} if tested is None else dict(zip(ioc.names, np.round(tested, 3)))
    options = dict(cavities=ioc.names, limits=limits, detector={"reference_pulses": 10}, stale_s=0.5)
    options.update(changes)
    return ServiceConfig(**options)
