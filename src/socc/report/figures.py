"""Figures (matplotlib, Agg backend): readable at a glance, units on every axis."""

from __future__ import annotations

import numpy as np

from ..io.outputs import save_figure

__all__ = ["pulse_figure", "pulse_trend_figure", "LABEL_COLOURS"]

LABEL_COLOURS = {0: "#4c72b0", 1: "#dd8452", 2: "#c44e52", 3: "#8c1c13", 4: "#999999", 5: "#8172b3"}
LABEL_NAMES = {0: "nominal", 1: "incipient", 2: "soft quench", 3: "hard quench", 4: "RF off / out", 5: "other fault"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _phases(ax, timing_us):
    if timing_us is None:
        return
    start, fill_end, flat_end, end = timing_us
    for a, b, colour, name in ((start, fill_end, "#fde0c5", "fill"), (fill_end, flat_end, "#d4ecd4", "flattop"),
                               (flat_end, end, "#dde4f3", "decay")):
        ax.axvspan(a, b, color=colour, alpha=0.6, lw=0, zorder=0)
        ax.text((a + b) / 2, 0.98, name, transform=ax.get_xaxis_transform(), ha="center", va="top", fontsize=8,
                color="#555555")


def running_mean(trace, width):
    """NaN-aware running mean of ``trace`` over ``width`` samples (centred); NaN where fewer
    than half the window's samples are known or the sample itself is not."""
    trace = np.asarray(trace, float)
    known = np.isfinite(trace)
    kernel = np.ones(width)
    counts = np.convolve(known.astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = np.convolve(np.where(known, trace, 0.0), kernel, mode="same") / counts
    smooth[(counts < width / 2) | ~known] = np.nan
    return smooth


def pulse_figure(batch, pulse=0, cavity=0, timing=None, path=None, title=None, half_bandwidth=None,
                 reference_half_bandwidth=None):
    """Probe, forward and reflected amplitude and phase over one pulse.

    ``timing`` is a PulseTiming (fill, flattop and decay are shaded) or None. ``half_bandwidth``
    (rad/s, one value per sample, NaN where unknown), e.g. from :meth:`socc.detect.Detector.traces`,
    adds a panel of the intra-pulse half bandwidth in Hz, with ``reference_half_bandwidth`` (rad/s)
    as a dashed line: a quench shows as the trace leaving it within the pulse.
    """
    plt = _pyplot()
    t_us = batch.time * 1e6
    spans = None
    if timing is not None:
        us = 1e6 / timing.sample_rate_hz
        spans = (timing.rf_start * us, timing.fill_end * us, timing.flattop_end * us, t_us[-1])
    rows = 2 if half_bandwidth is None else 3
    fig, axes = plt.subplots(rows, 1, figsize=(9, 3 * rows), sharex=True, constrained_layout=True)
    ax_a, ax_p = axes[0], axes[1]
    signals = [("probe", batch.probe, "#1f77b4"), ("forward", batch.forward, "#2ca02c")]
    if batch.reflected is not None:
        signals.append(("reflected", batch.reflected, "#d62728"))
    for name, data, colour in signals:
        wave = data[pulse, cavity]
        ax_a.plot(t_us, np.abs(wave), color=colour, lw=1.2, label=name)
        amplitude = np.abs(wave)
        # unwrapped over the samples shown (the noise before the RF would add turns), so a phase
        # near 180 degrees does not flicker between +180 and -180, and started in (-180, 180]
        shown = np.flatnonzero(amplitude > 0.02 * amplitude.max())
        phase = np.full(wave.shape, np.nan)
        if shown.size:
            turned = np.unwrap(np.angle(wave[shown]))
            phase[shown] = np.degrees(turned - 2 * np.pi * np.round(turned[0] / (2 * np.pi)))
        ax_p.plot(t_us, phase, color=colour, lw=1.0, label=name)
    _phases(ax_a, spans)
    _phases(ax_p, spans)
    ax_a.set_ylabel("amplitude (MV/m)")
    ax_p.set_ylabel("phase (deg)")
    axes[-1].set_xlabel("time in the pulse (µs)")
    if half_bandwidth is not None:
        ax_w = axes[2]
        trace = np.asarray(half_bandwidth, float) / (2 * np.pi)
        if trace.shape != t_us.shape:
            raise ValueError(f"half_bandwidth has shape {trace.shape}; expected one value per sample, {t_us.shape}")
        # a running mean over 64 us reads at a glance; the raw trace stays behind it
        smooth = running_mean(trace, max(1, int(round(64e-6 * batch.sample_rate_hz))))
        ax_w.plot(t_us, trace, color="#1f77b4", lw=0.5, alpha=0.15)
        ax_w.plot(t_us, smooth, color="#1f77b4", lw=1.8, label="half bandwidth in the pulse (64 µs mean)")
        if reference_half_bandwidth is not None and np.isfinite(reference_half_bandwidth):
            ax_w.axhline(reference_half_bandwidth / (2 * np.pi), color="0.3", ls="--", lw=1.0, label="reference")
        shown = smooth[np.isfinite(smooth)]
        if shown.size:
            low, high = np.percentile(shown, [1, 99])
            if reference_half_bandwidth is not None and np.isfinite(reference_half_bandwidth):
                low, high = min(low, reference_half_bandwidth / (2 * np.pi)), max(high, reference_half_bandwidth / (2 * np.pi))
            pad = max(0.25 * (high - low), 0.5)
            ax_w.set_ylim(low - pad, high + pad)
        _phases(ax_w, spans)
        ax_w.set_ylabel("half bandwidth (Hz)")
        ax_w.legend(loc="lower right", frameon=False)
    ax_a.legend(loc="center right", frameon=False)
    name = batch.cavities[cavity]
    ax_a.set_title(title or f"cavity {name}, pulse {batch.pulse_id[pulse]}")
    if path is not None:
        save_figure(fig, path)
        plt.close(fig)
    return fig


def pulse_trend_figure(batch, truth=None, cavity=0, flattop=None, path=None):
    """Pulse-by-pulse panel: flattop amplitude, set point, and (with truth) label and Q0."""
    if flattop is None:
        flattop = slice(batch.n_samples // 2, batch.n_samples // 2 + 1)
    amplitude = np.abs(batch.probe[:, cavity, flattop]).mean(axis=-1)
    setpoint = None if batch.setpoint is None else batch.setpoint_per_cavity()[:, cavity]
    return trend_figure(batch.pulse_id, amplitude, setpoint, batch.cavities[cavity],
                        label=None if truth is None else truth.label[:, cavity],
                        q0_min=None if truth is None else truth.q0_min[:, cavity],
                        limit=None if truth is None else truth.quench_limit[cavity], path=path)


def trend_figure(pulse_id, field, setpoint=None, name="", label=None, q0_min=None, limit=None, path=None):
    """Pulse-by-pulse panel of one cavity from per-pulse values (MV/m): flattop field, set point
    and, where known, the truth label, the lowest Q0 and the quench limit."""
    plt = _pyplot()
    n_rows = 2 if q0_min is not None else 1
    fig, axes = plt.subplots(n_rows, 1, figsize=(9, 3 + 2.2 * n_rows), sharex=True, constrained_layout=True,
                             squeeze=False)
    axes = axes[:, 0]
    ids = np.asarray(pulse_id)
    ax = axes[0]
    ax.plot(ids, field, color="#333333", lw=0.8, label="flattop field")
    if setpoint is not None:
        ax.plot(ids, setpoint, color="#1f77b4", lw=1, ls="--", label="set point")
    if label is not None:
        for value in (1, 2, 3, 5):
            mask = np.asarray(label) == value
            if mask.any():
                ax.scatter(ids[mask], np.asarray(field)[mask], s=14, color=LABEL_COLOURS[value],
                           label=LABEL_NAMES[value], zorder=3)
    if limit is not None:
        ax.axhline(limit, color="#8c1c13", lw=0.8, ls=":", label="quench limit")
    if q0_min is not None:
        q0 = axes[1]
        q0.semilogy(ids, q0_min, color="#333333", lw=0.8)
        for level, text in ((1e9, "incipient"), (1e8, "soft"), (1e7, "hard")):
            q0.axhline(level, color="#999999", lw=0.6, ls=":")
            q0.text(ids[0], level, f" {text}", va="bottom", fontsize=8, color="#666666")
        q0.set_ylabel("lowest Q0 in pulse")
    ax.set_ylabel("field (MV/m)")
    ax.legend(loc="lower left", ncol=3, fontsize=8, frameon=False)
    ax.set_title(f"cavity {name}: pulse by pulse")
    axes[-1].set_xlabel("pulse id")
    if path is not None:
        save_figure(fig, path)
        plt.close(fig)
    return fig
