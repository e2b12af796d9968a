"""Archive-level runs: detect every pulse of an archive, evaluate detectors against truth.

These glue the pure core (``socc.detect``) to the files (``socc.io``); the CLI calls them.
Archives are streamed chunk by chunk, so memory does not grow with the archive.
"""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass, field

import numpy as np

from ._signals import check as check_interrupt
from .detect import Detector, score_decisions
from .detect.scoring import condition_of, false_alarm_causes
from .errors import UnrecordedBeamWarning
from .io import DetectionWriter, open_archive, partial_output

__all__ = ["detect_archive", "evaluate_archive", "parse_method", "DEFAULT_EVALUATION", "Evaluation"]

DEFAULT_EVALUATION = ("physics:threshold", "physics:svm", "subspace:rule", "subspace:svm", "loaded-q:threshold")


def parse_method(spec: str):
    """``"method[:evaluator]"`` -> (method, evaluator); no evaluator means the method's default
    (:data:`socc.detect.DEFAULT_EVALUATOR`, the same as ``socc detect --method``). A method or an
    evaluator that does not exist, or that does not apply to the method, is refused."""
    from .detect import DEFAULT_EVALUATOR, EVALUATORS, METHODS, applicable

    method, _, evaluator = spec.strip().partition(":")
    if method not in METHODS:
        raise ValueError(f"{spec!r}: unknown method {method!r}; expected one of {list(METHODS)}")
    evaluator = evaluator or DEFAULT_EVALUATOR[method]
    if evaluator not in EVALUATORS:
        raise ValueError(f"{spec!r}: unknown evaluator {evaluator!r}; expected one of {sorted(EVALUATORS)}")
    if evaluator not in applicable(method):
        raise ValueError(f"{spec!r}: evaluator {evaluator!r} does not apply to method {method!r}; "
                         f"applicable: {applicable(method)}")
    return method, evaluator


def _fit(archive, method, evaluator, reference_pulses, rng, options=None):
    n = archive.info.n_pulses
    if n <= reference_pulses:
        raise ValueError(f"{archive.path} has {n} pulses; the reference takes {reference_pulses} "
                         "and at least one more is needed (--reference-pulses)")
    detector = Detector(method, evaluator, reference_pulses=reference_pulses, rng=rng,
                        evaluator_options=options or {})
    return detector.fit(archive.batch(0, reference_pulses))


@contextlib.contextmanager
def _one_beam_warning(detector):
    """One UnrecordedBeamWarning for a whole archive, not one per chunk."""
    before = getattr(detector, "unrecorded_beam_pulses_", 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnrecordedBeamWarning)
        yield
    detector._warn_unrecorded(before)


def detect_archive(path, output, *, method="physics", evaluator=None, reference_pulses=50,
                   threshold=None, overwrite=False, chunk=64, progress=None, rng=None, follow=True):
    """Write the detection table of every pulse of ``path`` to ``output``; returns counts.

    The table is written as ``<output>.partial`` and renamed when every pulse is done
    (:func:`socc.io.partial_output`); ``output`` may not be the archive itself. With ``follow``
    (the default) the reference follows slow drifts as ``socc serve`` does
    (:meth:`socc.detect.Detector.update`: the same decisions as the service on the same
    pulses); without, every pulse is judged against the first reference.
    """
    options = {} if threshold is None else {"threshold": threshold}
    with open_archive(path) as archive, partial_output(output, [path], overwrite=overwrite,
                                                        what="detection table") as temporary:
        detector = _fit(archive, method, evaluator, reference_pulses, rng, options)
        alarms = rows = 0
        statuses = {}
        with DetectionWriter(temporary, overwrite=True) as writer:
            events = archive.events()
            judge = (lambda b: detector.update(b, events=events)) if follow else detector.decide
            with _one_beam_warning(detector):
                for start in range(0, archive.info.n_pulses, chunk):
                    decisions = judge(archive.batch(start, start + chunk))
                    writer.append(decisions)
                    alarms += int(decisions.alarm.sum())
                    rows += decisions.alarm.size
                    for value, count in zip(*np.unique(decisions.status, return_counts=True)):
                        statuses[str(value)] = statuses.get(str(value), 0) + int(count)
                    if progress is not None:
                        progress(decisions.alarm.shape[0])
                    check_interrupt()
    return {"rows": rows, "alarms": alarms, "status": statuses}


@dataclass
class Evaluation:
    """Scores and per-pulse arrays of every evaluated method (for the report)."""

    scores: dict = field(default_factory=dict)
    alarm: dict = field(default_factory=dict)
    score: dict = field(default_factory=dict)
    residuals: dict = field(default_factory=dict)
    detectors: dict = field(default_factory=dict)
    causes: dict = field(default_factory=dict)
    decay_only: dict = field(default_factory=dict)   # cavity-pulses judged on the decay alone (unrecorded beam)
    label: np.ndarray | None = None
    quench_limit: np.ndarray | None = None
    first_scored: int = 0


def evaluate_archive(path, specs=DEFAULT_EVALUATION, *, reference_pulses=50, chunk=64, progress=None, rng=None,
                     follow=True, use_events=True):
    """Score each ``method:evaluator`` of ``specs`` on ``path`` (which must carry ``/truth``).

    The reference pulses are learned from and not scored (their status is ``reference``).
    With ``follow``, the archive's operator events (``/events``, e.g. coupler moves) re-learn
    the cavities they name, unless ``use_events`` is False. False alarms are also counted by
    what the pulse went through (:func:`socc.detect.scoring.condition_of`).
    """
    result = Evaluation(first_scored=reference_pulses)
    with open_archive(path) as archive:
        if not archive.info.has_truth:
            raise ValueError(f"{archive.path} has no /truth group: evaluate needs a simulated archive "
                             "(use `socc detect` for measured data)")
        truth = archive.truth()
        result.label = truth.label[reference_pulses:]
        result.quench_limit = truth.quench_limit
        cause = condition_of(truth, reference_pulses)
        events = archive.events() if use_events else []
        rng = np.random.default_rng(0) if rng is None else rng
        for spec in specs:
            method, evaluator = parse_method(spec)
            detector = _fit(archive, method, evaluator, reference_pulses, rng)
            alarms, scores, statuses, r1, r2 = [], [], [], [], []
            result.decay_only[spec] = 0
            judge = (lambda b: detector.update(b, events=events)) if follow else detector.decide
            with _one_beam_warning(detector):
                for start in range(reference_pulses, archive.info.n_pulses, chunk):
                    decisions = judge(archive.batch(start, start + chunk))
                    alarms.append(decisions.alarm)
                    scores.append(decisions.score)
                    statuses.append(decisions.status)
                    r1.append(decisions.residuals["r1"])
                    r2.append(decisions.residuals["r2"])
                    result.decay_only[spec] += int((decisions.fault == "beam-unrecorded").sum())
                    if progress is not None:
                        progress(decisions.alarm.shape[0])
                    check_interrupt()
            alarm, score, status = (np.concatenate(x) for x in (alarms, scores, statuses))
            result.scores[spec] = score_decisions(result.label, alarm, score, status)
            result.causes[spec] = false_alarm_causes(result.label, alarm, cause, status)
            result.alarm[spec], result.score[spec] = alarm, score
            result.residuals[spec] = (np.concatenate(r1), np.concatenate(r2))
            result.detectors[spec] = detector
    return result


def run_station(n_cavities, n_pulses, *, seed=0, mode="operate", output=None, report=None, limiter_error=0.05,
                baselines=("limiter", "walk"), overwrite=False, progress=None, limit_range=(22.0, 32.0),
                reference_pulses=50, waveform_budget=None, table=None, station_type="per-cavity",
                coupler_loop="off", stats=None):
    """Closed-loop run of a simulated station under SOCC (``mode="operate"``) or the limit
    finder (``"find-limit"``), with the baselines run on the same station (same seed).

    The limiter values are the true limits off by up to ``limiter_error`` either way. Writes the
    archive (with `/decisions`) to ``output`` and the report to ``report`` if given; an
    interruption (Ctrl-C) keeps both for the pulses done. Returns the summary lines.

    ``waveform_budget`` (bytes) keeps only some pulses' waveforms in the archive
    (:class:`socc.io.keep.WaveformBudget`: every first alarm of a cavity, alarms and faults, one
    pulse in N); ``table`` (a CSV path) receives every pulse's decisions, set point, flattop field
    and truth (:class:`socc.io.keep.PulseTable`), whatever the archive keeps.

    ``station_type="vector-sum"``: one klystron and a fixed distribution; SOCC acts on the
    vector-sum set point (:class:`socc.control.StationSOCC`, with the loaded-Q loop in
    ``coupler_loop`` mode), against the fixed limiter at 90 % of the weakest cavity (the slow
    walk is a per-cavity policy: not run).

    ``stats``, a dict, receives ``station_voltage`` (MV over the last pulses of the summary, per
    policy run: the sum of the mean flattop fields times the active length),
    ``voltage_per_pulse`` (MV, per policy run and controlled pulse) and ``detector`` (SOCC's
    fitted :class:`socc.detect.Detector` at the end of the run).
    """
    from .cavity import StationConfig
    from .control import ClosedLoop
    from .io import ArchiveWriter
    from .report.control import limits_figure, setpoint_figure, write_run_report

    if mode not in ("operate", "find-limit"):
        raise ValueError(f"mode must be 'operate' or 'find-limit', got {mode!r}")
    vector_sum = station_type == "vector-sum"
    if vector_sum and mode != "operate":
        raise ValueError("the limit finder searches each cavity's limit: it needs per-cavity RF (station_type='per-cavity')")
    if vector_sum:
        baselines = tuple(b for b in baselines if b == "limiter")

    def make(policy):
        rng = np.random.default_rng(seed)
        config = StationConfig.tesla(n_cavities, rng, limit_range=limit_range, station_type=station_type)
        limiter = config.quench_limit * (1 + rng.uniform(-limiter_error, limiter_error, n_cavities))
        return config, ClosedLoop(config, rng, policy=policy, limiter=limiter, reference_pulses=reference_pulses,
                                  coupler_loop=coupler_loop if policy == "socc" else "off")

    policy = "socc" if mode == "operate" else "find-limit"
    config, loop = make(policy)
    user_progress = progress

    def progress(count):  # a pulse done: also the safe point to stop at (Ctrl-C, SIGTERM)
        if user_progress is not None:
            user_progress(count)
        check_interrupt()

    from .io.keep import PulseTable, WaveformBudget

    writer = None
    buffer = []
    timing = config.timing
    budget = WaveformBudget(waveform_budget, n_pulses + reference_pulses,
                            3 * n_cavities * timing.n_samples * np.dtype(np.complex64).itemsize, n_cavities)
    rows = None

    def flush():
        nonlocal buffer
        if writer is not None and buffer:
            from . import concatenate
            from .truth import Truth

            batch = concatenate([b for b, _, _ in buffer])
            truth = Truth.concatenate([t for _, t, _ in buffer])
            shape = batch.shape[:2]
            decisions = {"alarm": np.concatenate([d["alarm"] for _, _, d in buffer]),
                         "score": np.concatenate([d["score"] for _, _, d in buffer]),
                         "status": np.concatenate([d["status"] for _, _, d in buffer])}
            assert decisions["alarm"].shape == shape
            writer.append(batch, truth, decisions)
        buffer = []

    def sink(batch, truth, decisions):
        if decisions is None:
            d = {"alarm": np.zeros(batch.shape[:2], np.int8), "score": np.full(batch.shape[:2], np.nan),
                 "status": np.full(batch.shape[:2], "reference", dtype=object)}
        else:
            d = {"alarm": decisions.alarm.astype(np.int8), "score": decisions.score,
                 "status": decisions.status.astype(object)}
        if rows is not None:
            field = np.abs(batch.probe[:, :, timing.fill_end:timing.flattop_end]).mean(axis=-1)
            rows.append(batch.pulse_id, d["status"], d["alarm"], d["score"], batch.setpoint_per_cavity(), field,
                        truth.label, truth.q0_min)
        kept = [k for k in range(batch.n_pulses) if budget.keep(d["alarm"][k], truth.label[k])]
        if len(kept) < batch.n_pulses:
            if not kept:
                return
            batch, truth = batch.select(kept), truth.select(kept)
            d = {name: value[kept] for name, value in d.items()}
        buffer.append((batch, truth, d))
        if len(buffer) >= 16:
            flush()
        check_interrupt()

    outputs = contextlib.ExitStack()
    if output is not None:
        temporary = outputs.enter_context(partial_output(output, overwrite=overwrite, what="archive"))
        writer = ArchiveWriter(temporary, config.names, config.timing.n_samples,
                               sample_rate_hz=config.timing.sample_rate_hz, f0_hz=config.cavity.f0_hz,
                               truth=True, quench_limit=config.quench_limit, overwrite=True, decisions=True)
    if table is not None:
        rows = PulseTable(outputs.enter_context(partial_output(table, overwrite=True, what="table")), config.names)
        outputs.callback(rows.close)
    interrupted = finished = False
    try:
        loop.run(n_pulses, progress=progress, sink=sink if writer is not None or rows is not None else None)
        finished = True
    except KeyboardInterrupt:
        interrupted = True
    finally:
        flush()
        if writer is not None:
            writer.close(complete=finished)
        if rows is not None:
            rows.close()
    if finished:
        outputs.close()  # complete: the archive gets its name
    results = {}
    if not interrupted:
        for name in baselines:
            _, base = make(name)
            base.run(n_pulses, progress=progress)
            results[name] = base.result
    lines = _run_summary(config, loop, results, mode, interrupted)
    if stats is not None and loop.result.field:
        n = len(loop.result.field)
        tail = slice(max(n - 500, n // 2), n)
        runs = {policy: loop.result, **results}
        stats["station_voltage"] = {name: float(np.array(r.field)[tail].mean(axis=0).sum() * config.cavity.active_length)
                                    for name, r in runs.items()}
        stats["voltage_per_pulse"] = {name: np.array(r.field).sum(axis=1) * config.cavity.active_length
                                      for name, r in runs.items()}
        stats["detector"] = loop.detector  # as the run left it (its reference followed the station)
    if report is not None:
        from pathlib import Path

        out = Path(report)
        out.mkdir(parents=True, exist_ok=True)
        figures = []
        if loop.result.setpoint:
            for start in range(0, n_cavities, 8):
                sel = slice(start, min(start + 8, n_cavities))
                path = out / f"fig8_setpoints_{start // 8 + 1}.png"
                sub = _sub_result(loop.result, sel)
                setpoint_figure(sub, config.quench_limit[sel], loop.limiter[sel], path, config.names[sel],
                                {k: _sub_result(v, sel) for k, v in results.items()})
                figures.append(path)
        if mode == "find-limit":
            found = np.array([c.estimate for c in loop.controllers])
            path = out / "found_limits.png"
            limits_figure(found[:, 0], found[:, 1], config.quench_limit, path, config.names)
            figures.append(path)
        write_run_report(out, lines, figures)
    if interrupted:
        error = KeyboardInterrupt()
        if output is not None:
            from .io import partial_path

            error.add_note(f"the pulses run before are in {partial_path(output)} (incomplete)")
        raise error
    return lines


def _sub_result(result, sel):
    from .control import LoopResult

    out = LoopResult()
    for name in ("setpoint", "field", "label", "alarm", "status"):
        setattr(out, name, [np.asarray(row)[sel] for row in getattr(result, name)])
    return out


def _vector_sum_lines(config, loop, arrays, tail, baselines):
    """The station's view of a vector-sum run: set point, total voltage, the limiting cavity."""
    length = config.cavity.active_length
    field = arrays["field"][tail].mean(axis=0)
    ratio = field / config.quench_limit
    limiting = int(np.argmax(ratio))
    total = field.sum() * length
    lines = ["", f"Vector-sum set point over the last pulses: {np.mean(arrays['station_setpoint'][tail]):.2f} MV/m; "
             f"station voltage {total:.1f} MV (sum of field x {length:g} m). The limiting cavity, "
             f"{config.names[limiting]}, runs at {ratio[limiting]:.1%} of its own limit."]
    for k, v in baselines.items():
        other = np.array(v.field)[tail].mean(axis=0).sum() * length
        lines.append(f"Against the {k} (90 % of the weakest cavity's limiter value): {other:.1f} MV, "
                     f"SOCC gains {total - other:+.1f} MV ({total / other - 1:+.1%}).")
    law, couplers = loop.station_law, loop.coupler_loop
    if law is not None:
        without = law.voltage_without()
        best = int(np.nanargmax(without))
        lines.append(f"Advice: without {config.names[best]} (detuned, out of the vector sum) the station would reach "
                     f"{without[best] - 1:+.1%} of its voltage at the limits the law has found"
                     + (" — worth it." if without[best] > 1 else "; every cavity adds to the station."))
    if law is not None and couplers is not None and couplers.mode != "off":
        lines.append(f"Loaded-Q loop ({couplers.mode}): {len(couplers.audit)} proposals, {couplers.moves} moves; "
                     f"learnt sensitivity of the flattop field to Qext: {couplers.sensitivity:+.3f}.")
    return lines


def _run_summary(config, loop, baselines, mode, interrupted):
    arrays = loop.result.arrays()
    n = arrays["setpoint"].shape[0]
    true = config.quench_limit
    kind = "a vector-sum station" if config.vector_sum else "per-cavity RF"
    lines = [f"# socc run: {config.n_cavities} cavities, {kind}, {n} controlled pulses ({mode})"
             + (" — interrupted" if interrupted else ""), ""]
    if n == 0:
        return lines + ["No controlled pulse was run."]
    tail = slice(max(n - 500, n // 2), n)
    hard = int((arrays["label"] == 3).sum())
    lines += [f"Hard quenches: {hard}. Detections: {int(arrays['alarm'].sum())}. "
              f"Limiter values off the true limits by {np.min(loop.limiter / true - 1):+.1%} to "
              f"{np.max(loop.limiter / true - 1):+.1%}.", ""]
    if mode == "operate":
        field = arrays["field"][tail].mean(axis=0)
        lines += ["| cavity | true limit (MV/m) | limiter (MV/m) | SOCC mean field (MV/m) | of true limit |"
                  + "".join(f" {k} mean (MV/m) |" for k in baselines),
                  "| --- | ---: | ---: | ---: | ---: |" + " ---: |" * len(baselines)]
        base_means = {k: np.array(v.field)[tail].mean(axis=0) if v.field else np.full(len(true), np.nan)
                      for k, v in baselines.items()}
        for c, name in enumerate(config.names):
            lines.append(f"| {name} | {true[c]:.2f} | {loop.limiter[c]:.2f} | {field[c]:.2f} | {field[c] / true[c]:.1%} |"
                         + "".join(f" {base_means[k][c]:.2f} |" for k in baselines))
        lines.append("")
        lines.append(f"Mean gradient over the last {tail.stop - tail.start} pulses: SOCC {field.mean():.2f} MV/m "
                     f"({np.mean(field / true):.1%} of the true limits, lowest cavity {np.min(field / true):.1%}).")
        for k, v in base_means.items():
            gain = field.mean() - np.nanmean(v)
            lines.append(f"Against {k}: {np.nanmean(v):.2f} MV/m, SOCC gains {gain:+.2f} MV/m "
                         f"({gain / np.nanmean(v):+.1%}).")
        if config.vector_sum:
            lines += _vector_sum_lines(config, loop, arrays, tail, baselines)
    else:
        found = np.array([c.estimate for c in loop.controllers])
        lines += ["| cavity | true limit (MV/m) | found (MV/m) | uncertainty (MV/m) | error |",
                  "| --- | ---: | ---: | ---: | ---: |"]
        for c, name in enumerate(config.names):
            lines.append(f"| {name} | {true[c]:.2f} | {found[c, 0]:.2f} | {found[c, 1]:.2f} | "
                         f"{found[c, 0] / true[c] - 1:+.2%} |")
        done = sum(c.done for c in loop.controllers)
        lines += ["", f"{done} of {config.n_cavities} searches converged in {n} pulses."]
    return lines
