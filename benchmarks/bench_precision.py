"""Per-pulse precision of the half-bandwidth and detuning estimators, peers in the same run.

Run: python benchmarks/bench_precision.py      (seconds)

The setting of issue 17: 8 cavities, 50 reference pulses then 40 measured ones, probe and forward
noise 1e-3 of full scale, static detuning up to 40 Hz and 3 Hz rms microphonics, Lorentz force
on (socc's station; seed 8601). Spread: the standard deviation over the 40 pulses of each
cavity's estimate minus its truth, averaged over the cavities; bias: the mean of estimate minus
truth (the truth is the pulse's mean half bandwidth over its RF-on samples; for the detuning,
socc's estimators give the power-weighted mean and the truth the plain mean, so only the spread
compares). One core. `integral` uses the reference's drive gain (median of the physics fit's over
the 50 reference pulses). llrflibs (PSI) `half_bw_decay` fits the decay only. The Luenberger
observers (socc's `observer_traces` and the paper's own code, `peers/srf_luenberger_observer.py`,
MIT, run verbatim in pure Python) get the reference's drive gain (`w12ext = |g| / 2`, the
forward rotated by its phase) and give the mean of their trace over the flattop.
"""

from __future__ import annotations

import time

from _report import single_thread, write_section

single_thread()

import numpy as np  # noqa: E402

from socc.cavity import Station, StationConfig  # noqa: E402
from socc.cavity.scenarios import records_to_batch  # noqa: E402
from socc.sysid import identify, integral_fit, observer_traces, physics_fit  # noqa: E402


def _rate(function, count, repeat=5):
    function()
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return count / best


def _luenberger_peer(p, f, ts, gain, flat):
    """The paper's observer on every waveform (the same drive gain): flattop means, seconds."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent / "peers"))
    from srf_luenberger_observer import luenberger_observer

    ext_hz = np.abs(gain) / 2 / (2 * np.pi)
    rotate = np.exp(1j * np.angle(gain))
    out_w, out_d = np.empty(p.shape[:2]), np.empty(p.shape[:2])
    start = time.perf_counter()
    for i in range(p.shape[0]):
        for c in range(p.shape[1]):
            forward = f[i, c] * rotate[c]
            x = luenberger_observer(np.stack([p[i, c].real, p[i, c].imag], -1),
                                    np.stack([forward.real, forward.imag], -1), ext_hz[c], 0.0, 1.0 / ts, 10e3, 1.0)
            # their columns: excess half bandwidth and detuning (w_RF - w_cavity), Hz
            out_w[i, c] = 2 * np.pi * (ext_hz[c] + x[flat, 2].mean())
            out_d[i, c] = -2 * np.pi * x[flat, 3].mean()
    return (out_w, out_d), time.perf_counter() - start


def main():
    rng = np.random.default_rng(8601)
    config = StationConfig.tesla(8, rng, tuner_offset_hz=40.0, microphonics_hz=3.0, probe_noise=1e-3,
                                 forward_noise=1e-3, reflected_noise=1e-3)
    station = Station(config, rng)
    records = [station.step(0.85 * config.quench_limit) for _ in range(90)]
    batch = records_to_batch(records, config)
    truth_w = np.stack([r.half_bandwidth_hz for r in records])
    truth_d = np.stack([r.detuning_hz for r in records])
    ts = batch.sample_time
    ref = physics_fit(batch.probe[:50], batch.forward[:50], ts)
    gain = np.median(ref["drive_gain"].real, 0) + 1j * np.median(ref["drive_gain"].imag, 0)
    p, f = batch.probe[50:], batch.forward[50:]
    tw, td = truth_w[50:], truth_d[50:]
    n = p.shape[0] * p.shape[1]
    rows = []

    def row(name, w12, dw, rate):
        e = w12 / (2 * np.pi) - tw
        spread = float(np.mean(np.std(e, axis=0)))
        bias = float(np.mean(e))
        d = "" if dw is None else f"{float(np.mean(np.std(dw / (2 * np.pi) - td, axis=0))):.3f} Hz"
        rows.append(f"| {name} | {spread:.4f} Hz | {bias:+.4f} Hz | {d} | {rate:,.0f} |")

    fit = physics_fit(p, f, ts)
    row("socc `physics` (window least squares, own drive gain)", fit["half_bandwidth"], fit["detuning"],
        _rate(lambda: physics_fit(p, f, ts), n))
    sub = batch.select(slice(50, None))
    inv = identify(sub, "inverse", fits=False)
    row("socc `inverse` (trace means, own drive gain)", inv.half_bandwidth, inv.detuning,
        _rate(lambda: identify(sub, "inverse", fits=False), n, repeat=3))
    at_reference = identify(sub, "inverse", fits=False, drive_gain=gain[None])
    row("socc `inverse` at the reference's drive gain (the level of `Detector.traces`)", at_reference.half_bandwidth,
        at_reference.detuning, _rate(lambda: identify(sub, "inverse", fits=False, drive_gain=gain[None]), n, repeat=3))
    out = integral_fit(p, f, ts, gain[None])
    row("socc `integral_fit` (energy balance in integral form, reference drive gain)", out["half_bandwidth"],
        out["detuning"], _rate(lambda: integral_fit(p, f, ts, gain[None]), n))
    t = config.timing
    flat = slice(t.fill_end, t.flattop_end)
    ext = np.abs(gain)[None] / 2

    def observer():
        w, d = observer_traces(p, f, ts, ext, drive_gain=gain[None])
        return w[..., flat].mean(-1), d[..., flat].mean(-1)

    w_obs, d_obs = observer()
    row("socc `observer_traces` (Luenberger observer, 10 kHz, flattop mean)", w_obs, d_obs, _rate(observer, n))
    peer = _luenberger_peer(p, f, ts, gain, flat)
    if peer is not None:
        (w_peer, d_peer), seconds = peer
        row("Richter et al. `luenberger_observer` (their code, pure Python; same gain, flattop mean)", w_peer, d_peer,
            n / seconds)
    try:
        from llrflibs.rf_sysid import half_bw_decay
    except ImportError:
        half_bw_decay = None
    if half_bw_decay is not None:
        decay = (t.flattop_end + 5, batch.n_samples - 5)
        amp = np.abs(p)

        def decay_fit():
            return np.array([[half_bw_decay(amp[i, c], decay[0], decay[1], ts)[1] for c in range(p.shape[1])]
                             for i in range(p.shape[0])])

        row("llrflibs `half_bw_decay` (decay only)", decay_fit(), None, _rate(decay_fit, n, repeat=1))
    lines = ["## Precision of the estimators (`benchmarks/bench_precision.py`)", "",
             "8 cavities x 40 pulses after a 50-pulse reference, probe and forward noise 1e-3 of full scale, static "
             "detuning to 40 Hz, 3 Hz rms microphonics, Lorentz force on; one core.", "",
             "| estimator | f12 spread per pulse | f12 bias | detuning spread | cavity-pulses/s |",
             "| --- | ---: | ---: | ---: | ---: |", *rows, "",
             "Targets (issue 17): spread <= 0.05 Hz, |bias| <= 0.1 Hz, detuning spread <= 0.2 Hz, >= 20,000 "
             "cavity-pulses/s on one core."]
    write_section("bench_precision", "\n".join(lines))


if __name__ == "__main__":
    main()
