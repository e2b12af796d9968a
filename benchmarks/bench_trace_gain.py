"""Which drive gain should the detector's trace features use? The pulse's own or the reference's.

Run: python benchmarks/bench_trace_gain.py      (about 30 s)

A quench-ramp station (8 cavities x 800 pulses, seed 7002; the detector's 50-pulse reference).
For each feature: its robust spread over the reference pulses, the largest |z| on the nominal
pulses after it (z = (value - reference median) / spread, the reference held fixed, before the
detector's spread floors and smallest rises), and on the
incipient pulses (label 1: Q0 below 1e9) the median z and the share above 8 sigma (the
detector's threshold). The features at the reference's gain are the |V|^2-weighted means of the
inverse trace read at the median of the reference pulses' fitted drive gains (what
`Detector.traces` shows), over the RF pulse and over its last quarter.

Then abrupt onsets: closed-form pulses (constant drive, 141.5 Hz, 20 Hz detuning, noise 2e-3 of
24 MV/m) whose half bandwidth steps up by 2-20 Hz from 1000 or 1300 us to the end of the RF, judged
by the default detector and by one with ``late_at_reference_gain=True``.
"""

from __future__ import annotations

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

from socc import Truth, concatenate  # noqa: E402
from socc import PulseBatch  # noqa: E402
from socc.cavity import Station, simulate_cavity  # noqa: E402
from socc.cavity.scenarios import QuenchRamp, make_scenario, simulate  # noqa: E402
from socc.detect import Detector  # noqa: E402
from socc.detect.features import pulse_features  # noqa: E402
from socc.sysid import identify  # noqa: E402

REFERENCE = 50


def main():
    rng = np.random.default_rng(7002)
    config, _ = make_scenario("quench-ramp", 8, rng)
    parts = list(simulate(QuenchRamp(config, rng), Station(config, rng), 800, chunk=64))
    batch, truth = concatenate([p[0] for p in parts]), Truth.concatenate([p[1] for p in parts])
    own = pulse_features(batch, "physics")
    reference_gain = own.drive_gain[:REFERENCE]
    gain = np.nanmedian(reference_gain.real, 0) + 1j * np.nanmedian(reference_gain.imag, 0)
    at_reference = identify(batch, "inverse", fits=False, drive_gain=gain[None])
    features = {
        "half bandwidth, own gain (physics)": own.half_bandwidth,
        "half bandwidth of the last quarter, own gain (physics)": own.half_bandwidth_late,
        "intrinsic half bandwidth w12 - \\|g\\|/2, own gain (physics)": own.intrinsic_half_bandwidth,
        "half bandwidth at the reference's gain": at_reference.half_bandwidth,
        "half bandwidth of the last quarter at the reference's gain": at_reference.extra["half_bandwidth_late"],
    }
    label = truth.label[REFERENCE:]
    lines = ["## Trace features: the pulse's drive gain or the reference's (`benchmarks/bench_trace_gain.py`)", "",
             f"Quench-ramp station, 8 cavities x {batch.n_pulses - REFERENCE} pulses after a {REFERENCE}-pulse "
             f"reference ({int((label == 0).sum()):,} nominal cavity-pulses, {int((label == 1).sum())} incipient).", "",
             "| feature | spread | largest nominal \\|z\\| | incipient: median z | incipient above 8 sigma |",
             "| --- | ---: | ---: | ---: | ---: |"]
    for name, values in features.items():
        median = np.nanmedian(values[:REFERENCE], 0)
        spread = 1.4826 * np.nanmedian(np.abs(values[:REFERENCE] - median), 0)
        z = ((values - median) / spread)[REFERENCE:]
        nominal, incipient = z[label == 0], z[label == 1]
        lines.append(f"| {name} | {np.median(spread) / (2 * np.pi):.3f} Hz | {np.nanmax(np.abs(nominal)):.1f} | "
                     f"{np.nanmedian(incipient):.1f} | {np.mean(incipient > 8):.0%} |")
    lines += ["", "On a gradual ramp the reference's gain lowers the noise of the whole-pulse mean but not its "
                  "separation of incipient pulses; the intrinsic half bandwidth (own gain) separates them best, and at a "
                  "gain fixed between pulses a Qext drift or a forward-calibration change moves the fill and the decay of "
                  "every pulse (docs/methods.md). An abrupt onset is another matter:", ""]
    lines += abrupt_onsets()
    write_section("bench_trace_gain", "\n".join(lines))


def _pulses(w12, rng, n_pulses, first_id=0):
    drive = np.r_[np.zeros(20), np.full(750, 24.0), np.full(650, 12.0), np.zeros(400)] + 0j
    forward = np.broadcast_to(drive, (n_pulses, 2, drive.size)).copy()
    probe = simulate_cavity(forward, w12, 2 * np.pi * 20.0, 2 * np.pi * 141.0, 1e-6)
    probe = probe + 2e-3 * (rng.standard_normal(probe.shape) + 1j * rng.standard_normal(probe.shape))
    return PulseBatch(forward, probe, sample_rate_hz=1e6, pulse_id=first_id + np.arange(n_pulses))


def abrupt_onsets():
    nominal = 2 * np.pi * 141.5
    rng = np.random.default_rng(9)
    reference = _pulses(nominal, rng, 30)
    default = Detector(reference_pulses=30, calibration=False).fit(reference)
    late = Detector(reference_pulses=30, calibration=False, late_at_reference_gain=True).fit(reference)
    out = ["| step of the half bandwidth | from | alarmed, default | alarmed, `late_at_reference_gain=True` | "
           "fault named by the default |", "| ---: | ---: | ---: | ---: | --- |"]
    for rise, onset in ((20, 1000), (5, 1000), (2, 1000), (20, 1300), (5, 1300), (2, 1300), (0, 1300)):
        w12 = np.full((8, 2, 1820), nominal)
        w12[..., onset:1420] += 2 * np.pi * rise
        pulses = _pulses(w12, rng, 8, first_id=100)
        before, after = default.decide(pulses), late.decide(pulses)
        names = sorted(set(before.fault.ravel()) - {""})
        out.append(f"| {rise} Hz | {onset} us | {int(before.alarm.sum())} / {before.alarm.size} | "
                   f"{int(after.alarm.sum())} / {after.alarm.size} | {', '.join(names) or '-'} |")
    out += ["", "With the gain held at the one learnt in `fit`, the option raised 22 false alarms in 55,949 nominal "
                "cavity-pulses on the coupler archive of `bench_beam.py` (one klystron, Qext drifting, events given; the "
                "default: 0), all beside a neighbour's hard quench; read at the gain the reference has reached, as it is "
                "now, 0 (docs/methods.md). It stays an option until `bench_beam.py` has run with it."]
    return out


if __name__ == "__main__":
    main()
