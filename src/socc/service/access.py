"""Who may write socc's PVs: an EPICS access-security file (ACF: UAG, HAG, ASG, RULE).

The file is parsed and evaluated by ``p4p.asLib.Engine`` (p4p's own ACF engine). socc's
writable PVs (``{P}SOCC:MODE``, ``{P}SOCC:RELEARN``) belong to the access group
``service.access_group`` of the station configuration (``DEFAULT`` by default); a put is
allowed when a RULE of that group grants WRITE (or PUT) to the writer's user and host. Without
a file, every client may write (as an IOC without access security).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["AccessControl"]


class _Channel:
    """What the ACF engine sets permissions on."""

    def __init__(self, name):
        self.name = name
        self.put = False

    def access(self, put=False, rpc=False, uncached=False, audit=False):
        self.put = bool(put)


class AccessControl:
    def __init__(self, path=None, *, group="DEFAULT"):
        self.group = group
        self.path = None if path is None else Path(path)
        self._engine = None
        if self.path is not None:
            from p4p.asLib import ACFError, Engine

            try:
                text = self.path.read_text()
            except FileNotFoundError:
                raise ValueError(f"{self.path}: no such access-security file") from None
            try:
                self._engine = Engine(text)
            except ACFError as error:
                raise ValueError(f"{self.path}: not a valid ACF file ({error})") from None

    def allows(self, user: str, peer: str, pv: str = "") -> bool:
        """May ``user`` at ``peer`` (``host:port`` as p4p reports it) write?"""
        if self._engine is None:
            return True
        host = peer.rsplit(":", 1)[0] if peer else ""
        channel = _Channel(pv)
        self._engine.create(channel, self.group, user, host, 0)
        return channel.put
