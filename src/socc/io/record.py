"""Record a stream of pulses into an archive."""

from __future__ import annotations

from .._signals import check as check_interrupt
from .archive import ArchiveWriter
from .outputs import partial_output

__all__ = ["record"]


def record(chunks, path, *, overwrite=False, progress=None, events=None, **writer_options):
    """Write an iterator of ``(PulseBatch, Truth or None)`` chunks to ``path``.

    The file is created from the first chunk (cavities, samples, sample rate) as
    ``<path>.partial`` (:mod:`socc.io.outputs`) and renamed to ``path`` when the stream ends;
    each chunk is flushed as it arrives, and the writer is closed even if the stream is
    interrupted (Ctrl-C), leaving ``<path>.partial`` with every pulse recorded until then (its
    ``state`` says ``interrupted``). ``events``, a function called when the stream ends, gives
    the operator events ``(pulse_id, cavity name, kind)`` to record in ``/events``. Returns
    the number of pulses written.
    """
    with partial_output(path, overwrite=overwrite, what="archive") as temporary:
        return _record(chunks, temporary, progress, writer_options, events)


def _record(chunks, path, progress, writer_options, events=None):
    writer = None
    complete = False
    try:
        for batch, truth in chunks:
            if writer is None:
                limit = truth.quench_limit if truth is not None else None
                options = dict(writer_options)
                options.setdefault("beam", batch.beam_current is not None)
                writer = ArchiveWriter(
                    path, batch.cavities, batch.n_samples, sample_rate_hz=batch.sample_rate_hz,
                    f0_hz=batch.f0_hz, station=batch.station, truth=truth is not None, quench_limit=limit,
                    overwrite=True, **options,
                )
            writer.append(batch, truth)
            if progress is not None:
                progress(batch.n_pulses)
            check_interrupt()
        if writer is not None and events is not None:
            writer.add_events(events())
        complete = True
    finally:
        if writer is not None:
            writer.close(complete=complete)
    return 0 if writer is None else writer.n_pulses
