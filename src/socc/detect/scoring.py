"""Scoring detections against the truth, by the rules of the pulse-archive contract.

* false alarm: an alarm on a pulse labelled 0; false trip: an alarm on a pulse labelled 5;
  pulses labelled 4 are neither.
* quench event: a maximal run of consecutive pulses of one cavity labelled 1-4 that holds at
  least one 2 or 3. Detected when a pulse of the run, up to and including its first 3, raises
  an alarm (pulses labelled 4 are skipped); detected early when the first alarm is on a 1 or 2
  before any 3; the lead is the number of pulses from the first alarm to the first 3. Events
  whose first 3 has no 1 or 2 before it (a field collapse from a nominal pulse: no precursor
  to see) are counted too (``abrupt``): no method can detect those early.
* incipient episode: a run of only 1 (and 4); how many raised an alarm is reported.
* ROC-AUC: scores of the pulses labelled 1-3 (positives) against those labelled 0 and 5
  (negatives); pulses with status other than ``ok`` are left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Score", "score_decisions", "condition_of", "false_alarm_causes", "CAUSES"]


@dataclass(frozen=True)
class Score:
    nominal_pulses: int
    false_alarms: int
    fault_pulses: int
    false_trips: int
    quench_events: int
    detected: int
    detected_early: int
    leads: list = field(default_factory=list)
    incipient_episodes: int = 0
    incipient_alarmed: int = 0
    roc_auc: float = float("nan")
    events: list = field(default_factory=list)
    unjudged: int = 0   # cavity-pulses with RF that the detector marked invalid (not judged)
    abrupt: int = 0     # quench events with no 1 or 2 before their first 3 (early impossible)

    @property
    def median_lead(self) -> float:
        return float(np.median(self.leads)) if self.leads else float("nan")

    def as_row(self) -> dict:
        return {
            "false alarms": f"{self.false_alarms} / {self.nominal_pulses}",
            "false trips": f"{self.false_trips} / {self.fault_pulses}",
            "quench events detected": f"{self.detected} / {self.quench_events}",
            "detected early": f"{self.detected_early} / {self.quench_events}"
                              + (f" ({self.abrupt} abrupt)" if self.abrupt else ""),
            "median lead (pulses)": f"{self.median_lead:.1f}",
            "incipient episodes alarmed": f"{self.incipient_alarmed} / {self.incipient_episodes}",
            "ROC-AUC": f"{self.roc_auc:.3f}",
            "not judged": f"{self.unjudged}",
        }


def _runs(mask):
    """Start and stop (exclusive) of the True runs of a 1-D mask."""
    padded = np.r_[False, mask, False]
    edges = np.flatnonzero(np.diff(padded.astype(int)))
    return list(zip(edges[::2], edges[1::2]))


def score_decisions(label, alarm, score=None, status=None) -> Score:
    """Score ``alarm`` (n_pulses, n_cavities) against contract ``label`` of the same shape."""
    label = np.asarray(label).astype(int)
    alarm = np.asarray(alarm, bool)
    scored = np.ones(label.shape, bool) if status is None else (np.asarray(status) == "ok")
    nominal = (label == 0) & scored
    faults = (label == 5) & scored
    events, leads, detected, early, abrupt = [], [], 0, 0, 0
    incipient, incipient_alarmed = 0, 0
    for c in range(label.shape[1]):
        for a, b in _runs(np.isin(label[:, c], (1, 2, 3, 4))):
            run = label[a:b, c]
            hit = alarm[a:b, c] & (run != 4)
            if not np.any(np.isin(run, (2, 3))):
                if np.any(run == 1):
                    incipient += 1
                    incipient_alarmed += bool(hit.any())
                continue
            threes = np.flatnonzero(run == 3)
            limit = threes[0] + 1 if threes.size else len(run)
            abrupt += bool(threes.size) and not np.isin(run[:threes[0]], (1, 2)).any()
            alarms = np.flatnonzero(hit[:limit])
            event = {"cavity": c, "start": int(a), "stop": int(b), "detected": bool(alarms.size)}
            if alarms.size:
                detected += 1
                first = alarms[0]
                is_early = run[first] in (1, 2) and (not threes.size or first < threes[0])
                early += bool(is_early)
                if threes.size:
                    leads.append(int(threes[0] - first))
                event.update(first_alarm=int(a + first), early=bool(is_early))
            events.append(event)
    auc = float("nan")
    if score is not None:
        positive = np.isin(label, (1, 2, 3)) & scored
        negative = np.isin(label, (0, 5)) & scored
        if positive.any() and negative.any():
            from sklearn.metrics import roc_auc_score

            values = np.nan_to_num(np.asarray(score, float))
            auc = float(roc_auc_score(np.r_[np.ones(positive.sum()), np.zeros(negative.sum())],
                                      np.r_[values[positive], values[negative]]))
    return Score(nominal_pulses=int(nominal.sum()), false_alarms=int((alarm & nominal).sum()),
                 fault_pulses=int(faults.sum()), false_trips=int((alarm & faults).sum()),
                 quench_events=len(events), detected=detected, detected_early=early, leads=leads,
                 incipient_episodes=incipient, incipient_alarmed=incipient_alarmed, roc_auc=auc, events=events,
                 abrupt=abrupt,
                 unjudged=0 if status is None else int(((np.asarray(status) == "invalid") & (label != 4)).sum()))


#: causes a false alarm is counted under (:func:`false_alarm_causes`), in this order
CAUSES = ("beam transition", "beam on", "qext move", "qext drift", "none of these")


def condition_of(truth, first=0, transition_pulses=3, move_pulses=50, drift=0.01):
    """What each (pulse, cavity) of ``truth`` from pulse ``first`` on went through (a name of
    :data:`CAUSES`), from the simulator's ``beam_ma`` and ``external_q`` (absent: none):

    * ``beam transition``: the beam current changed within the last ``transition_pulses``
      pulses (switched on or off, or a new charge);
    * ``beam on``: beam, steady;
    * ``qext move``: the cavity's Qext changed by more than 1 % within the last
      ``move_pulses`` pulses (a motor move; a heating drift is slower, even compressed 10x);
    * ``qext drift``: its Qext is more than ``drift`` (1 %) away from its value at ``first``
      (the reference), slowly;
    * ``none of these``.
    Earlier causes in this list win."""
    label = truth.label
    n_pulses, n_cav = label.shape
    cause = np.full((n_pulses, n_cav), CAUSES[-1], dtype=object)
    if truth.external_q is not None and np.isfinite(truth.external_q).all():
        q = np.asarray(truth.external_q, float)
        cause[np.abs(q / q[first] - 1) > drift] = "qext drift"
        lagged = np.vstack([np.repeat(q[:1], move_pulses, axis=0), q])[:n_pulses]
        cause[np.abs(q / lagged - 1) > 1e-2] = "qext move"
    if truth.beam_ma is not None and np.isfinite(truth.beam_ma).all():
        beam = np.asarray(truth.beam_ma, float)
        cause[beam > 0] = "beam on"
        changed = np.r_[False, np.abs(np.diff(beam)) > 1e-9]
        recent = np.convolve(changed.astype(int), np.ones(transition_pulses + 1, int))[:n_pulses] > 0
        cause[recent] = "beam transition"
    return cause[first:]


def false_alarm_causes(label, alarm, cause, status=None) -> dict:
    """``{cause: (false alarms, nominal cavity-pulses)}`` over the pulses labelled 0 (usable
    ones only, as :func:`score_decisions` counts them); ``cause`` from :func:`condition_of`."""
    nominal = np.asarray(label) == 0
    if status is not None:
        nominal &= np.isin(status, ("ok",))
    alarm = np.asarray(alarm, bool)
    return {name: (int((alarm & nominal & (cause == name)).sum()), int((nominal & (cause == name)).sum()))
            for name in CAUSES}
