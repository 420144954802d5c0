"""The evaluation figure: per-sensor bars of deviation and correlation (like the seed paper's Figure 2) and
the error over time.  Matplotlib with the Agg backend (no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.metrics.evaluate import Evaluation


def plot_evaluation(ev: Evaluation, path: str | Path, title: str = "") -> Path:
    """Write a PNG with three panels: deviation mean ± std per sensor and estimate, correlation per sensor and
    estimate, and the RMS total error per time bin for every sensor and estimate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sensors = list(ev.sensors)
    names = ev.estimates
    fig = plt.figure(figsize=(max(8.0, 1.3 * len(sensors) * max(len(names), 1) + 3), 9.5), dpi=110)
    gs = fig.add_gridspec(2, 2, height_ratios=[1, 1.1])
    ax_dev, ax_cor, ax_t = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, :])
    colors = plt.get_cmap("tab10")
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(sensors))
    for j, name in enumerate(names):
        res = [ev.sensors[s].get(name, {}) for s in sensors]
        mean = np.array([r.get("deviation_mean_deg") if r.get("deviation_mean_deg") is not None else np.nan
                         for r in res], dtype=float)
        std = np.array([r.get("deviation_std_deg") if r.get("deviation_std_deg") is not None else np.nan
                        for r in res], dtype=float)
        cor = np.array([r.get("correlation") if r.get("correlation") is not None else np.nan for r in res],
                       dtype=float)
        off = x + (j - (len(names) - 1) / 2) * width
        bars = ax_dev.bar(off, mean, width, yerr=std, capsize=3, color=colors(j), label=name)
        ax_dev.bar_label(bars, fmt="%.2f", fontsize=7, label_type="center", color="white")
        bars = ax_cor.bar(off, cor, width, color=colors(j), label=name)
        ax_cor.bar_label(bars, fmt="%.4f", fontsize=7, padding=2)
    for ax in (ax_dev, ax_cor):
        ax.set_xticks(x, sensors, rotation=30 if len(sensors) > 4 else 0)
        ax.grid(axis="y", alpha=0.3)
    ax_dev.set_ylabel("deviation angle [deg] (mean ± std)")
    ax_dev.set_title("Deviation from the reference")
    ax_cor.set_ylabel("correlation (mean Pearson r of R elements)")
    ax_cor.set_title("Correlation with the reference")
    finite = [ev.sensors[s][n]["correlation"] for s in sensors for n in names
              if n in ev.sensors[s] and ev.sensors[s][n].get("correlation") is not None]
    if finite:
        lo = min(finite)
        ax_cor.set_ylim(max(0.0, lo - 0.1 * (1 - lo) - 0.01), 1.0 + 0.08 * (1 - lo) + 0.002)
    ax_dev.legend(fontsize=8)
    styles = ["-", "--", ":", "-."]
    for i, s in enumerate(sensors):
        for j, name in enumerate(names):
            tl = ev.timelines.get(s, {}).get(name)
            if not tl:
                continue
            y = np.array([np.nan if v is None else v for v in tl["total_deg"]], dtype=float)
            t = np.asarray(tl["t_s"], dtype=float)
            label = f"{s} / {name}" if len(sensors) > 1 else name
            ax_t.plot(t, y, styles[i % len(styles)], color=colors(j), lw=1.0, label=label)
    ax_t.set_xlabel("time from the recording's start [s]")
    ax_t.set_ylabel(f"total error [deg] (RMS per {ev.timelines and _bin(ev):.3g} s)")
    ax_t.set_title("Error over time" + (" (scored samples: movement phase)" if ev.movement_mask else ""))
    ax_t.grid(alpha=0.3)
    if ax_t.lines:
        ax_t.legend(fontsize=8, ncol=min(4, len(ax_t.lines)))
    fig.suptitle(title or f"Orientation estimates vs {ev.reference}")
    fig.tight_layout()
    out = Path(path)
    try:
        fig.savefig(out, format="png")  # by content, not by name: the caller may write to a temporary name
    finally:
        plt.close(fig)
    return out


def _bin(ev: Evaluation) -> float:
    for per in ev.timelines.values():
        for tl in per.values():
            return float(tl["bin_s"])
    return 0.0
