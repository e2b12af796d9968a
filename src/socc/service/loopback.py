"""PV Access on one machine: the environment that keeps two processes (a station IOC and
``socc serve``) on 127.0.0.1 with ports of their own, as the tests and the service benchmark run
them (and as a bench setup without a network would)."""

from __future__ import annotations

import os
import socket


def free_port(kind=socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that is free now (TCP by default, ``socket.SOCK_DGRAM`` for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_environment(server_port: int, broadcast_port: int) -> dict:
    """This process's environment without its EPICS_* variables, plus PV Access on 127.0.0.1 only:
    a server on ``server_port``, searches and beacons on the shared UDP ``broadcast_port``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("EPICS_")}
    env.update({"EPICS_PVA_ADDR_LIST": "127.0.0.1", "EPICS_PVA_AUTO_ADDR_LIST": "NO",
                "EPICS_PVA_BROADCAST_PORT": str(broadcast_port), "EPICS_PVAS_BROADCAST_PORT": str(broadcast_port),
                "EPICS_PVAS_INTF_ADDR_LIST": "127.0.0.1", "EPICS_PVAS_SERVER_PORT": str(server_port),
                "EPICS_PVAS_BEACON_ADDR_LIST": "127.0.0.1", "EPICS_PVAS_AUTO_BEACON_ADDR_LIST": "NO"})
    return env
