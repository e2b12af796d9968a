"""Archive-level runs: detect every pulse of an archive, evaluate detectors against truth.

These glue the pure core (``socc.detect``) to the files (``socc.io``); the CLI calls them.
Archives are streamed chunk by chunk, so memory does not grow with the archive.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .detect import Detector, score_decisions
from .io import DetectionWriter, open_archive

__all__ = ["detect_archive", "evaluate_archive", "parse_method", "DEFAULT_EVALUATION", "Evaluation"]

DEFAULT_EVALUATION = ("physics:threshold", "physics:svm", "subspace:rule", "subspace:svm", "loaded-q:threshold")


def parse_method(spec: str):
    """``"method[:evaluator]"`` -> (method, evaluator)."""
    method, _, evaluator = spec.partition(":")
    if not evaluator:
        evaluator = {"subspace": "rule", "greybox": "rule"}.get(method, "threshold")
    return method, evaluator


def _fit(archive, method, evaluator, reference_pulses, rng, options=None):
    n = archive.info.n_pulses
    if n <= reference_pulses:
        raise ValueError(f"{archive.path} has {n} pulses; the reference takes {reference_pulses} "
                         "and at least one more is needed (--reference-pulses)")
    detector = Detector(method, evaluator, reference_pulses=reference_pulses, rng=rng,
                        evaluator_options=options or {})
    return detector.fit(archive.batch(0, reference_pulses))


def detect_archive(path, output, *, method="physics", evaluator="threshold", reference_pulses=50,
                   threshold=None, overwrite=False, chunk=64, progress=None, rng=None):
    """Write the detection table of every pulse of ``path`` to ``output``; returns counts."""
    options = {} if threshold is None else {"threshold": float(threshold)}
    with open_archive(path) as archive:
        detector = _fit(archive, method, evaluator, reference_pulses, rng, options)
        alarms = rows = 0
        statuses = {}
        with DetectionWriter(output, overwrite=overwrite) as writer:
            for start in range(0, archive.info.n_pulses, chunk):
                decisions = detector.score(archive.batch(start, start + chunk))
                writer.append(decisions)
                alarms += int(decisions.alarm.sum())
                rows += decisions.alarm.size
                for value, count in zip(*np.unique(decisions.status, return_counts=True)):
                    statuses[str(value)] = statuses.get(str(value), 0) + int(count)
                if progress is not None:
                    progress(decisions.alarm.shape[0])
    return {"rows": rows, "alarms": alarms, "status": statuses}


@dataclass
class Evaluation:
    """Scores and per-pulse arrays of every evaluated method (for the report)."""

    scores: dict = field(default_factory=dict)
    alarm: dict = field(default_factory=dict)
    score: dict = field(default_factory=dict)
    residuals: dict = field(default_factory=dict)
    detectors: dict = field(default_factory=dict)
    label: np.ndarray | None = None
    quench_limit: np.ndarray | None = None
    first_scored: int = 0


def evaluate_archive(path, specs=DEFAULT_EVALUATION, *, reference_pulses=50, chunk=64, progress=None, rng=None):
    """Score each ``method:evaluator`` of ``specs`` on ``path`` (which must carry ``/truth``).

    The reference pulses are learned from and not scored (their status is ``reference``).
    """
    result = Evaluation(first_scored=reference_pulses)
    with open_archive(path) as archive:
        if not archive.info.has_truth:
            raise ValueError(f"{archive.path} has no /truth group: evaluate needs a simulated archive "
                             "(use `socc detect` for measured data)")
        truth = archive.truth()
        result.label = truth.label[reference_pulses:]
        result.quench_limit = truth.quench_limit
        rng = np.random.default_rng(0) if rng is None else rng
        for spec in specs:
            method, evaluator = parse_method(spec)
            detector = _fit(archive, method, evaluator, reference_pulses, rng)
            alarms, scores, statuses, r1, r2 = [], [], [], [], []
            for start in range(reference_pulses, archive.info.n_pulses, chunk):
                decisions = detector.score(archive.batch(start, start + chunk))
                alarms.append(decisions.alarm)
                scores.append(decisions.score)
                statuses.append(decisions.status)
                r1.append(decisions.residuals["r1"])
                r2.append(decisions.residuals["r2"])
                if progress is not None:
                    progress(decisions.alarm.shape[0])
            alarm, score, status = (np.concatenate(x) for x in (alarms, scores, statuses))
            result.scores[spec] = score_decisions(result.label, alarm, score, status)
            result.alarm[spec], result.score[spec] = alarm, score
            result.residuals[spec] = (np.concatenate(r1), np.concatenate(r2))
            result.detectors[spec] = detector
    return result
