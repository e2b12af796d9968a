"""`Detector`: learn the nominal reference from the first pulses, then decide on any batch.

    detector = Detector(method="physics").fit(first_pulses)
    decisions = detector.decide(batch)       # same decisions pulse by pulse or all at once

The residuals follow eq. (6) of the paper, ``r_1 = Re(lambda_1n) - Re(lambda_1)`` and
``r_2 = Im(lambda_1n) - Im(lambda_1)``, with ``lambda_1 = -w12 + j dw`` for the physics
method and the identified eigenvalue for ``subspace``/``greybox``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import warnings

import numpy as np

from .._params import Params
from ..errors import NotFittedError, UnrecordedBeamWarning
from ..pulses import PulseBatch
from ..sysid import identify
from .artificial import artificial_quench
from .evaluators import explained, make_evaluator, quench_evidence
from .faults import fault_features, name_faults
from .features import FEATURE_METHODS, pulse_features
from .reference import NominalReference

__all__ = ["Detector", "Decisions", "METHODS"]

METHODS = FEATURE_METHODS
TWO_PI = 2 * np.pi

#: floors of the reference spreads (rad/s unless noted): below them noise is not evidence
#: faults that change the coupling of the drive, not the cavity: followed fast by update()
COUPLING_FAULTS = ("qext-change", "forward-calibration")
#: the reference's follow rate on such pulses (a 20-pulse time constant)
FAST_FOLLOW = 0.05
#: while a cavity re-learns, it is judged against the rows collected so far once it has this
#: many, with spreads at least this many times the floors of MIN_SPREAD
PROVISIONAL_ROWS = 5
PROVISIONAL_FLOOR = 3.0
#: during a coupler's settling, a rise of the half bandwidth above this (Hz) still alarms: a 5 %
#: Qext move changes it by some 7 Hz, a hard quench (Q0 < 1e7) by more than 60 Hz
SETTLE_SHIFT_HZ = 20.0
#: the quench features measured after the RF (and the beam) stopped: blind to beam loading
DECAY_FEATURES = ("half_bandwidth_decay", "inverse_loaded_q")

MIN_SPREAD = {
    "half_bandwidth": TWO_PI * 0.15, "half_bandwidth_late": TWO_PI * 0.15, "half_bandwidth_decay": TWO_PI * 0.15,
    "eigenvalue_real": TWO_PI * 0.05, "eigenvalue_imag": TWO_PI * 0.05, "inverse_loaded_q": 1e-10,
    "half_bandwidth_integral": TWO_PI * 0.02, "intrinsic_half_bandwidth": TWO_PI * 0.05,
    "half_bandwidth_reference": TWO_PI * 0.15,
    "detuning_step": TWO_PI * 1.0, "glitch": 0.5, "rf_stop": 1.0,
}


@dataclass(frozen=True)
class Decisions:
    """Per (pulse, cavity) decisions; arrays shaped (n_pulses, n_cavities).

    Attributes
    ----------
    pulse_id : (n_pulses,)
    cavities : tuple of str
    alarm : bool
    status : str, ``ok``, ``reference``, ``no-rf`` or ``invalid``
    score : float, larger is more anomalous
    residuals : dict with ``r1``, ``r2`` (rad/s, eq. 6)
    fault : str, name of a non-quench fault seen ("" where none)
    eigenvalue : complex, lambda_1 (rad/s)
    half_bandwidth, detuning : float, rad/s
    loaded_q : float
    """

    pulse_id: np.ndarray
    cavities: tuple
    alarm: np.ndarray
    status: np.ndarray
    score: np.ndarray
    residuals: dict
    fault: np.ndarray
    eigenvalue: np.ndarray
    half_bandwidth: np.ndarray
    detuning: np.ndarray
    loaded_q: np.ndarray

    @property
    def shape(self):
        return self.alarm.shape


class Detector(Params):
    """Quench detector of one station (scikit-learn style: ``__init__`` only stores parameters,
    ``fit`` validates them and learns, learned attributes end in ``_``; works with
    ``sklearn.base.clone``, ``get_params`` and ``set_params``).

    Parameters
    ----------
    method : {"physics", "subspace", "greybox", "loaded-q"}
        Which features are compared with the reference (see :mod:`socc.detect.features`).
    evaluator : {"threshold", "rule", "svm"}, an evaluator object, or None
        How residuals become alarms (see :mod:`socc.detect.evaluators`); None means the
        method's default (:data:`~socc.detect.evaluators.DEFAULT_EVALUATOR`, the same in
        ``socc detect`` and ``socc evaluate``). An object is cloned by ``fit``, never fitted in
        place. An evaluator that does not apply to the method (the paper's ``rule`` to anything
        but ``subspace``, the SVM to ``loaded-q``) is refused.
    reference_pulses : int
        Pulses used to learn the nominal reference (the paper: 50), at least 5.
    discriminate : bool
        Keep a quench alarm on a pulse with a named non-quench fault only when its score is
        above twice the evaluator's threshold (default False: the physics features are
        insensitive to those faults by construction, and an incipient quench can bias the
        drive gain enough to look like a calibration change). Faults are named either way.
    calibration : "auto", True or False
        Forward/reflected calibration before identification.
    evaluator_options : dict
        Passed to an evaluator given by name (e.g. ``{"threshold": 8.0}``); every value must be
        a finite number in the evaluator's range.
    rng : numpy.random.Generator, optional
        Jitters the artificial quenches that train the SVM.
    memory_pulses : int
        Memory of :meth:`update`'s drift following, pulses (default 600, one minute at 10 Hz):
        each accepted pulse moves the medians by ``1 / memory_pulses`` of its difference.
    accept_sigmas : float
        A pulse moves the reference only when no quench feature is this many robust sigmas or
        more above it (default 3, well below the alarm threshold; below it, any distance).
    guard_pulses : int
        Nor within this many pulses after an alarm on the cavity (default 50).
    cavity : CavityParameters, optional
        The cavity type (R/Q, active length) that turns a recorded beam current into the beam's
        term of the energy balance (default TESLA). Only used for batches with ``beam_current``.
    late_at_reference_gain : bool
        ``physics`` only: also judge the last quarter of the RF pulse read at the reference's
        drive gain (``half_bandwidth_reference``; read at the gain the reference has reached
        when the pulse is judged). It sees an abrupt Q0 drop late in the pulse that the pulse's
        own fitted gain absorbs (+5 Hz from 1300 us: alarmed, not without it). Off by default
        until the beam benchmark has run with it; it costs some 3x the detection time
        (docs/methods.md).

    Notes
    -----
    :meth:`decide` is pure: every decision depends on its own pulse and the reference.
    :meth:`update` is the streaming form the service and the archive tools share: it decides
    pulse after pulse and then lets the reference follow slow drifts (temperature, coupler
    heating, calibration) through the accepted pulses only, so that a quench onset, which
    raises the half bandwidth over a few pulses, never enters it; :meth:`relearn` re-learns
    chosen cavities from their next pulses (after an intervention or a logged coupler move).
    """

    def __init__(self, method="physics", evaluator=None, *, reference_pulses=50, discriminate=False,
                 calibration="auto", evaluator_options=None, rng=None, memory_pulses=600, accept_sigmas=3.0,
                 guard_pulses=50, cavity=None, late_at_reference_gain=False):
        self.method = method
        self.evaluator = evaluator
        self.reference_pulses = reference_pulses
        self.discriminate = discriminate
        self.calibration = calibration
        self.evaluator_options = evaluator_options
        self.rng = rng
        self.memory_pulses = memory_pulses
        self.accept_sigmas = accept_sigmas
        self.guard_pulses = guard_pulses
        self.cavity = cavity
        self.late_at_reference_gain = late_at_reference_gain

    def _validate(self):
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; expected one of {METHODS}")
        count = self.reference_pulses
        if isinstance(count, (bool, np.bool_)) or not isinstance(count, (int, np.integer)) or count < 5:
            raise ValueError(f"reference_pulses must be an integer >= 5, got {count!r}")
        for flag in ("discriminate", "late_at_reference_gain"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise ValueError(f"{flag} must be True or False, got {getattr(self, flag)!r}")
        if self.late_at_reference_gain and self.method != "physics":
            raise ValueError(f"late_at_reference_gain applies to the physics method, not {self.method!r}")
        if not (self.calibration == "auto" or isinstance(self.calibration, (bool, np.bool_))):
            raise ValueError(f"calibration must be 'auto', True or False, got {self.calibration!r}")
        if self.rng is not None and not isinstance(self.rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator or None, got {type(self.rng).__name__}")
        for name, value, low in (("memory_pulses", self.memory_pulses, 1), ("guard_pulses", self.guard_pulses, 0)):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if isinstance(self.accept_sigmas, (bool, np.bool_, str)) or not (
                np.isfinite(self.accept_sigmas) and self.accept_sigmas > 0):
            raise ValueError(f"accept_sigmas must be a finite number > 0, got {self.accept_sigmas!r}")
        options = {} if self.evaluator_options is None else self.evaluator_options
        if not isinstance(options, dict):
            raise ValueError(f"evaluator_options must be a dict, got {type(options).__name__}")
        return make_evaluator(self.evaluator, self.method, **options)

    # -- learning -------------------------------------------------------------------------
    def _feature_dict(self, features):
        out = dict(features.quench_features())
        out["eigenvalue_real"] = features.eigenvalue.real
        out["eigenvalue_imag"] = features.eigenvalue.imag
        out.update(fault_features(features))
        # whatever the method: judged while a coupler settles (_coupling_alarm)
        out["intrinsic_half_bandwidth"] = features.intrinsic_half_bandwidth
        return out

    def _residuals(self, features):
        ref = self.reference_
        return {"r1": ref.median["eigenvalue_real"] - features.eigenvalue.real,
                "r2": ref.median["eigenvalue_imag"] - features.eigenvalue.imag}

    def fit(self, batch: PulseBatch, partial: bool = False) -> "Detector":
        """Learn the reference from the first ``reference_pulses`` pulses of ``batch``.

        A cavity with fewer than 5 usable pulses among them (RF off, invalid, its waveforms
        missing) is an error, unless ``partial``: then it is left to :meth:`relearn` from its
        next usable pulses in :meth:`update` (``socc serve`` on a station with a broken channel).
        """
        evaluator = self._validate()
        if not isinstance(batch, PulseBatch):
            raise TypeError(f"fit needs a PulseBatch, got {type(batch).__name__}")
        count = int(self.reference_pulses)
        if batch.n_pulses < count:
            raise ValueError(f"fit needs at least {count} pulses for the reference, got {batch.n_pulses}")
        reference_batch = batch.select(slice(0, count))
        self.drive_gain_ = None
        if self.method == "integral" or self.late_at_reference_gain:  # the reference's drive gain first
            first = _chunked_features(reference_batch, "physics", self.calibration, cavity=self.cavity)
            gain = np.where(first.status == "ok", first.drive_gain, np.nan)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # a cavity without usable pulses: NaN
                self.drive_gain_ = np.nanmedian(gain.real, axis=0) + 1j * np.nanmedian(gain.imag, axis=0)
        features = _chunked_features(reference_batch, self.method, self.calibration, cavity=self.cavity,
                                     drive_gain=self.drive_gain_)
        valid = features.status == "ok"
        short = np.flatnonzero(valid.sum(axis=0) < 5)
        if short.size and (not partial or short.size == batch.n_cavities):
            bad = [batch.cavities[i] for i in short]
            raise ValueError(f"fewer than 5 usable reference pulses for cavities {bad} (RF off or invalid)")
        self.reference_ = NominalReference.learn(self._feature_dict(features), valid, MIN_SPREAD)
        if features.half_bandwidth_reference_slope is not None:  # learnt as it will be read: at the reference's gain
            read = self._at_followed_gain(features).half_bandwidth_reference
            fresh = NominalReference.learn({"half_bandwidth_reference": read}, valid, MIN_SPREAD)
            self.reference_.median["half_bandwidth_reference"] = fresh.median["half_bandwidth_reference"]
            self.reference_.spread["half_bandwidth_reference"] = fresh.spread["half_bandwidth_reference"]
        self.sample_time_ = batch.sample_time
        self.sample_rate_hz_ = batch.sample_rate_hz
        self.n_samples_ = batch.n_samples
        self.cavities_ = batch.cavities
        self.reference_ids_ = reference_batch.pulse_id.copy()
        nominal = self._residuals(features)
        quench = None
        if getattr(evaluator, "name", "") == "svm":
            parts = [self._residuals(_chunked_features(artificial_quench(reference_batch, stage, rng=self.rng),
                                                       self.method, self.calibration, cavity=self.cavity,
                                                       drive_gain=self.drive_gain_))
                     for stage in (1, 2, 3)]
            quench = {k: np.concatenate([p[k] for p in parts]) for k in ("r1", "r2")}
            nominal = {k: np.where(valid, v, np.nan) for k, v in nominal.items()}
        self.evaluator_ = evaluator.fit(self.reference_, nominal, quench)
        n_cav = batch.n_cavities
        self.since_alarm_ = np.full(n_cav, np.iinfo(np.int64).max // 2)
        self.unrecorded_beam_pulses_ = 0  # pulses marked beam-unrecorded since the fit
        self.relearning_ = [None] * n_cav  # per cavity: feature rows collected for a new reference
        for c in short:  # partial: learnt from their next usable pulses
            self.relearning_[c] = []
        self.updates_ = np.zeros(n_cav, np.int64)
        return self

    # -- deciding -------------------------------------------------------------------------
    def _check(self, batch):
        self._check_fitted()
        if not isinstance(batch, PulseBatch):
            raise TypeError(f"decide needs a PulseBatch, got {type(batch).__name__}")
        if batch.cavities != self.cavities_:
            raise ValueError(f"batch cavities {batch.cavities} differ from the fitted ones {self.cavities_}")
        if not np.isclose(batch.sample_rate_hz, self.sample_rate_hz_, rtol=1e-9, atol=0.0):
            raise ValueError(f"pulses sampled at {batch.sample_rate_hz:g} Hz cannot be judged against a reference "
                             f"learnt at {self.sample_rate_hz_:g} Hz; fit a detector at that rate")
        if batch.n_samples != self.n_samples_:
            raise ValueError(f"pulses of {batch.n_samples} samples cannot be judged against a reference learnt on "
                             f"{self.n_samples_}-sample pulses; fit a detector on pulses of this length")

    def decide(self, batch: PulseBatch, chunk: int = 32) -> Decisions:
        """Decisions for every (pulse, cavity) of ``batch``.

        The batch is processed ``chunk`` pulses at a time (memory stays bounded); every
        decision depends on its own pulse and the fitted reference only, so deciding pulse by
        pulse and deciding a whole archive give identical decisions. Pulses of another sample
        rate, length or set of cavities than the reference are refused (ValueError).
        """
        self._check(batch)
        before = getattr(self, "unrecorded_beam_pulses_", 0)
        if batch.n_pulses > chunk:
            out = _join([self._decide(batch.select(slice(s, s + chunk))) for s in range(0, batch.n_pulses, chunk)])
        else:
            out = self._decide(batch)
        self._warn_unrecorded(before)
        return out

    def _warn_unrecorded(self, before):
        pulses = getattr(self, "unrecorded_beam_pulses_", 0) - before
        if pulses:
            warnings.warn(f"{pulses} pulse(s) look beam-loaded on most cavities at once, but no beam current is "
                          "given (archive dataset beam_current, PV {P}BEAM:CURRENT): their cavities are judged "
                          "on the decay alone (fault beam-unrecorded; later and less sensitive, as loaded Q is)",
                          UnrecordedBeamWarning, stacklevel=3)

    def score(self, batch: PulseBatch, chunk: int = 32) -> Decisions:
        """Alias of :meth:`decide`, kept for code written before it was renamed (in
        scikit-learn, ``score`` returns a figure of merit, not decisions)."""
        return self.decide(batch, chunk)

    # -- streaming ------------------------------------------------------------------------
    def relearn(self, cavities=None, settle_pulses=0) -> "Detector":
        """Re-learn the reference of ``cavities`` (names or indices; all by default) from their
        next ``reference_pulses`` usable pulses in :meth:`update` (status ``reference``), after
        ``settle_pulses`` pulses that are not judged either (a coupler motor still moving)."""
        self._check_fitted()
        if isinstance(settle_pulses, (bool, np.bool_)) or not isinstance(settle_pulses, (int, np.integer)) \
                or settle_pulses < 0:
            raise ValueError(f"settle_pulses must be an integer >= 0, got {settle_pulses!r}")
        indices = range(len(self.cavities_)) if cavities is None else [self._cavity_index(c) for c in cavities]
        if not hasattr(self, "settling_"):
            self.settling_ = np.zeros(len(self.cavities_), np.int64)
        for c in indices:
            self.relearning_[c] = []
            self.settling_[c] = settle_pulses
        return self

    def _cavity_index(self, cavity):
        if isinstance(cavity, (int, np.integer)) and not isinstance(cavity, (bool, np.bool_)):
            if not 0 <= cavity < len(self.cavities_):
                raise ValueError(f"cavity index {cavity} out of range for {len(self.cavities_)} cavities")
            return int(cavity)
        if cavity not in self.cavities_:
            raise ValueError(f"unknown cavity {cavity!r}; the detector knows {list(self.cavities_)}")
        return self.cavities_.index(cavity)

    def update(self, batch: PulseBatch, chunk: int = 32, events=None, settle_pulses=30) -> Decisions:
        """Decide on ``batch`` pulse after pulse, following slow drifts (see the class notes).

        Deciding an archive in chunks and a live station pulse by pulse give the same decisions:
        the reference a pulse is judged against depends only on the pulses before it.

        ``events`` are operator events ``(pulse_id, cavity name, kind)`` (an archive's
        ``/events``): from the pulse of each, its cavity is re-learnt (:meth:`relearn`, after
        ``settle_pulses``), as the service does when told of a coupler move.
        """
        self._check(batch)
        before = getattr(self, "unrecorded_beam_pulses_", 0)
        by_pulse = {}
        for pulse_id, cavity, _kind in events or ():
            if cavity in self.cavities_:
                by_pulse.setdefault(int(pulse_id), []).append(cavity)
        parts = []
        for start in range(0, batch.n_pulses, chunk):
            part = batch.select(slice(start, start + chunk))
            features = pulse_features(part, self.method, calibration=self.calibration, cavity=self.cavity,
                                      drive_gain=getattr(self, "drive_gain_", None))
            for p in range(part.n_pulses):
                moved = by_pulse.get(int(part.pulse_id[p]))
                if moved:
                    self.relearn(moved, settle_pulses=settle_pulses)
                parts.append(self._stream(part, features, p))
        self._warn_unrecorded(before)
        return _join(parts)

    def traces(self, batch: PulseBatch, *, window=None):
        """Intra-pulse half bandwidth ``w12(t)`` and detuning ``dw(t)`` (rad/s) of every
        (pulse, cavity), shaped ``(n_pulses, n_cavities, n_samples)``, NaN where the field is
        below 5 % of its peak: the inverse cavity equation read at the reference's drive gain.

        The gain is the reference's median of each cavity's fitted drive gain as it stands now
        (it follows slow drifts with the other medians, :meth:`update`), so a trace's level does
        not depend on the pulse being nominal: a pulse whose half bandwidth changes within it (a
        quench starting mid-pulse) reads the nominal value before the change and the new one
        after. A pulse's own fitted gain (``identify(batch, "inverse")``) absorbs part of such a
        change and moves the whole trace. The detector's decisions keep the pulse's own gain
        (its features, :mod:`socc.detect.features`): a Qext drift or a forward-calibration change
        moves a trace at a fixed gain on every pulse (docs/methods.md, "The integral estimator").
        """
        self._check(batch)
        gain = np.asarray(self.reference_.median.get("drive_gain"), complex)
        if gain.shape != (batch.n_cavities,) or not np.all(np.isfinite(gain)):
            missing = [batch.cavities[c] for c in np.flatnonzero(~np.isfinite(np.broadcast_to(gain, (batch.n_cavities,))))]
            raise ValueError(f"the reference has no drive gain for cavities {missing} (method {self.method!r} "
                             "fits none, or they had no usable reference pulse)")
        result = identify(batch, "inverse", calibration=self.calibration, window=window, drive_gain=gain[None, :],
                          keep_traces=True, fits=False, cavity=self.cavity)
        return result.extra["half_bandwidth_trace"], result.extra["detuning_trace"]

    def _at_followed_gain(self, features):
        """``half_bandwidth_reference`` read at the drive gain the reference has reached (its
        median follows the accepted pulses) instead of the one learnt in ``fit``: a pulse is read
        at the gain of its moment, so a drifting coupling leaves no offset, and an archive and a
        stream, judged pulse after pulse, read alike."""
        value, slope = features.half_bandwidth_reference, features.half_bandwidth_reference_slope
        learnt = getattr(self, "drive_gain_", None)
        if value is None or slope is None or learnt is None:
            return features
        now = np.asarray(self.reference_.median.get("drive_gain", learnt), complex)
        return dataclasses.replace(features, half_bandwidth_reference=value + np.real((now - learnt) * slope))

    def _stream(self, batch, features, p):
        raw = _take(features, p)
        one = self._at_followed_gain(raw)
        decisions = self._judge(batch.select(p), one)
        status, alarm = decisions.status[0], decisions.alarm[0]
        values = self._feature_dict(one)
        ok = status == "ok"
        relearn = np.array([rows is not None for rows in self.relearning_])
        if relearn.any():
            status = status.copy()
            alarm = alarm.copy()
            settling = getattr(self, "settling_", np.zeros(relearn.size, np.int64))
            provisional = self._provisional_alarm(one, relearn)
            coupled = self._coupling_alarm(one)
            # while the motor moves, only what no coupler move can do: a rise of SETTLE_SHIFT_HZ
            shifts = [shift[0] for _, shift in quench_evidence(one, self.reference_).values()]
            collapse = np.max(np.nan_to_num(np.stack(shifts), nan=-np.inf), axis=0) > TWO_PI * SETTLE_SHIFT_HZ
            for c in np.flatnonzero(relearn):
                alarm[c] = ok[c] and bool((provisional[c] if settling[c] == 0 else collapse[c]) or coupled[c])
                if settling[c] > 0:
                    settling[c] -= 1
                elif ok[c] and not alarm[c]:   # a pulse that alarms is not learnt from
                    row = {name: v[0, c] for name, v in values.items()}
                    if raw.half_bandwidth_reference_slope is not None:  # to be read at the new gain
                        row[_LEARNT_GAIN] = (raw.half_bandwidth_reference[0, c], raw.half_bandwidth_reference_slope[0, c])
                    self.relearning_[c].append(row)
                    if len(self.relearning_[c]) >= self.reference_pulses:
                        self._refit(c)
                status[c] = "reference" if ok[c] and not alarm[c] else status[c]
            decisions = Decisions(**{**decisions.__dict__, "status": status[None], "alarm": alarm[None]})
        self.since_alarm_ = np.where(alarm, 0, self.since_alarm_ + 1)
        fault = decisions.fault[0]
        coupling = np.isin(fault, COUPLING_FAULTS)
        accepted = ok & ~relearn & ~alarm & ((fault == "") | coupling) & (self.since_alarm_ > self.guard_pulses)
        if accepted.any():
            accepted &= explained(one, self.reference_, self.accept_sigmas)[0]
            if accepted.any():
                # a named coupling change is followed within some 20 pulses, a drift over memory_pulses
                rate = np.where(coupling, max(FAST_FOLLOW, 1.0 / self.memory_pulses), 1.0 / self.memory_pulses)
                self.reference_.follow(values, accepted, rate)
                self.updates_ += accepted
        return decisions

    def _provisional_alarm(self, features, relearn):
        """Alarms of the re-learning cavities against what they have collected so far (from
        ``PROVISIONAL_ROWS`` rows on; spreads at least ``PROVISIONAL_FLOOR`` times the usual
        floors, the estimate being young): a quench while a reference is re-learnt after a coupler
        move is not missed. Threshold evaluator only (the others are blind there, as before)."""
        out = np.zeros(relearn.size, bool)
        threshold = getattr(self.evaluator_, "threshold_", None)
        if threshold is None or getattr(self.evaluator_, "name", "") != "threshold":
            return out
        names = list(features.quench_features())
        for c in np.flatnonzero(relearn):
            rows = self.relearning_[c]
            if rows is None or len(rows) < PROVISIONAL_ROWS:
                continue
            values = features.quench_features()
            for name in names:
                column = np.array([row[name] for row in rows], float)
                median = np.nanmedian(column)
                spread = max(1.4826 * np.nanmedian(np.abs(column - median)), PROVISIONAL_FLOOR * MIN_SPREAD.get(name, 0.0))
                value = float(values[name][0, c])
                shift = value - median
                if name == "inverse_loaded_q":
                    shift = shift * np.pi * features.f0_hz
                if spread > 0 and np.isfinite(value) and (value - median) / spread > threshold \
                        and shift > TWO_PI * self.evaluator_.min_shift_hz_:
                    out[c] = True
                    break
        return out

    def _coupling_alarm(self, features):
        """While a cavity re-learns after a coupler move: the half bandwidth less the coupling's
        share of it, ``w12 - |g| / 2`` (``g = 2 w12ext`` for a calibrated forward: what is left is
        ``w0 / (2 Q0)``, which no coupler move changes and every quench raises), against the
        reference's (its own spread: the errors of ``w12`` and ``g`` largely cancel in it, 0.013 Hz
        against 0.05 Hz; floor 0.05 Hz), judged as the threshold evaluator judges a half bandwidth. A forward
        calibration that changes during a settling alarms too: it cannot be told from a quench
        there (a quench within the pulse also moves the fitted gain, its phase included), and an
        alarm then costs one back-off."""
        out = np.zeros(features.status.shape[1], bool)
        threshold = getattr(self.evaluator_, "threshold_", None)
        ref = self.reference_
        name = "intrinsic_half_bandwidth"
        if threshold is None or name not in ref.median:   # a reference saved before it was learnt
            return out
        with np.errstate(invalid="ignore"):
            shift = features.intrinsic_half_bandwidth[0] - ref.median[name]
            z = shift / ref.spread[name]
            out = (z > threshold) & (shift > TWO_PI * getattr(self.evaluator_, "min_shift_hz_", 0.0))
        return out

    def _refit(self, c):
        rows = self.relearning_[c]
        # the drive gain first: the last quarter at the reference's gain is learnt read at the new one
        for name in sorted(self.reference_.median, key=lambda n: n == "half_bandwidth_reference"):
            if name == "half_bandwidth_reference" and _LEARNT_GAIN in rows[0]:
                now, learnt = self.reference_.median["drive_gain"][c], self.drive_gain_[c]
                column = np.array([value + np.real((now - learnt) * slope) for value, slope in
                                   (row[_LEARNT_GAIN] for row in rows)])
            else:
                column = np.array([row[name] for row in rows])
            fresh = NominalReference.learn({name: column[:, None]}, np.ones((len(rows), 1), bool), MIN_SPREAD)
            self.reference_.median[name][c] = fresh.median[name][0]
            self.reference_.spread[name][c] = fresh.spread[name][0]
        self.reference_.count[c] = len(rows)
        self.relearning_[c] = None

    def _beam_unrecorded(self, features, alarm, status):
        """The usable cavities of pulses on which at least half of them (and two) alarm at
        once, their decay nominal: the signature of beam loading that nobody told the detector
        about (a quench is one cavity's, and its normal-conducting zone shows in the decay).
        Only for ``physics`` with the threshold rule: the other methods have no decay features."""
        ok = status == "ok"
        if features.method not in ("physics", "integral") or getattr(self.evaluator_, "name", "") != "threshold":
            return np.zeros(alarm.shape, bool)  # other methods have no decay evidence to tell them apart
        n_ok = ok.sum(axis=1)
        evidence = quench_evidence(features, self.reference_)
        threshold = self.evaluator_.threshold_
        decay_calm = np.ones(alarm.shape, bool)
        for name in DECAY_FEATURES:
            z = evidence[name][0]
            decay_calm &= ~(np.isfinite(z) & (z > threshold))
        count = (alarm & decay_calm).sum(axis=1)
        coincident = (n_ok >= 3) & (count >= 2) & (2 * count >= n_ok)
        return coincident[:, None] & ok

    def _check_fitted(self):
        if not hasattr(self, "reference_"):
            raise NotFittedError("this Detector is not fitted; call fit(batch) with the reference pulses first")

    def _decide(self, batch):
        return self._judge(batch, self._at_followed_gain(pulse_features(
            batch, self.method, calibration=self.calibration, cavity=self.cavity,
            drive_gain=getattr(self, "drive_gain_", None))))

    def _judge(self, batch, features):
        residuals = self._residuals(features)
        score, alarm = self.evaluator_.evaluate(features, residuals)
        fault = name_faults(features, self.reference_, batch.sample_time)
        coupling = np.isin(fault, COUPLING_FAULTS)
        gain_bound = {"integral": ("half_bandwidth_integral",),
                      "physics": ("intrinsic_half_bandwidth", "half_bandwidth_reference")}.get(features.method)
        if gain_bound is not None and coupling.any() and getattr(self.evaluator_, "name", "") == "threshold":
            # the integral half bandwidth and the last quarter at the reference's drive gain are
            # read at that gain, the intrinsic one less the pulse's: a named change of the
            # coupling (forward calibration, Qext) moves them; there the other features decide
            others = tuple(k for k in features.quench_features() if k not in gain_bound)
            other_score, other_alarm = self.evaluator_.evaluate(features, residuals, only=others)
            score = np.where(coupling, other_score, score)
            alarm = np.where(coupling, other_alarm, alarm)
        if self.discriminate:
            threshold = getattr(self.evaluator_, "threshold_", 0.0)
            alarm = alarm & ((fault == "") | (score > 2 * threshold))
        status = features.status.astype("<U9")
        is_reference = np.isin(batch.pulse_id, self.reference_ids_)[:, None] & (status == "ok")
        status[is_reference] = "reference"
        alarm = alarm & (status == "ok")
        if batch.beam_current is None:
            unrecorded = self._beam_unrecorded(features, alarm, status)
            if unrecorded.any():
                # the drive-side evidence carries the unknown beam: judge on the decay alone
                # (after the RF and the beam are off, as a loaded-Q detector does)
                decay_score, decay_alarm = self.evaluator_.evaluate(features, residuals, only=DECAY_FEATURES)
                fault = np.where(unrecorded, "beam-unrecorded", fault)
                score = np.where(unrecorded, decay_score, score)
                alarm = np.where(unrecorded, decay_alarm & (status == "ok"), alarm)
                marked = int(unrecorded.any(axis=1).sum())
                self.unrecorded_beam_pulses_ = getattr(self, "unrecorded_beam_pulses_", 0) + marked
        return Decisions(pulse_id=batch.pulse_id.copy(), cavities=batch.cavities, alarm=alarm, status=status,
                         score=np.where(status == "invalid", 0.0, score), residuals=residuals, fault=fault,
                         eigenvalue=features.eigenvalue, half_bandwidth=features.half_bandwidth,
                         detuning=features.detuning, loaded_q=features.loaded_q)


def _chunked_features(batch, method, calibration, chunk=32, cavity=None, drive_gain=None):
    from .features import PulseFeatures

    parts = [pulse_features(batch.select(slice(s, s + chunk)), method, calibration=calibration, cavity=cavity,
                            drive_gain=drive_gain) for s in range(0, batch.n_pulses, chunk)]
    if len(parts) == 1:
        return parts[0]
    fields = {name: None if getattr(parts[0], name) is None else np.concatenate([getattr(p, name) for p in parts])
              for name in PulseFeatures.__dataclass_fields__ if name not in ("method", "f0_hz")}
    return PulseFeatures(method=method, f0_hz=parts[0].f0_hz, **fields)


#: a re-learning row's last quarter at the gain learnt in fit and its slope (late_at_reference_gain)
_LEARNT_GAIN = "_late_at_learnt_gain"


def _take(features, p):
    """The features of pulse ``p`` alone (arrays shaped (1, n_cavities))."""
    from .features import PulseFeatures

    fields = {name: None if getattr(features, name) is None else getattr(features, name)[p:p + 1]
              for name in PulseFeatures.__dataclass_fields__ if name not in ("method", "f0_hz")}
    return PulseFeatures(method=features.method, f0_hz=features.f0_hz, **fields)


def _join(parts):
    first = parts[0]
    fields = {}
    for name in Decisions.__dataclass_fields__:
        if name == "cavities":
            fields[name] = first.cavities
        elif name == "residuals":
            fields[name] = {k: np.concatenate([p.residuals[k] for p in parts]) for k in first.residuals}
        else:
            fields[name] = np.concatenate([getattr(p, name) for p in parts])
    return Decisions(**fields)
