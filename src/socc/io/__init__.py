"""Input and output: pulse archives (HDF5) and detection tables."""

from .archive import ArchiveInfo, ArchiveWriter, Truth, archive_info, iter_archive, open_archive, read_archive
from .record import record

__all__ = ["ArchiveWriter", "ArchiveInfo", "Truth", "open_archive", "read_archive", "iter_archive", "archive_info", "record"]
