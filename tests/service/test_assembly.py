"""PulseAssembler: any arrival order, missing channels, duplicates, gaps, restarts (pure)."""

import numpy as np

from socc.service.assembly import STATION, PulseAssembler

PARTS = [("probe", 0), ("probe", 1), ("forward", 0), ("forward", 1)]


def _parts(n_cavities):
    return [(name, part, c) for c in range(n_cavities) for name, part in PARTS]


def _send(assembler, pulse_id, keys, now, length=8):
    ready = []
    for name, part, cavity in keys:
        ready += assembler.add(name, part, cavity, pulse_id, 1.7e9 + pulse_id / 10, np.full(length, pulse_id), now)
    return ready


def test_a_pulse_is_handed_on_when_its_last_part_arrives_in_any_order(rng):
    assembler = PulseAssembler(3, PARTS)
    keys = _parts(3)
    order = rng.permutation(len(keys))
    ready = _send(assembler, 7, [keys[i] for i in order[:-1]], 0.0)
    assert ready == []
    ready = _send(assembler, 7, [keys[order[-1]]], 0.01)
    assert len(ready) == 1 and ready[0].complete and ready[0].pulse_id == 7
    assert ready[0].last_arrival == 0.01 and np.array_equal(ready[0].parts[("forward", 1, 2)], np.full(8, 7))


def test_a_late_channel_makes_its_cavity_missing_after_the_timeout_never_a_stall():
    assembler = PulseAssembler(3, PARTS, timeout_s=0.05)
    keys = [k for k in _parts(3) if k != ("probe", 1, 1)]
    assert _send(assembler, 1, keys, 0.0) == []
    assert assembler.poll(0.04) == []
    ready = assembler.poll(0.06)
    assert len(ready) == 1 and list(ready[0].present) == [True, False, True]
    assert assembler.pending == 0


def test_a_newer_complete_pulse_hands_on_an_older_incomplete_one_first():
    assembler = PulseAssembler(2, PARTS, timeout_s=10.0)
    _send(assembler, 1, _parts(2)[:-1], 0.0)
    ready = _send(assembler, 2, _parts(2), 0.1)
    assert [p.pulse_id for p in ready] == [1, 2]
    assert not ready[0].complete and ready[1].complete


def test_duplicates_late_parts_and_gaps_are_counted_not_mixed():
    assembler = PulseAssembler(1, PARTS)
    _send(assembler, 5, _parts(1)[:2], 0.0)
    _send(assembler, 5, _parts(1)[:1], 0.0)  # the same part again
    assert assembler.duplicates == 1
    ready = _send(assembler, 5, _parts(1)[2:], 0.0)
    assert len(ready) == 1 and ready[0].complete
    assert _send(assembler, 5, _parts(1)[:1], 0.1) == []  # a part of a pulse already handed on
    assert assembler.late == 1
    ready = _send(assembler, 9, _parts(1), 0.2)  # 6..8 were lost on the way: a gap, no stall
    assert [p.pulse_id for p in ready] == [9]


def test_a_restarted_pulse_counter_starts_a_fresh_assembly():
    assembler = PulseAssembler(1, PARTS)
    _send(assembler, 5000, _parts(1), 0.0)
    ready = _send(assembler, 1, _parts(1), 1.0)
    assert [p.pulse_id for p in ready] == [1] and assembler.resets == 1


def test_pending_pulses_are_bounded():
    assembler = PulseAssembler(1, PARTS, timeout_s=100.0, max_pending=3)
    handed = []
    for pulse_id in range(10):
        handed += _send(assembler, pulse_id, _parts(1)[:1], float(pulse_id))
    assert assembler.pending <= 3 and [p.pulse_id for p in handed] == list(range(len(handed)))
    assert all(not p.complete for p in handed) and assembler.empty == len(handed)


def test_waveforms_of_different_lengths_make_the_cavity_missing():
    assembler = PulseAssembler(1, PARTS, timeout_s=0.01)
    keys = _parts(1)
    _send(assembler, 1, keys[:3], 0.0)
    _send(assembler, 1, keys[3:], 0.0, length=9)
    ready = assembler.poll(1.0)
    assert len(ready) == 1 and not ready[0].present[0]


def test_a_station_part_is_required_when_the_station_has_it():
    assembler = PulseAssembler(1, PARTS, station_parts=("beam_current",), timeout_s=0.01)
    assert _send(assembler, 1, _parts(1), 0.0) == []
    ready = assembler.add("beam_current", 0, STATION, 1, 1.7e9, np.zeros(8), 0.0)
    assert len(ready) == 1 and ready[0].complete and "beam_current" in ready[0].station_parts
