"""A file-owning object that closes once, usable as a context manager."""

from __future__ import annotations


class FileOwner:
    """Owns ``self._file`` (anything with ``close``); ``close`` is idempotent."""

    _file = None

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
