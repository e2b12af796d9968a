"""Figures of `socc evaluate` (the paper's Fig. 3-6, remade) and the text summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.outputs import save_figure, write_text
from .figures import LABEL_COLOURS, LABEL_NAMES, _pyplot, running_mean

__all__ = ["write_evaluation_report", "score_table"]


def score_table(evaluation) -> str:
    """Markdown table of every method's scores (counts, never bare percentages)."""
    rows = [(spec, score.as_row()) for spec, score in evaluation.scores.items()]
    if not rows:
        return ""
    columns = list(rows[0][1])
    lines = ["| method | " + " | ".join(columns) + " |", "| --- |" + " ---: |" * len(columns)]
    lines += [f"| {spec} | " + " | ".join(row[c] for c in columns) + " |" for spec, row in rows]
    return "\n".join(lines)


def cause_table(evaluation) -> str:
    """Markdown table of every method's false alarms by what the pulse went through (beam
    transitions, steady beam, Qext moves and drift), or "" when no pulse went through any."""
    from ..detect.scoring import CAUSES

    causes = evaluation.causes
    if not causes:
        return ""
    first = next(iter(causes.values()))
    shown = [c for c in CAUSES if first[c][1] and c != CAUSES[-1]]
    if not shown:
        return ""
    shown.append(CAUSES[-1])
    lines = ["false alarms by cause (alarms / nominal cavity-pulses):",
             "| method | " + " | ".join(shown) + " |", "| --- |" + " ---: |" * len(shown)]
    lines += [f"| {spec} | " + " | ".join(f"{row[c][0]} / {row[c][1]}" for c in shown) + " |"
              for spec, row in causes.items()]
    return "\n".join(lines)


def _first_event(evaluation):
    for spec in evaluation.scores:
        for event in evaluation.scores[spec].events:
            return event
    return None


def _trace_detector(evaluation):
    """A fitted detector whose reference has a drive gain and a half bandwidth (physics first)."""
    specs = sorted(evaluation.detectors, key=lambda spec: not spec.startswith("physics"))
    for spec in specs:
        median = evaluation.detectors[spec].reference_.median
        if "half_bandwidth" in median and np.all(np.isfinite(median.get("drive_gain", np.nan))):
            return evaluation.detectors[spec]
    return None


def fig3_quench_pulses(archive, evaluation, path):
    """Probe amplitude of the nominal pulse before an event and of the pulses leading to breakdown
    and, with a physics detector, their half bandwidth within the pulse at the reference's drive
    gain (:meth:`socc.detect.Detector.traces`, 64 us running mean): where the quench grows."""
    plt = _pyplot()
    event = _first_event(evaluation)
    detector = None if event is None else _trace_detector(evaluation)
    rows = 1 if detector is None else 2
    fig, axes = plt.subplots(rows, 1, figsize=(8, 4.5 * rows), sharex=True, constrained_layout=True, squeeze=False)
    ax = axes[0, 0]
    if event is None:
        ax.text(0.5, 0.5, "no quench event in this archive", ha="center", transform=ax.transAxes)
    else:
        offset = evaluation.first_scored
        c = event["cavity"]
        label = evaluation.label[:, c]
        hard = [k for k in range(event["start"], event["stop"]) if label[k] == 3]
        last = hard[0] if hard else event["stop"] - 1
        pulses = list(range(max(event["start"], last - 2), last + 1))
        before = max(event["start"] - 1, 0)
        batch = archive.batch(offset + before, offset + before + 1)
        t = batch.time * 1e6
        width = max(1, int(round(64e-6 * batch.sample_rate_hz)))
        shown = [(batch, "k", "--", f"nominal (pulse {batch.pulse_id[0]})", 0)]
        for k in pulses:
            b = archive.batch(offset + k, offset + k + 1)
            shown.append((b, LABEL_COLOURS[int(label[k])], "-", f"pulse {b.pulse_id[0]}: {LABEL_NAMES[int(label[k])]}",
                          int(label[k])))
        soft, peaks = [], []
        for b, colour, style, name, kind in shown:
            ax.plot(t, np.abs(b.probe[0, c]), ls=style, lw=1.2, color=colour, label=name)
            if detector is not None:
                trace = running_mean(detector.traces(b)[0][0, c] / (2 * np.pi), width)
                axes[1, 0].plot(t, trace, ls=style, lw=1.4, color=colour)
                (peaks if kind == 3 else soft).append(trace[np.isfinite(trace)])
        ax.set_title(f"cavity {batch.cavities[c]}: consecutive pulses of a quench (paper Fig. 3)")
        ax.legend(frameon=False, fontsize=8)
        if detector is not None:
            ax_w = axes[1, 0]
            ax_w.axhline(detector.reference_.median["half_bandwidth"][c] / (2 * np.pi), color="0.5", lw=0.8, ls=":")
            ax_w.set_ylabel("half bandwidth in the pulse (Hz)")
            values = np.concatenate(soft) if soft else np.array([])
            if values.size:  # scaled to the pulses before the breakdown; a hard quench runs off the top
                low, high = np.percentile(values, [0.5, 99.5])
                pad = max(0.15 * (high - low), 0.5)
                ax_w.set_ylim(low - pad, high + pad)
                top = max((float(p.max()) for p in peaks if p.size), default=None)
                if top is not None and top > high + pad:
                    ax_w.text(0.99, 0.97, f"hard quench: up to {top:,.0f} Hz", ha="right", va="top",
                              transform=ax_w.transAxes, fontsize=8, color=LABEL_COLOURS[3])
    axes[-1, 0].set_xlabel("time in the pulse (µs)")
    ax.set_ylabel("probe amplitude (MV/m)")
    save_figure(fig, path)
    plt.close(fig)


def fig4_artificial(archive, evaluation, path):
    """A nominal recorded pulse and its three artificial quench stages."""
    from ..detect import artificial_quench

    plt = _pyplot()
    batch = archive.batch(0, 1)
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    t = batch.time * 1e6
    ax.plot(t, np.abs(batch.probe[0, 0]), "k--", lw=1.2, label="nominal (recorded)")
    for stage, colour in ((1, LABEL_COLOURS[1]), (2, LABEL_COLOURS[2]), (3, LABEL_COLOURS[3])):
        art = artificial_quench(batch, stage)
        ax.plot(t, np.abs(art.probe[0, 0]), lw=1.2, color=colour, label=f"artificial stage {stage}")
    ax.set_xlabel("time in the pulse (µs)")
    ax.set_ylabel("probe amplitude (MV/m)")
    ax.set_title(f"cavity {batch.cavities[0]}: artificial quench stages (paper Fig. 4)")
    ax.legend(frameon=False, fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def fig5_residual_plane(evaluation, spec, path):
    """Residuals (r1, r2) per pulse coloured by truth, with the SVM boundary (paper Fig. 5)."""
    plt = _pyplot()
    r1, r2 = evaluation.residuals[spec]
    detector = evaluation.detectors[spec]
    s1 = detector.reference_.spread["eigenvalue_real"]
    s2 = np.maximum(detector.reference_.spread["eigenvalue_imag"], 1e-12)
    x, y = r1 / s1, r2 / s2
    fig, ax = plt.subplots(figsize=(7, 5.5), constrained_layout=True)
    for value in (0, 5, 1, 2, 3):
        mask = (evaluation.label == value) & np.isfinite(x) & np.isfinite(y)
        if mask.any():
            ax.scatter(x[mask], y[mask], s=6 if value == 0 else 14, color=LABEL_COLOURS[value],
                       alpha=0.5 if value == 0 else 0.9, label=LABEL_NAMES[value], marker="x")
    evaluator = detector.evaluator_
    if hasattr(evaluator, "boundary_"):
        w1, w2, b = evaluator.boundary_
        xs = np.linspace(*ax.get_xlim(), 50)
        if abs(w2) > 1e-12:
            ax.plot(xs, -(w1 * xs + b) / w2, "k--", lw=1.2, label="SVM boundary")
        else:
            ax.axvline(-b / w1, color="k", ls="--", lw=1.2, label="SVM boundary")
    ax.set_xscale("symlog", linthresh=10)
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlabel("r1 = Re λ1n − Re λ1  (units of nominal σ)")
    ax.set_ylabel("r2 = Im λ1n − Im λ1  (units of nominal σ)")
    ax.set_title(f"residual plane, {spec} (paper Fig. 5)")
    ax.legend(frameon=False, fontsize=8, loc="upper left")
    save_figure(fig, path)
    plt.close(fig)


def fig6_residual_vs_loaded_q(evaluation, path, ours="physics:threshold", baseline="loaded-q:threshold"):
    """Score per pulse around a quench, socc's against the loaded-Q baseline (paper Fig. 6)."""
    plt = _pyplot()
    event = _first_event(evaluation)
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True, constrained_layout=True)
    if event is None or ours not in evaluation.score or baseline not in evaluation.score:
        axes[0].text(0.5, 0.5, "needs a quench event and both methods", ha="center", transform=axes[0].transAxes)
    else:
        c = event["cavity"]
        a, b = max(event["start"] - 15, 0), min(event["stop"] + 3, evaluation.label.shape[0])
        k = np.arange(a, b)
        label = evaluation.label[a:b, c]
        for ax, spec in zip(axes, (ours, baseline)):
            score = evaluation.score[spec][a:b, c]
            ax.plot(k + evaluation.first_scored, score, "k.-", lw=0.8)
            threshold = getattr(evaluation.detectors[spec].evaluator_, "threshold", None)
            if threshold is not None:
                ax.axhline(threshold, color="#999999", ls=":", lw=1, label="threshold")
            incipient = np.flatnonzero(np.isin(label, (1, 2)))
            if incipient.size:
                first = incipient[0]
                ax.plot(k[first] + evaluation.first_scored, score[first], "o", color="red", ms=8,
                        label="first incipient pulse")
            ax.set_ylabel(f"{spec}\nscore (σ)")
            ax.set_yscale("symlog", linthresh=10)
            ax.legend(frameon=False, fontsize=8, loc="upper left")
        axes[0].set_title("detection score around a quench: socc against the loaded-Q baseline (paper Fig. 6)")
    axes[-1].set_xlabel("pulse")
    save_figure(fig, path)
    plt.close(fig)


def write_evaluation_report(archive, evaluation, directory) -> list:
    """Write the four figures and ``summary.md`` into ``directory``; returns the paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    fig3_quench_pulses(archive, evaluation, out / "fig3_quench_pulses.png")
    fig4_artificial(archive, evaluation, out / "fig4_artificial_stages.png")
    written += [out / "fig3_quench_pulses.png", out / "fig4_artificial_stages.png"]
    svm = [spec for spec in evaluation.detectors if spec.endswith(":svm")]
    for spec in svm:
        name = out / f"fig5_residual_plane_{spec.replace(':', '_')}.png"
        fig5_residual_plane(evaluation, spec, name)
        written.append(name)
    fig6_residual_vs_loaded_q(evaluation, out / "fig6_score_vs_loaded_q.png")
    written.append(out / "fig6_score_vs_loaded_q.png")
    summary = out / "summary.md"
    write_text(summary, f"# socc evaluate: {archive.path.name}\n\n{score_table(evaluation)}\n\n"
                       f"The first {evaluation.first_scored} pulses are the reference (not scored).\n")
    written.append(summary)
    return written
