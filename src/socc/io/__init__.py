"""Input and output: pulse archives (HDF5) and detection tables."""

from .archive import ArchiveInfo, ArchiveWriter, Truth, archive_info, iter_archive, open_archive, read_archive
from .detections import COLUMNS, DetectionWriter, read_detections
from .outputs import OutputError, check_output, partial_output, partial_path
from .record import record

__all__ = ["ArchiveWriter", "ArchiveInfo", "Truth", "open_archive", "read_archive", "iter_archive", "archive_info", "record",
           "DetectionWriter", "read_detections", "COLUMNS", "OutputError", "check_output", "partial_output",
           "partial_path"]
