"""The audit log of ``socc serve``: every mode change and set-point write, who, when and why.

One JSON object per line (``time`` ISO 8601 UTC, ``who``, ``what`` and the details), appended
to a file that rotates at ``max_mb`` (``backups`` old files kept), so weeks of writes at 10 Hz
stay bounded on disk; ``path=None`` sends the lines to the ``socc.audit`` logger instead (e.g.
the systemd journal through stderr).
"""

from __future__ import annotations

import json
import logging
import logging.handlers
from datetime import datetime, timezone

__all__ = ["AuditLog"]


class AuditLog:
    def __init__(self, path=None, *, max_mb=100.0, backups=5):
        self.logger = logging.getLogger(f"socc.audit.{id(self)}" if path is not None else "socc.audit")
        self.logger.propagate = path is None
        self._handler = None
        if path is not None:
            self._handler = logging.handlers.RotatingFileHandler(path, maxBytes=int(max_mb * 1e6), backupCount=backups)
            self._handler.setFormatter(logging.Formatter("%(message)s"))
            self.logger.addHandler(self._handler)
        self.logger.setLevel(logging.INFO)

    def record(self, who: str, what: str, **details) -> dict:
        entry = {"time": datetime.now(timezone.utc).isoformat(timespec="milliseconds"), "who": who, "what": what,
                 **details}
        self.logger.info(json.dumps(entry, default=float))
        return entry

    def close(self) -> None:
        if self._handler is not None:
            self._handler.close()
            self.logger.removeHandler(self._handler)
