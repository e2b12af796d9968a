"""Detection with beam: the beam current as a known input, an unrecorded beam said, Qext events."""

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.cavity import Station
from socc.cavity.couplers import CouplerParameters
from socc.cavity.scenarios import QuenchRamp, make_scenario, records_to_batch
from socc.detect import Detector, artificial_quench
from socc.detect.features import beam_inputs
from socc.detect.scoring import score_decisions
from socc.errors import UnrecordedBeamWarning
from socc.sysid import identify, physics_fit
from socc.truth import Truth


def test_the_beam_scenario_switches_beam_and_charge(beamy):
    batch, truth = beamy
    assert batch.has_beam and truth.beam_ma[:60].max() == 0
    levels = np.unique(np.round(truth.beam_ma, 6))
    assert (truth.beam_ma > 0).sum() > 100 and levels.size >= 3   # off and two charges at least
    assert_allclose(batch.beam_current.max(axis=1), truth.beam_ma)


def test_physics_fit_with_the_beam_current_is_unbiased(beamy):
    batch, truth = beamy
    on = truth.beam_ma > 2.0
    current, gain = beam_inputs(batch)
    known = physics_fit(batch.probe[on], batch.forward[on], batch.sample_time, beam=current[on], beam_gain=gain[on])
    blind = physics_fit(batch.probe[on], batch.forward[on], batch.sample_time)
    true_w12 = 2 * np.pi * truth.half_bandwidth_hz[on]
    # within the estimator's own spread (about 0.3 rad/s), against tens of rad/s without the beam
    assert np.abs(np.median(known["half_bandwidth"] - true_w12)) < 0.3
    assert np.median(blind["half_bandwidth"] - true_w12) > 20


def test_with_the_beam_current_no_alarm_with_or_without_beam(beamy):
    batch, truth = beamy
    decisions = Detector().fit(batch).update(batch)
    assert not decisions.alarm.any()
    assert np.all(decisions.status[60:] == "ok")


def test_an_unrecorded_beam_is_said_never_a_storm_of_alarms(beamy):
    batch, truth = beamy
    blind = batch.replace(beam_current=None)
    detector = Detector().fit(blind)
    with pytest.warns(UnrecordedBeamWarning, match="no beam current"):
        decisions = detector.update(blind)
    assert not decisions.alarm.any()
    marked = decisions.fault == "beam-unrecorded"
    assert marked.any() and np.all(decisions.status[marked] == "ok")   # judged, on the decay alone
    assert np.all(truth.beam_ma[marked.any(axis=1)] > 0)           # only pulses that had beam
    assert detector.unrecorded_beam_pulses_ == int(marked.any(axis=1).sum())


def test_a_quench_under_an_unrecorded_beam_is_still_seen_on_the_decay(beamy):
    batch, truth = beamy
    blind = batch.replace(beam_current=None)
    detector = Detector().fit(blind)
    on = np.flatnonzero(truth.beam_ma > 1.0)[:8]
    quenched = artificial_quench(batch.select(on), 2)          # every cavity; keep cavity 2's only
    probe, forward = blind.select(on).probe.copy(), blind.select(on).forward.copy()
    probe[:, 2], forward[:, 2] = quenched.probe[:, 2], quenched.forward[:, 2]
    with pytest.warns(UnrecordedBeamWarning):
        decisions = detector.decide(blind.select(on).replace(probe=probe, forward=forward))
    assert np.all(decisions.fault == "beam-unrecorded")
    assert decisions.alarm[:, 2].all() and not np.delete(decisions.alarm, 2, axis=1).any()


def test_a_quench_under_beam_is_still_seen(beamy):
    batch, truth = beamy
    detector = Detector().fit(batch)
    on = np.flatnonzero(truth.beam_ma > 1.0)[:8]
    quenched = artificial_quench(batch.select(on), 2)
    assert quenched.has_beam
    assert detector.decide(quenched).alarm.all()


def first_order_pulses(current_ma, n_pulses=4, dw=2 * np.pi * 5, rng=None):
    """Pulses of an exact first-order cavity ``dV/dt = lambda V + g F - h I`` (ZOH at 1 MHz) with
    ``h = k_b u`` along its own field, as the archive contract has it (beam on crest)."""
    from socc.sysid.physics import beam_constant

    rng = np.random.default_rng(5) if rng is None else rng
    n, fill, flat = 1800, 700, 1350
    lam, g, ts = -2 * np.pi * 141 + 1j * dw, 2 * 2 * np.pi * 141 * 0.998, 1e-6
    forward = np.zeros(n, complex)
    forward[:fill] = 23.0 / (2 * (1 - np.exp(lam.real * fill * ts)))
    forward[fill:flat] = 23.0 / 2 * (1 + beam_constant() * current_ma / (g * 23.0 / 2))
    current = np.zeros(n)
    current[fill + 30:flat - 20] = current_ma
    p, q = np.exp(lam * ts), (np.exp(lam * ts) - 1) / lam
    h = beam_constant() + 0j
    for _ in range(3):   # h along the field the beam meets (converges in two passes)
        v = np.zeros(n, complex)
        for k in range(n - 1):
            v[k + 1] = p * v[k] + q * (g * forward[k] - h * current[k])
        h = beam_constant() * np.sum(v * current) / abs(np.sum(v * current)) if current_ma else h
    noise = lambda: 1e-5 * (rng.normal(size=(n_pulses, 1, n)) + 1j * rng.normal(size=(n_pulses, 1, n)))
    from socc import PulseBatch

    return PulseBatch(forward + noise(), v + noise(), sample_rate_hz=1e6,
                      beam_current=np.repeat(current[None], n_pulses, axis=0)), lam


def test_subspace_takes_the_beam_as_a_known_input():
    batch, lam = first_order_pulses(5.0)
    beam_free = first_order_pulses(0.0)[0]
    # the beam-free forward gives the beam-free model (block averaging short against the bunch train)
    known = identify(batch, "subspace", fits=False, decimation=4)
    nominal = identify(beam_free, "subspace", fits=False, decimation=4)
    blind = identify(batch.replace(beam_current=None), "subspace", fits=False, decimation=4)
    assert_allclose(known.half_bandwidth, -lam.real, atol=0.5)
    assert_allclose(nominal.half_bandwidth, -lam.real, atol=0.5)
    assert np.all(np.abs(blind.half_bandwidth + lam.real) > 100)
    # at the default 32 us blocks the averaging of the beam's steps biases it, less than no beam
    known, blind = (identify(b, "subspace", fits=False) for b in (batch, batch.replace(beam_current=None)))
    nominal = identify(beam_free, "subspace", fits=False)
    error = lambda r: np.median(np.abs(r.half_bandwidth - nominal.half_bandwidth))
    assert error(known) < 0.5 * error(blind)


def test_physics_and_inverse_are_exact_on_a_beam_loaded_first_order_cavity():
    batch, lam = first_order_pulses(5.0)
    for method in ("physics", "inverse"):
        result = identify(batch, method, fits=False)
        assert_allclose(result.half_bandwidth, -lam.real, atol=0.05)
        assert_allclose(result.detuning, lam.imag, atol=0.5)


def qext_station(seed=3, n_pulses=700, step_at=300):
    rng = np.random.default_rng(seed)
    config, scenario = make_scenario("nominal", 3, rng, couplers=CouplerParameters(drift_per_hour=0.01))
    station = Station(config, rng)
    records = []
    for i in range(n_pulses):
        if i == step_at:
            station.couplers.move(1, station.couplers.target[1] / 1.05)   # 5 % down: a wider bandwidth
        records.append(station.step(scenario.plan(i)[0]))
    return records_to_batch(records, config), [(step_at, config.names[1], "qext-move")]


@pytest.mark.parametrize("method", ["physics", "loaded-q"])
def test_a_logged_coupler_move_is_relearnt_an_unlogged_one_alarms(method):
    batch, events = qext_station()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        logged = Detector(method).fit(batch).update(batch, events=events)
    unlogged = Detector(method).fit(batch).update(batch)
    assert not logged.alarm.any()
    assert np.all(logged.status[300:300 + 30 + 50, 1] == "reference")      # settling, then re-learning
    assert unlogged.alarm[:, 1].sum() > 200 and not unlogged.alarm[:, [0, 2]].any()
    if method == "physics":
        assert (unlogged.fault[:, 1] == "qext-change").sum() > 200           # and named for what it is


def test_the_reference_follows_a_coupler_warming_and_still_sees_the_next_quench_early():
    """A coupler warming to a higher Qext narrows the bandwidth far beyond the acceptance gate;
    the reference follows it all the way (a quench only ever widens it), so the quench ramp that
    starts after the drift is still seen before the field collapses."""
    rng = np.random.default_rng(11)
    config, _ = make_scenario("quench-ramp", 3, rng, couplers=CouplerParameters(drift_per_hour=0.6))
    scenario = QuenchRamp(config, rng, ramping_fraction=0.34, hold_pulses=900)
    station = Station(config, rng)
    records = []
    for i in range(1500):
        records.append(station.step(scenario.plan(i)[0]))
        scenario.observe(records[-1])
    batch, truth = records_to_batch(records, config), Truth.from_records(records, config.quench_limit)
    detector = Detector().fit(batch.select(slice(0, 50)))
    start = detector.reference_.median["half_bandwidth"].copy()
    decisions = detector.update(batch.select(slice(50, None)))
    drift = (truth.half_bandwidth_hz[850] - truth.half_bandwidth_hz[0]) * 2 * np.pi
    assert np.all(drift < -8 * detector.reference_.spread["half_bandwidth"])   # far past a 3-sigma gate
    moved = detector.reference_.median["half_bandwidth"] - start
    assert np.all(moved < 0.5 * drift)                                          # followed
    score = score_decisions(truth.label[50:], decisions.alarm)
    assert score.false_alarms == 0
    assert score.quench_events >= 1 and score.detected_early == score.quench_events, score.events


def _quenched_during_move(hits):
    """``qext_station()`` with artificial quenches ``(pulses, stage)`` on cavity C2.M1."""
    batch, events = qext_station()
    probe, forward = batch.probe.copy(), batch.forward.copy()
    for pulses, stage in hits:
        hit = artificial_quench(batch.select(pulses), stage)
        probe[pulses, 1], forward[pulses, 1] = hit.probe[:, 1], hit.forward[:, 1]
    return batch, batch.replace(probe=probe, forward=forward), events


def test_a_quench_while_a_moved_coupler_is_relearnt_is_not_missed():
    """After a logged move the cavity is re-learnt; meanwhile a hard quench while the motor moves
    (a rise no move can make) and a soft one once a few new rows are in still alarm, and neither
    enters the new reference."""
    batch, quenched, events = _quenched_during_move(((slice(310, 312), 3), (slice(345, 347), 2)))
    detector = Detector().fit(quenched)
    decisions = detector.update(quenched, events=events)
    assert decisions.alarm[310:312, 1].all() and decisions.alarm[345:347, 1].all()
    assert not np.delete(decisions.alarm[:, 1], [310, 311, 345, 346]).any()
    assert not decisions.alarm[:, [0, 2]].any()
    clean = Detector().fit(batch)
    clean.update(batch, events=events)
    for name in ("half_bandwidth", "half_bandwidth_decay"):
        assert abs(detector.reference_.median[name][1] - clean.reference_.median[name][1]) \
            < clean.reference_.spread[name][1]


def test_a_soft_quench_while_the_coupler_motor_still_moves_is_seen_on_the_coupling_corrected_bandwidth():
    """While the motor settles, the half bandwidth less the coupling's share of it (w12 - |g|/2 =
    w0 / 2 Q0) is what no coupler move changes: soft quenches there alarm (before, only a rise of
    20 Hz, a hard quench, did)."""
    _, quenched, events = _quenched_during_move(((slice(312, 314), 2), (slice(322, 324), 2)))
    decisions = Detector("physics").fit(quenched).update(quenched, events=events)
    assert decisions.alarm[312:314, 1].all()              # in the motor's settling (300-330)
    assert decisions.alarm[322:324, 1].all()
    assert not np.delete(decisions.alarm[:, 1], [312, 313, 322, 323]).any()
    assert not decisions.alarm[:, [0, 2]].any()


def test_a_q0_drop_below_the_half_bandwidths_resolution_alarms_on_the_intrinsic_half_bandwidth():
    """Q0 of one cavity falls from ~1e10 to 1e9 for ten pulses: w0/(2 Q0) rises by ~0.6 Hz, below
    the smallest alarming rise of the half bandwidth (1 Hz, and 8 of its 0.15 Hz floors), but
    the intrinsic half bandwidth w12 - |g|/2, some ten times quieter, sees it on every pulse."""
    rng = np.random.default_rng(5)
    config, scenario = make_scenario("nominal", 3, rng)
    station = Station(config, rng)
    nominal_q0 = config.intrinsic_q[1]
    records = []
    for i in range(400):
        config.intrinsic_q[1] = 1e9 if 300 <= i < 310 else nominal_q0
        records.append(station.step(scenario.plan(i)[0]))
    batch = records_to_batch(records, config)
    detector = Detector().fit(batch)
    decisions = detector.update(batch)
    rise_hz = 1.3e9 / 2 * (1 / 1e9 - 1 / nominal_q0)
    assert 0.5 < rise_hz < 0.7
    w12_rise = (decisions.half_bandwidth[300:310, 1] - detector.reference_.median["half_bandwidth"][1]) / (2 * np.pi)
    assert np.all(w12_rise < 1.0)                        # the half bandwidth alone could not alarm
    assert decisions.alarm[300:310, 1].all()
    assert not np.delete(decisions.alarm[:, 1], range(300, 310)).any() and not decisions.alarm[:, [0, 2]].any()
