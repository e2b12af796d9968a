"""Figures and summary of closed-loop runs (`socc run`, `socc demo`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.outputs import save_figure, write_text
from .figures import _pyplot

__all__ = ["setpoint_figure", "limits_figure", "station_voltage_figure", "write_run_report"]


def setpoint_figure(result, true_limit, limiter, path, names, baselines=None, max_cavities=8):
    """Set point and field per pulse with the detections marked (paper Fig. 8), per cavity."""
    plt = _pyplot()
    arrays = result.arrays()
    n = min(arrays["setpoint"].shape[1], max_cavities)
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.9 * n + 1), sharex=True, constrained_layout=True, squeeze=False)
    pulses = np.arange(arrays["setpoint"].shape[0])
    for c in range(n):
        ax = axes[c, 0]
        ax.plot(pulses, arrays["setpoint"][:, c], color="#1f77b4", lw=1.0, label="SOCC set point")
        ax.plot(pulses, arrays["field"][:, c], color="#333333", lw=0.6, alpha=0.7, label="flattop field")
        hits = np.flatnonzero(arrays["alarm"][:, c])
        ax.plot(hits, arrays["setpoint"][hits, c], "x", color="#c44e52", ms=5, label="quench detected")
        hard = np.flatnonzero(arrays["label"][:, c] == 3)
        ax.plot(hard, arrays["field"][hard, c], "v", color="#8c1c13", ms=7, label="hard quench")
        ax.axhline(true_limit[c], color="#8c1c13", ls=":", lw=1, label="true limit")
        ax.axhline(limiter[c], color="#999999", ls="--", lw=1, label="limiter value")
        if baselines:
            for name, base in baselines.items():
                ax.plot(pulses[: len(base.setpoint)], np.array(base.setpoint)[:, c], lw=0.8, alpha=0.7, label=name)
        ax.set_ylabel(f"{names[c]}\n(MV/m)")
        top = max(true_limit[c], limiter[c]) * 1.03
        ax.set_ylim(min(np.nanmin(arrays["setpoint"][:, c]), 0.85 * true_limit[c]) * 0.98, top)
    axes[0, 0].legend(loc="lower right", ncol=4, fontsize=7, frameon=False)
    axes[0, 0].set_title("SOCC: set point per pulse with the detections (paper Fig. 8)")
    axes[-1, 0].set_xlabel("controlled pulse")
    save_figure(fig, path)
    plt.close(fig)


def limits_figure(found, uncertainty, true_limit, path, names):
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    x = np.arange(len(true_limit))
    ax.errorbar(x, np.asarray(found) - true_limit, yerr=uncertainty, fmt="o", color="#1f77b4", label="found - true")
    ax.axhline(0, color="#333333", lw=0.8)
    ax.fill_between([-0.5, len(x) - 0.5], -0.01 * np.min(true_limit), 0.01 * np.min(true_limit), color="#d4ecd4",
                    label="±1 %")
    ax.set_xticks(x, names, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("found limit − true limit (MV/m)")
    ax.set_title("maintenance mode: quench limits found")
    ax.legend(frameon=False, fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def station_voltage_figure(series, path, title="Station voltage per pulse: both station types, the same cavities"):
    """The station's voltage (MV, the sum of the cavities' flattop fields times the active
    length) per controlled pulse; ``series`` maps a label to ``(voltages, style)`` with style
    ``"socc"`` or ``"limiter"``, and the labels name the station type (``per-cavity``/``vector sum``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.2), constrained_layout=True)
    colours = {"per-cavity": "#1f77b4", "vector sum": "#dd8452"}
    for label, (voltage, style) in series.items():
        colour = next((c for key, c in colours.items() if key in label), "#333333")
        ax.plot(np.arange(len(voltage)), voltage, color=colour, lw=1.2 if style == "socc" else 1.0,
                ls="-" if style == "socc" else "--", label=label)
    ax.set_xlabel("controlled pulse")
    ax.set_ylabel("station voltage (MV)")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8, frameon=False)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
    plt.close(fig)


def write_run_report(directory, summary_lines, figures):
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    text = "\n".join(summary_lines) + "\n"
    write_text(out / "summary.md", text)
    images = "".join(f'<p><img src="{Path(f).name}" style="max-width:100%"></p>' for f in figures)
    body = "".join(f"<p>{line}</p>" if not line.startswith("|") else "" for line in summary_lines)
    table = [line for line in summary_lines if line.startswith("|")]
    html_table = ""
    if table:
        rows = [r.strip("|").split("|") for r in table if not set(r.replace("|", "").strip()) <= set("-: ")]
        html_table = "<table border=1 cellpadding=4>" + "".join(
            "<tr>" + "".join(f"<td>{c.strip()}</td>" for c in row) + "</tr>" for row in rows) + "</table>"
    write_text(out / "summary.html", f"<html><body><h1>socc run</h1>{body}{html_table}{images}</body></html>")
    return [out / "summary.md", out / "summary.html"]
