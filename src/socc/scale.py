"""Many archives at once: ``socc detect`` / ``socc evaluate`` over a folder of archives, serially
or on Dask (a local cluster of processes, or a running scheduler). docs/scale.md.

One task per archive, each the single-archive code (:func:`socc.pipelines.detect_archive`,
:func:`socc.pipelines.evaluate_archive`), so a table written here is the table a single run
writes, row for row. The client checks every output before any task starts (names taken from the
archives' stems, which must differ; existing outputs need ``overwrite``); a task whose archive
cannot be read returns its reason instead of raising (the other archives go on, and the result
names it); a worker that dies mid-task is the scheduler's business: it runs the task again
elsewhere (the task's ``.partial`` file is written anew). Each task runs its compiled kernels on
one thread (``numba.set_num_threads(1)``): the parallelism is the workers'.

Dask (``dask[distributed]``) is an optional extra: ``pip install "socc[dask]"``.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["ManyResult", "detect_many", "evaluate_many", "outputs_for", "DaskMissingError"]


class DaskMissingError(ImportError):
    """``--workers`` / ``--scheduler`` without Dask installed."""


@dataclass
class ManyResult:
    """What a run over many archives did: per archive its output(s) and counts, or its error."""

    done: dict = field(default_factory=dict)      # archive path -> the task's result dict
    failed: dict = field(default_factory=dict)    # archive path -> one line: why
    summary: Path | None = None                   # evaluate: the combined report

    @property
    def ok(self) -> bool:
        return not self.failed


def outputs_for(archives, out_dir, suffix, *, overwrite=False) -> dict:
    """``{archive: out_dir/<stem><suffix>}``; refuses two archives of one stem, an output that
    exists (without ``overwrite``) or that is an input."""
    from .io import check_output

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir} is a file; with several archives -o names a folder")
    stems = {}
    for archive in archives:
        stem = Path(archive).stem
        if stem in stems:
            raise ValueError(f"{stems[stem]} and {archive} would both write {stem}{suffix} in {out_dir}; "
                             "rename one, or run them into different folders")
        stems[stem] = archive
    return {str(a): check_output(out_dir / f"{Path(a).stem}{suffix}", list(archives), overwrite=overwrite,
                                 what="output") for a in archives}


# -- the tasks (run in a worker, or in this process) ---------------------------------------------
def _one_thread():
    """In a Dask worker: this thread's kernels on one core (the workers are the parallelism)."""
    try:
        from distributed import get_worker

        get_worker()
    except (ImportError, ValueError):
        return   # run here, in the caller's process: its own thread count
    import numba

    numba.set_num_threads(1)


def _why(error) -> str:
    """One line: socc's own messages name the file and the problem; others get their type."""
    from .errors import SoccError

    text = str(error).strip().splitlines()
    first = text[0] if text else ""
    return first if isinstance(error, SoccError) and first else f"{type(error).__name__}: {first}"


def detect_task(archive, output, options) -> dict:
    """One archive's detection table (the task of :func:`detect_many`)."""
    from .errors import SoccError
    from .pipelines import detect_archive

    _one_thread()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            counts = detect_archive(archive, output, overwrite=True, **options)
    except (SoccError, OSError, ValueError, KeyError) as error:
        return {"error": _why(error)}
    return {"output": str(output), **counts}


def evaluate_task(archive, output, specs, options) -> dict:
    """One archive's scores: its report (markdown) written to ``output``, and per method its
    totals, per cavity counts and false alarms by cause (small: returned to the client)."""
    from .detect.scoring import score_decisions
    from .errors import SoccError
    from .io.outputs import write_text
    from .pipelines import evaluate_archive
    from .report.evaluation import cause_table, score_table

    _one_thread()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            evaluation = evaluate_archive(archive, specs, **options)
    except (SoccError, OSError, ValueError, KeyError) as error:
        return {"error": _why(error)}
    label = evaluation.label
    per_cavity = {}
    for spec, alarm in evaluation.alarm.items():
        per_cavity[spec] = [score_decisions(label[:, c:c + 1], alarm[:, c:c + 1]) for c in range(label.shape[1])]
    text = [f"# {archive}", "", f"{label.shape[0]} scored pulses x {label.shape[1]} cavities", "",
            score_table(evaluation)]
    causes = cause_table(evaluation)
    if causes:
        text += ["", causes]
    write_text(output, "\n".join(text) + "\n")
    from .io import archive_info

    cavities = list(archive_info(archive).cavities)
    return {"output": str(output), "scores": evaluation.scores, "causes": evaluation.causes,
            "per_cavity": per_cavity, "cavities": cavities}


# -- running them --------------------------------------------------------------------------------
@contextlib.contextmanager
def _client(workers, scheduler, verbose):
    """A Dask client on a local cluster of ``workers`` processes or on ``scheduler``; None (run
    here, one after the other) when neither is given."""
    if workers is None and scheduler is None:
        yield None
        return
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise DaskMissingError('--workers and --scheduler need Dask: pip install "socc[dask]"') from None
    import logging

    if not verbose:
        for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker"):
            logging.getLogger(name).setLevel(logging.ERROR)
    if scheduler is not None:
        with Client(scheduler, timeout="30s") as client:
            yield client
        return
    # one compiled-kernel thread per worker process, set in the worker before numba starts there
    # ("environ", not "pre-spawn-environ": the nanny writes the latter into *this* process's
    # environment, and numba refuses to compile once NUMBA_NUM_THREADS changes under it)
    saved = dict(os.environ)
    with dask.config.set({"distributed.nanny.environ.NUMBA_NUM_THREADS": 1,
                          "distributed.worker.profile.enabled": False,   # its sampling thread takes the GIL
                          "distributed.worker.daemon": False}):
        cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.INFO if verbose else logging.ERROR)
        try:
            with Client(cluster) as client:
                yield client
        finally:
            cluster.close()
            # dask's own pre-spawn variables (OMP_NUM_THREADS, MALLOC_TRIM_THRESHOLD_, ...) too
            os.environ.clear()
            os.environ.update(saved)


def _run(tasks, client, progress, retries=2):
    """Run ``{archive: (function, args)}``; yields ``(archive, result)`` as they finish."""
    if client is None:
        from ._signals import check

        for archive, (function, args) in tasks.items():
            check()
            result = function(archive, *args)
            if progress is not None:
                progress(1)
            yield archive, result
        return
    from distributed import wait

    from ._signals import check

    futures = {client.submit(function, archive, *args, key=f"socc-{function.__name__}-{os.path.basename(archive)}-"
                             f"{abs(hash(archive)) % 10**8}", retries=retries, pure=False): archive
               for archive, (function, args) in tasks.items()}
    pending = set(futures)
    try:
        while pending:
            check()   # Ctrl-C / SIGTERM (recorded by the command line) stops here
            try:
                finished, pending = wait(pending, timeout=0.2, return_when="FIRST_COMPLETED")
            except TimeoutError:   # none finished within 0.2 s: look for a stop, wait again
                continue
            for future in finished:
                archive = futures[future]
                try:
                    result = future.result()
                except Exception as error:   # the task failed on every try (a worker died each time)
                    result = {"error": f"failed on the workers: {_why(error)}"}
                if progress is not None:
                    progress(1)
                yield archive, result
    except BaseException:
        client.cancel(list(futures))
        raise


def _gather(result, tasks, workers, scheduler, verbose, progress, out_dir):
    try:
        with _client(workers, scheduler, verbose) as client:
            for archive, outcome in _run(tasks, client, progress):
                (result.failed if "error" in outcome else result.done)[archive] = outcome.get("error", outcome)
    except KeyboardInterrupt as error:
        error.add_note(f"{len(result.done)} of {len(tasks)} archives were done (their outputs in {out_dir} are "
                       "complete; *.partial are not)")
        raise


def detect_many(archives, out_dir, *, workers=None, scheduler=None, overwrite=False, progress=None,
                verbose=False, **options) -> ManyResult:
    """The detection table of every archive, ``out_dir/<stem>.csv``; ``options`` go to
    :func:`socc.pipelines.detect_archive` (method, evaluator, reference_pulses, threshold, follow)."""
    outputs = outputs_for(archives, out_dir, ".csv", overwrite=overwrite)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    tasks = {a: (detect_task, (outputs[a], options)) for a in outputs}
    result = ManyResult()
    _gather(result, tasks, workers, scheduler, verbose, progress, out_dir)
    return result


def evaluate_many(archives, out_dir, specs, *, workers=None, scheduler=None, overwrite=False, progress=None,
                  verbose=False, **options) -> ManyResult:
    """Every archive scored (``out_dir/<stem>.md``) and one combined report over all of them
    (``out_dir/summary.md``: totals, per archive, per cavity); ``options`` go to
    :func:`socc.pipelines.evaluate_archive`."""
    from .io import check_output
    from .io.outputs import write_text

    outputs = outputs_for(archives, out_dir, ".md", overwrite=overwrite)
    summary = check_output(Path(out_dir) / "summary.md", list(archives), overwrite=overwrite, what="report")
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    tasks = {a: (evaluate_task, (outputs[a], list(specs), options)) for a in outputs}
    result = ManyResult()
    _gather(result, tasks, workers, scheduler, verbose, progress, out_dir)
    ordered = {a: result.done[a] for a in outputs if a in result.done}
    result.summary = write_text(summary, combined_report(ordered, result.failed, specs))
    return result


def combined_scores(done, specs) -> dict:
    """``{spec: Score}`` summed over the archives (leads pooled; no ROC-AUC across archives)."""
    from .detect.scoring import Score

    totals = {}
    for spec in specs:
        scores = [outcome["scores"][spec] for outcome in done.values()]
        if not scores:
            continue
        summed = {name: sum(getattr(s, name) for s in scores)
                  for name in ("nominal_pulses", "false_alarms", "fault_pulses", "false_trips", "quench_events",
                               "detected", "detected_early", "incipient_episodes", "incipient_alarmed", "unjudged",
                               "abrupt")}
        totals[spec] = Score(**summed, leads=[lead for s in scores for lead in s.leads])
    return totals


def combined_report(done, failed, specs) -> str:
    """The markdown of ``summary.md``."""
    from types import SimpleNamespace

    from .detect.scoring import CAUSES
    from .report.evaluation import cause_table, score_table

    lines = ["# socc evaluate: every archive", "",
             f"{len(done)} archive(s) scored" + (f", {len(failed)} failed" if failed else "") + ".", ""]
    totals = combined_scores(done, specs)
    if totals:
        causes = {spec: {name: [sum(o["causes"][spec][name][k] for o in done.values()) for k in (0, 1)]
                         for name in CAUSES} for spec in specs if spec in totals}
        lines += ["## Totals", "", score_table(SimpleNamespace(scores=totals))]
        by_cause = cause_table(SimpleNamespace(causes=causes))
        if by_cause:
            lines += ["", by_cause]
        lines += ["", "## Per archive", "", "| archive | method | false alarms | quench events detected | "
                  "detected early | median lead |", "| --- | --- | ---: | ---: | ---: | ---: |"]
        for archive, outcome in done.items():
            for spec in specs:
                s = outcome["scores"][spec]
                lines.append(f"| {Path(archive).name} | {spec} | {s.false_alarms} / {s.nominal_pulses} | "
                             f"{s.detected} / {s.quench_events} | {s.detected_early} / {s.quench_events} | "
                             f"{s.median_lead:.1f} |")
        lines += ["", "## Per cavity", "", "| archive | cavity | method | false alarms | quench events detected | "
                  "detected early |", "| --- | --- | --- | ---: | ---: | ---: |"]
        for archive, outcome in done.items():
            for spec in specs:
                for name, s in zip(outcome["cavities"], outcome["per_cavity"][spec]):
                    lines.append(f"| {Path(archive).name} | {name} | {spec} | {s.false_alarms} / "
                                 f"{s.nominal_pulses} | {s.detected} / {s.quench_events} | "
                                 f"{s.detected_early} / {s.quench_events} |")
    if failed:
        lines += ["", "## Failed", ""] + [f"- {archive}: {why}" for archive, why in failed.items()]
    return "\n".join(lines) + "\n"
