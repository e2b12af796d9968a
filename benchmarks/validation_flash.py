"""Every identification method on the real FLASH pulses; writes docs/validation.md.

Run: python benchmarks/validation_flash.py   (needs ../shared/data)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from socc import PulseBatch
from socc.sysid import identify, inverse_traces, rf_windows

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "flash2008"
DOC = Path(__file__).resolve().parents[1] / "docs" / "validation.md"


def decay_half_bandwidth(probe, forward, ts):
    amplitude = np.abs(forward) / np.abs(forward).max(-1, keepdims=True)
    _, decay = rf_windows(amplitude.mean(0))
    decay &= np.cumsum(decay) > 10
    v0, v1 = probe[:, :-1], probe[:, 1:]
    mask = decay[1:] & decay[:-1]
    z = np.sum(mask * np.conj(v0) * v1, -1) / np.sum(mask * np.abs(v0) ** 2, -1)
    lam = np.log(z) / ts
    return -lam.real / (2 * np.pi), lam.imag / (2 * np.pi)


def _deviations(estimate, reference, residual, peak_forward):
    off = np.flatnonzero(np.abs(estimate - reference) > 8)
    if off.size == 0:
        return "Every cavity's `physics` estimate is within 8 Hz of its decay fit."
    items = ", ".join(f"C{i + 1} ({estimate[i] - reference[i]:+.0f} Hz; residual {residual[i]:.0%}, "
                      f"peak forward {peak_forward[i]:.2f} in file units)" for i in off)
    return (f"`physics` leaves the decay's value by more than 8 Hz for {items}: channels whose measured "
            "forward/reflected signals cannot be combined into the probe (large residual) or are tiny. "
            "The decay fit needs no forward signal and stays right; the in-pulse estimators are only as "
            "good as the forward calibration.")


def calibrated_forward(result, forward, reflected):
    """The forward signal identify() used: calibrated where it decided to."""
    needed, calibration = result.extra["calibration"]
    out = forward.copy()
    out[needed[0]] = calibration.apply(forward[needed[0]], reflected[needed[0]])[0]
    return out


def _llrflibs_pulse(probe, forward, ts, decay_hz):
    """PSI's llrflibs ``cav_par_pulse`` (the LLRF Book's direct solution of the cavity equation)
    on the same calibrated signals, the median of its trace over samples 150-1250; None if
    llrflibs is not installed (the ``bench`` extra)."""
    try:
        from llrflibs.rf_sysid import cav_par_pulse
    except ImportError:
        return None
    out = []
    for c in range(probe.shape[0]):
        ok, half, _ = cav_par_pulse(probe[c], forward[c], 2 * np.pi * decay_hz[c], ts)
        out.append(np.median(half[150:1250]) / (2 * np.pi) if ok else np.nan)
    return np.array(out)


def main():
    data = np.load(DATA / "flash2008_8cav_pulse.npz")
    probe, forward, reflected = data["Vc"].T, data["Vfor"].T, data["Vref"].T
    ts = 1.0 / float(data["fs"])
    batch = PulseBatch(forward[None], probe[None], reflected=reflected[None], sample_rate_hz=float(data["fs"]))
    decay_w12, decay_dw = decay_half_bandwidth(probe, forward, ts)
    results = {m: identify(batch, m) for m in ("physics", "inverse", "greybox", "subspace")}
    raw = identify(batch, "physics", calibration=False)
    # the sequential (linear) calibration alone, as socc had it before the stored-energy fit
    from socc.sysid import calibrate

    amplitude = np.abs(forward) / np.abs(forward).max(-1, keepdims=True)
    on, decay = rf_windows(amplitude.mean(0, keepdims=True))
    linear = calibrate(probe, forward, reflected, ts, rf_mask=(on, decay), method="linear")
    linear_batch = PulseBatch(linear.apply(forward, reflected)[0][None], probe[None], sample_rate_hz=float(data["fs"]))
    before = identify(linear_batch, "physics", calibration=False)
    needed, calibration = results["physics"].extra["calibration"]  # which entries, their Calibration
    residual = np.full(needed.shape, np.nan)
    residual[needed] = calibration.residual
    hz = lambda x: x / (2 * np.pi)
    lines = [
        "# Validation on real data",
        "",
        "Produced by `python benchmarks/validation_flash.py` from `../shared/data/flash2008` (FLASH, 2008,",
        "8 cavities of one module, 1 MHz, one RF pulse; LLRFLibsPy example data, BSD-3).",
        "",
        "## Half bandwidth (Hz) per cavity",
        "",
        "`decay` is the plain decay fit (the reference: 216-230 Hz). The forward and reflected",
        "signals of this file are not calibrated; every socc method below runs after socc's",
        "calibration (`socc.sysid.calibrate`: the sequential linear fit refined by the joint",
        "stored-energy fit of Bellandi et al. 2024, `socc.sysid.energy_calibration`), except the rows",
        "`physics, linear calibration only` (the first step alone) and `physics, uncalibrated`.",
        "",
        "| method | " + " | ".join(f"C{i + 1}" for i in range(8)) + " |",
        "| --- | " + " | ".join("---:" for _ in range(8)) + " |",
        "| decay fit | " + " | ".join(f"{x:.1f}" for x in decay_w12) + " |",
    ]
    for name, result in results.items():
        lines.append(f"| {name} | " + " | ".join(f"{x:.1f}" for x in hz(result.half_bandwidth[0])) + " |")
    lines.append("| physics, linear calibration only | " + " | ".join(f"{x:.1f}" for x in hz(before.half_bandwidth[0]))
                 + " |")
    lines.append("| physics, uncalibrated | " + " | ".join(f"{x:.1f}" for x in hz(raw.half_bandwidth[0])) + " |")
    estimates = {"physics": hz(results["physics"].half_bandwidth[0]), "inverse": hz(results["inverse"].half_bandwidth[0]),
                 "physics, linear calibration only": hz(before.half_bandwidth[0])}
    peer = _llrflibs_pulse(probe, calibrated_forward(results["physics"], forward, reflected), ts, decay_w12)
    if peer is not None:
        estimates["llrflibs cav_par_pulse on socc's calibration (median over samples 150-1250)"] = peer
        lines.append("| llrflibs `cav_par_pulse`, same calibration | " + " | ".join(f"{x:.1f}" for x in peer) + " |")
    for name, value in estimates.items():
        deviation = np.abs(value - decay_w12)
        lines.append(f"\n`{name}`: mean |f12 - decay fit| {deviation.mean():.2f} Hz, largest {deviation.max():.1f} Hz.")
    lines += [
        "",
        "Calibration residual `|V - (F + R)|` after the fit (relative RMS): "
        + ", ".join(f"{x:.3f}" for x in residual[0]) + ".",
        _deviations(hz(results["physics"].half_bandwidth[0]), decay_w12, residual[0], np.abs(forward).max(-1)),
        "",
        "## Detuning (Hz)",
        "",
        "| method | " + " | ".join(f"C{i + 1}" for i in range(8)) + " |",
        "| --- | " + " | ".join("---:" for _ in range(8)) + " |",
        "| decay (phase slope) | " + " | ".join(f"{x:.1f}" for x in decay_dw) + " |",
        "| physics (pulse mean) | " + " | ".join(f"{x:.1f}" for x in hz(results['physics'].detuning[0])) + " |",
        "",
        "## Fit to prediction and to simulation (%, I / Q), next to the paper",
        "",
        "| method | prediction I | prediction Q | simulation I | simulation Q |",
        "| --- | ---: | ---: | ---: | ---: |",
        "| paper (section III.F, XFEL data) | 99 | 93 | 96 | 34 |",
    ]
    for name, result in results.items():
        p = np.nanmedian(result.fit_prediction[0], axis=0)
        s = np.nanmedian(result.fit_simulation[0], axis=0)
        lines.append(f"| socc {name} (median over cavities) | {p[0]:.1f} | {p[1]:.1f} | {s[0]:.1f} | {s[1]:.1f} |")
    lines += [
        "",
        "The quadrature channel carries little variance on a cavity held near resonance, so its",
        "NRMSE fit is poor even when the model is right (the paper made the same observation).",
        "",
        "## The processed pulse with beam (`cavid_beam_pulse.npz`)",
        "",
    ]
    beam = np.load(DATA / "cavid_beam_pulse.npz")
    drive = beam["vd"] + beam["vdbeam"]
    trace_w12, trace_dw = inverse_traces(beam["vc"][None], drive[None], 1e-6, 2 * float(beam["halfbw_decay"]))
    span = slice(150, 1250)
    ratio = np.nanmedian(np.abs(trace_w12[0, span] / beam["wh_pul"][span] - 1))
    dw_diff = np.nanmedian(np.abs(trace_dw[0, span] + beam["dw_pul"][span])) / (2 * np.pi)
    lines += [
        f"socc's `inverse_traces` with drive = calibrated drive + beam drive and `g = 2 x {float(beam['halfbw_decay']):.1f} rad/s`",
        "against LLRFLibsPy's reference traces over samples 150-1250: half bandwidth median relative",
        f"difference {ratio:.2%}; detuning median difference {dw_diff:.1f} Hz once the sign convention is",
        "mapped (LLRFLibsPy's `dw_pul` is `w_RF - w_cavity`, socc's detuning `w_cavity - w_RF`).",
    ]
    lines += [
        "",
        "## Beam, couplers and drifts: what real data here can and cannot check",
        "",
        "- *Checked:* the beam term of the cavity equation, on the processed pulse with beam above (the",
        "  beam drive enters socc's traces as LLRFLibsPy's does), and that the estimators and the",
        "  calibration hold on a real pulse. The FLASH 2008 pulse carries a beam window of 5 us",
        "  (samples 510-515, no current recorded): too short to load the cavities measurably.",
        "- *Not checked on real data:* false-alarm rates through beam transitions and charge changes,",
        "  Qext moves and coupler drift, day-long detuning and temperature drifts, and the",
        "  unrecorded-beam status. They need many consecutive pulses of a station (an archive with",
        "  beam switched on and off, a logged coupler move); the two files here are single pulses.",
        "  Those figures come from socc's simulator (docs/benchmarks.md, `bench_beam.py`; docs/model.md",
        "  gives the beam and coupler models with their sources) and are to be re-measured on a",
        "  station archive (`socc evaluate` with the archive's `/events` and `beam_current`).",
    ]
    DOC.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
