"""SOCC on a vector-sum station and the loaded-Q loop, in closed loop around a station model
written here through the public API (fields = share x set point, a quench above the limit)."""

import numpy as np
import pytest

from socc.control import LoadedQLoop, StationSOCC


class VectorSumModel:
    """n cavities on one vector-sum set point. Cavity c's field is ``share_c * S``, with
    ``share = gain * (Qext / Qext0) ** sensitivity`` normalised over the cavities in the vector
    sum. Above its limit a cavity heats: detected (alarm) on the pulse it exceeds it; a hard
    quench after ``runaway`` pulses in a row above 1.01 x its limit."""

    def __init__(self, limits, gain, rng, sensitivity=0.5, runaway=3):
        self.limits, self.gain = np.asarray(limits, float), np.asarray(gain, float)
        self.q = np.ones(self.limits.size)
        self.sensitivity, self.runaway, self.rng = sensitivity, runaway, rng
        self.in_service = np.ones(self.limits.size, bool)
        self.hot = np.zeros(self.limits.size, int)
        self.hard = 0

    def share(self):
        g = self.gain * self.q ** self.sensitivity
        return np.where(self.in_service, g / g[self.in_service].mean(), 0.0)

    def pulse(self, setpoint):
        field = self.share() * setpoint * (1 + 1e-4 * self.rng.standard_normal(self.limits.size))
        over = field > self.limits
        self.hot = np.where(field > 1.01 * self.limits, self.hot + 1, 0)
        self.hard += int(np.sum(self.hot >= self.runaway))
        return field, over & self.in_service


def _station(rng, n=8, error=0.05):
    limits = rng.uniform(22, 32, n)
    gain = limits * (1 + rng.uniform(-0.05, 0.05, n))        # the distribution follows the tested limits
    limiter = limits * (1 + rng.uniform(-error, error, n))
    return limits, gain, limiter


def _run(law, model, pulses, q_loop=None, invalid=None):
    history = []
    for k in range(pulses):
        setpoint = law.setpoint
        field, alarm = model.pulse(setpoint)
        valid = np.ones(model.limits.size, bool)
        if invalid is not None and invalid(k):
            valid[0] = False
        law.update(alarm, valid, field=field, in_service=model.in_service.copy(), setpoint=setpoint)
        if q_loop is not None:
            for move in q_loop.update(law, alarm):
                if move.made:
                    c = law.names.index(move.cavity)
                    model.q[c] = move.external_q_after / q_loop.nominal[c]
        history.append((setpoint, field, alarm))
    return history


def test_the_station_law_takes_the_weakest_cavity_to_its_limit_without_a_hard_quench():
    rng = np.random.default_rng(11)
    limits, gain, limiter = _station(rng)
    model = VectorSumModel(limits, gain, rng)
    share = model.share()
    law = StationSOCC(0.85 * np.min(limiter / share), limiter, share)
    history = _run(law, model, 3000)
    fields = np.array([f for _, f, _ in history[-500:]])
    ratio = fields.mean(axis=0) / limits
    assert model.hard == 0
    assert ratio.max() >= 0.97                          # the limiting cavity runs at its own limit
    assert np.all(fields.max(axis=0) <= 1.1 * limiter)  # no cavity above its hard maximum
    assert law.limiting == int(np.argmax(ratio))        # the law knows which cavity limits
    assert np.allclose(law.share, share, rtol=2e-3)     # and each cavity's share
    assert len(law.audit) <= 10_000 and law.audit[-1].limiting == law.names[law.limiting]


def test_safety_rise_limit_hold_on_an_unjudged_cavity_watchdog_and_hard_maximum():
    rng = np.random.default_rng(12)
    limits, gain, limiter = _station(rng)
    model = VectorSumModel(limits, gain, rng)
    share = model.share()
    law = StationSOCC(0.6 * np.min(limiter / share), limiter, share, max_rise=0.05, station_hard_max=25.0)
    history = _run(law, model, 400, invalid=lambda k: 100 <= k < 150)
    setpoints = np.array([s for s, _, _ in history])
    assert np.all(np.diff(setpoints) <= 0.05 + 1e-12)
    assert np.all(setpoints[101:151] == setpoints[101])   # C1 could not be judged: no rise
    assert setpoints.max() <= 25.0 + 1e-12                 # the station's own ceiling
    before = law.setpoint
    for _ in range(3):
        law.update(None, None)
    assert law.setpoint < before and law.state == "watchdog"
    with pytest.raises(TypeError, match="alarm must be 8 booleans"):
        law.update([0] * 8, np.ones(8, bool))


def test_a_cavity_leaving_the_vector_sum_lowers_the_set_point_so_no_field_rises():
    rng = np.random.default_rng(13)
    limits, gain, limiter = _station(rng)
    model = VectorSumModel(limits, gain, rng)
    law = StationSOCC(0.9 * np.min(limiter / model.share()), limiter, model.share())
    _run(law, model, 200)
    setpoint = law.setpoint
    field, alarm = model.pulse(setpoint)
    before = model.share() * setpoint
    # the cavity with the largest share trips after this pulse: the vector sum is the mean of the
    # others, so theirs would rise at the same set point
    model.in_service[int(np.argmax(model.share()))] = False
    law.update(alarm, np.ones(8, bool), field=field, in_service=model.in_service.copy(), setpoint=setpoint)
    left = [r for r in law.audit if "left the vector sum" in r.reason]
    assert left and left[-1].setpoint_after < setpoint
    after = model.share() * left[-1].setpoint_after
    assert np.all(after[model.in_service] <= before[model.in_service] * (1 + 1e-3))   # within the shares learnt
    assert np.max(model.share()[model.in_service] / (before[model.in_service] / setpoint)) > 1.01
    assert np.allclose(law.share, model.share(), rtol=2e-3)


def test_the_loaded_q_loop_flattens_the_margins_and_raises_the_station_where_qext_moves_the_field():
    rng = np.random.default_rng(14)
    limits = rng.uniform(22, 32, 8)
    gain = limits * (1 + rng.uniform(-0.12, 0.12, 8))    # a distribution that follows the limits poorly
    results = {}
    for mode in ("off", "advise", "on"):
        model = VectorSumModel(limits, gain, np.random.default_rng(1), sensitivity=0.5)
        share = model.share()
        law = StationSOCC(0.85 * np.min(limits / share), limits, share)
        loop = LoadedQLoop(np.full(8, 4.6e6), mode=mode, period=300, quiet_pulses=100)
        alarms_at = []
        history = _run(law, model, 5000, q_loop=loop)
        for k, (_, _, alarm) in enumerate(history):
            if alarm.any():
                alarms_at.append(k + 1)
        moves = [m for m in loop.audit if np.isfinite(m.external_q_after)]
        # never a proposal while a detection is active: none within quiet_pulses of an alarm
        for move in moves:
            assert not any(0 <= move.pulse - a < 100 for a in alarms_at)
        results[mode] = (np.mean([s for s, _, _ in history[-1000:]]), model, loop, moves)
    assert results["advise"][3] and not any(m.made for m in results["advise"][3])
    assert np.all(results["advise"][1].q == 1.0) and results["advise"][2].moves == 0
    s_off, s_on = results["off"][0], results["on"][0]
    model_on, loop_on = results["on"][1], results["on"][2]
    assert model_on.hard == 0 and results["off"][1].hard == 0
    assert s_on > 1.03 * s_off                                  # more of the station near its limits
    assert loop_on.moves > 0 and abs(loop_on.sensitivity - 0.5) < 0.1
    low, high = loop_on.bounds
    assert np.all(model_on.q * 4.6e6 >= low - 1) and np.all(model_on.q * 4.6e6 <= high + 1)


def test_the_loaded_q_loop_stands_still_where_qext_hardly_moves_the_flattop():
    rng = np.random.default_rng(15)
    limits = rng.uniform(22, 32, 8)
    gain = limits * (1 + rng.uniform(-0.12, 0.12, 8))
    model = VectorSumModel(limits, gain, rng, sensitivity=0.02)
    law = StationSOCC(0.85 * np.min(limits / model.share()), limits, model.share())
    loop = LoadedQLoop(np.full(8, 4.6e6), mode="on", period=300, quiet_pulses=100)
    _run(law, model, 4000, q_loop=loop)
    assert loop.sensitivity < loop.min_sensitivity and loop.standing_still
    assert any("standing still" in m.reason for m in loop.audit)
    assert loop.moves <= 8 * 2       # the first set of moves (or two) taught it
    assert model.hard == 0


def test_the_law_says_what_taking_a_cavity_out_of_the_vector_sum_would_give():
    limits = np.array([30.0, 30.0, 30.0, 12.0])     # one cavity far weaker than the distribution assumes
    gain = np.ones(4)
    law = StationSOCC(10.0, limits, gain / gain.mean())
    without = law.voltage_without()
    # all in: 4 x 12 MV/m; without the weak one: 3 x 30
    assert without[3] == pytest.approx(3 * 30.0 / (4 * 12.0))
    assert np.all(without[:3] == pytest.approx(3 * 12.0 / (4 * 12.0)))
