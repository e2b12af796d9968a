"""Record a stream of pulses into an archive."""

from __future__ import annotations

from .archive import ArchiveWriter

__all__ = ["record"]


def record(chunks, path, *, config=None, overwrite=False, progress=None, **writer_options):
    """Write an iterator of ``(PulseBatch, Truth or None)`` chunks to ``path``.

    The file is created from the first chunk (cavities, samples, sample rate), each chunk is
    flushed as it arrives, and the writer is closed even if the stream is interrupted
    (Ctrl-C), so the archive holds every pulse recorded until then. Returns the number of
    pulses written.
    """
    writer = None
    try:
        for batch, truth in chunks:
            if writer is None:
                limit = truth.quench_limit if truth is not None else None
                writer = ArchiveWriter(
                    path, batch.cavities, batch.n_samples, sample_rate_hz=batch.sample_rate_hz,
                    f0_hz=batch.f0_hz, station=batch.station, truth=truth is not None, quench_limit=limit,
                    overwrite=overwrite, **writer_options,
                )
            writer.append(batch, truth)
            if progress is not None:
                progress(batch.n_pulses)
    finally:
        if writer is not None:
            writer.close()
    return 0 if writer is None else writer.n_pulses
