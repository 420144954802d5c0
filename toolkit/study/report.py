"""``report/index.html``: what a study's recordings hold, for people to look at (matplotlib PNGs + a table).

* ``wear-<subject>.png`` per subject: for each UTC day a heat map of 15-minute blocks (columns, 0-24 h) by
  sensor (rows), coloured by completeness (received / expected samples) where the sensor was worn, orange
  where it was not worn (the GGIR rule, :mod:`toolkit.study.wear`), grey where nothing was received; gaps of
  at least a second are marked in red on a strip under each sensor's row;
* ``wear-per-day.png``: hours worn, not worn and missing per subject and day (mean over the sensors);
* ``accuracy.png``: per estimator, the total, heading and inclination RMSE of every sensor x recording
  (where a reference orientation exists);
* a summary table per recording.
"""

from __future__ import annotations

import datetime as dt
import html
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.conventions import NS_PER_S
from toolkit.errors import UserError
from toolkit.study.catalog import RecordingResults, catalog_rows, load_results
from toolkit.study.config import Study
from toolkit.study.wear import (
    BLOCK_S,
    DAY_NS,
    MIN_AXES,
    MIN_GAP_S,
    RANGE_CRITERION_G,
    SD_CRITERION_G,
    WINDOW_S,
)

BLOCKS_PER_DAY = 86_400 // BLOCK_S
PNG_METADATA = {"Software": None}
"""No matplotlib version in the PNGs: the same study gives the same bytes."""


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _day_grid(rr: RecordingResults) -> tuple[list[int], list[str], dict[str, Any]]:
    """Days (ns of UTC midnight), sensors, and per sensor arrays (days, 96) of completeness and non-wear,
    plus gap intervals."""
    sensors: list[str] = []
    for d in rr.days:
        sensors += [s for s in d["sensors"] if s not in sensors]
    days: set[int] = set()
    for d in rr.days:
        for s in d["sensors"].values():
            b = s.get("blocks")
            if b:
                t0 = int(b["origin_ns"])
                days.update((t0 + i * BLOCK_S * NS_PER_S) // DAY_NS for i in range(0, len(b["samples"]),
                                                                                   BLOCKS_PER_DAY))
    day_list = sorted(days)
    index = {day: i for i, day in enumerate(day_list)}
    grid: dict[str, Any] = {}
    for s in sensors:
        comp = np.full((len(day_list), BLOCKS_PER_DAY), np.nan)
        nonwear = np.zeros_like(comp, dtype=bool)
        worn = np.zeros_like(comp)
        gaps: list[list[int]] = []
        for d in rr.days:
            info = d["sensors"].get(s)
            if not info or not info.get("blocks"):
                continue
            b = info["blocks"]
            first = (int(b["origin_ns"]) // (BLOCK_S * NS_PER_S))
            for i, (n, c, nw, w) in enumerate(zip(b["samples"], b["completeness"], b["nonwear"], b["worn_s"],
                                                  strict=True)):
                k = first + i
                day, col = (k * BLOCK_S * NS_PER_S) // DAY_NS, k % BLOCKS_PER_DAY
                if n and c is not None:
                    comp[index[day], col] = c
                nonwear[index[day], col] = bool(nw)
                worn[index[day], col] = w
            gaps += info.get("gap_intervals", [])
        grid[s] = {"completeness": comp, "nonwear": nonwear, "worn_s": worn, "gaps": gaps}
    return day_list, sensors, grid


def wear_figure(rr: RecordingResults, path: Path) -> Path:
    """The per-subject heat map (see the module doc)."""
    plt = _plt()
    from matplotlib.colors import ListedColormap

    days, sensors, grid = _day_grid(rr)
    n_s = max(len(sensors), 1)
    fig, axes = plt.subplots(len(days), 1, figsize=(11, 0.9 + (0.42 * n_s + 0.75) * len(days)), dpi=100,
                             squeeze=False, constrained_layout=True)
    cmap = plt.get_cmap("viridis").with_extremes(bad="#d9d9d9")
    for row, day in enumerate(days):
        ax = axes[row][0]
        comp = np.vstack([grid[s]["completeness"][row] for s in sensors])
        nw = np.vstack([grid[s]["nonwear"][row] for s in sensors])
        worn = np.where(nw, np.nan, comp)
        im = ax.imshow(np.ma.masked_invalid(worn), aspect="auto", cmap=cmap, vmin=0.0, vmax=1.0,
                       extent=(0, 24, n_s, 0), interpolation="nearest")
        ax.imshow(np.ma.masked_where(~nw, np.ones_like(comp)), aspect="auto",
                  cmap=ListedColormap(["#f28e2b"]), extent=(0, 24, n_s, 0), interpolation="nearest")
        day0 = day * DAY_NS
        for j, s in enumerate(sensors):
            for a, b in grid[s]["gaps"]:
                if b < day0 or a >= day0 + DAY_NS:
                    continue
                x0 = max(a - day0, 0) / 3.6e12
                x1 = min(b - day0, DAY_NS) / 3.6e12
                ax.broken_barh([(x0, max(x1 - x0, 0.02))], (j + 0.78, 0.2), color="#d62728")
        date = dt.date(1970, 1, 1) + dt.timedelta(days=int(day))
        worn_h = sum(grid[s]["worn_s"][row].sum() for s in sensors) / 3600 / n_s
        nw_h = nw.sum() * BLOCK_S / 3600 / n_s
        ax.set_title(f"{rr.spec.key} · {date.isoformat()} · worn {worn_h:.1f} h, not worn {nw_h:.1f} h "
                     "(mean per sensor)", fontsize=9, loc="left")
        ax.set_yticks(np.arange(n_s) + 0.5, sensors, fontsize=8)
        ax.set_xticks(range(0, 25, 3))
        ax.set_xlim(0, 24)
        if row == len(days) - 1:
            ax.set_xlabel("hour of day (UTC)")
    cb = fig.colorbar(im, ax=[a[0] for a in axes], shrink=0.8, pad=0.01)
    cb.set_label("completeness (worn)", fontsize=8)
    fig.text(0.01, 0.002, f"orange: not worn (GGIR rule) · grey: no samples · red: gaps ≥ {MIN_GAP_S:g} s", fontsize=8)
    _save(fig, path)
    return path


def wear_per_day_figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """Hours worn / not worn / missing per subject-session and day (mean over sensors)."""
    plt = _plt()
    per: dict[tuple[str, str], list[float]] = {}
    for r in rows:
        for w in r["wear_per_day"]:
            key = (f"{r['subject']}/{r['session']}", w["day"].isoformat())
            a = per.setdefault(key, [0.0, 0.0, 0])
            a[0] += w["worn_s"] / 3600
            a[1] += w["nonwear_s"] / 3600
            a[2] += 1
    keys = sorted(per)
    worn = np.array([per[k][0] / per[k][2] for k in keys])
    nonwear = np.array([per[k][1] / per[k][2] for k in keys])
    missing = np.clip(24.0 - worn - nonwear, 0.0, None)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(keys) + 2), 4.2), dpi=100, constrained_layout=True)
    x = np.arange(len(keys))
    ax.bar(x, worn, color="#4e79a7", label="worn")
    ax.bar(x, nonwear, bottom=worn, color="#f28e2b", label="not worn")
    ax.bar(x, missing, bottom=worn + nonwear, color="#d9d9d9", label="no samples / not recording")
    ax.set_xticks(x, [f"{k[0]}\n{k[1][5:]}" for k in keys], fontsize=7, rotation=90)
    ax.set_ylabel("hours per day (mean over sensors)")
    ax.set_ylim(0, 24)
    ax.legend(fontsize=8, loc="upper right", ncols=3)
    ax.set_title("wear time per subject and day", fontsize=10)
    _save(fig, path)
    return path


def accuracy_figure(rows: list[dict[str, Any]], path: Path) -> Path | None:
    """Box plots per estimator of total, heading and inclination RMSE over sensor x recording (None when no
    recording has a reference)."""
    per: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        for a in r["accuracy"]:
            d = per.setdefault(a["estimator"], {"total_rmse_deg": [], "heading_rmse_deg": [],
                                                 "inclination_rmse_deg": []})
            for k in d:
                if a.get(k) is not None:
                    d[k].append(a[k])
    if not per:
        return None
    plt = _plt()
    names = sorted(per)
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.8), dpi=100, constrained_layout=True)
    for ax, key, title in zip(axes, ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg"),
                              ("total", "heading", "inclination"), strict=True):
        data = [per[n][key] for n in names]
        ax.boxplot(data, tick_labels=names, showfliers=False)
        for i, vals in enumerate(data):
            jitter = np.linspace(-0.12, 0.12, len(vals)) if len(vals) > 1 else np.zeros(len(vals))
            ax.plot(np.full(len(vals), i + 1.0) + jitter, vals, ".", color="#4e79a7", alpha=0.6)
        ax.set_title(f"{title} RMSE (°)", fontsize=10)
        ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("accuracy per estimator against the reference (each point: one sensor of one recording)",
                 fontsize=10)
    _save(fig, path)
    return path


def _save(fig: Any, path: Path) -> None:
    plt = _plt()
    fig.savefig(path, format="png", metadata=PNG_METADATA)
    plt.close(fig)


def _fmt(v: Any, spec: str = ".1f") -> str:
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def summary_table(rows: list[dict[str, Any]]) -> str:
    """HTML table: one row per subject x session (sensors pooled), RMSE per estimator."""
    estimators = sorted({a["estimator"] for r in rows for a in r["accuracy"]})
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["subject"], r["session"]), []).append(r)
    head = ["subject", "session", "sensors", "days", "start (UTC)", "span h", "samples", "gaps", "worn h",
            "not worn h", "completeness"] + [f"{e} RMSE °" for e in estimators]
    out = ["<table>", "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    for (subject, session), rs in sorted(groups.items()):
        days = {w["day"] for r in rs for w in r["wear_per_day"]}
        comp = [w["completeness"] for r in rs for w in r["wear_per_day"] if w["completeness"] is not None]
        starts = [r["start"] for r in rs if r["start"] is not None]
        ends = [r["end"] for r in rs if r["end"] is not None]
        start = dt.datetime.fromtimestamp(min(starts) / NS_PER_S, dt.UTC).strftime("%Y-%m-%d %H:%M") if starts \
            else "–"
        span = (max(ends) - min(starts)) / NS_PER_S / 3600 if starts else None
        rmse = []
        for e in estimators:
            vals = [(a["total_rmse_deg"], a["scored"]) for r in rs for a in r["accuracy"]
                    if a["estimator"] == e and a["total_rmse_deg"] is not None and a["scored"]]
            n = sum(w for _, w in vals)
            rmse.append(float(np.sqrt(sum(v * v * w for v, w in vals) / n)) if n else None)
        cells = [subject, session, str(len(rs)), str(len(days)), start, _fmt(span),
                 f"{sum(r['samples'] for r in rs):,}", f"{sum(r['gaps'] for r in rs):,}",
                 _fmt(sum(r["worn_s"] for r in rs) / 3600 / len(rs)),
                 _fmt(sum(r["nonwear_s"] for r in rs) / 3600 / len(rs)),
                 _fmt(100 * float(np.mean(comp)) if comp else None) + " %"] + [_fmt(v, ".2f") for v in rmse]
        out.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


STYLE = """body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px;color:#222}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}
th{background:#f0f0f0}td:first-child,td:nth-child(2){text-align:left}img{max-width:100%;border:1px solid #eee}
.note{color:#555;font-size:13px}"""


def write_report(study: Study) -> Path:
    """Write ``report/index.html`` and its PNGs (replacing an earlier report's files of the same names)."""
    recs, missing = load_results(study)
    if not recs:
        raise UserError(f"{study.root}: no recording has results yet; run `gyrofree study run {study.root}` first")
    from toolkit.safe_output import Outputs, leftovers
    from toolkit.study.manifest import keep_leftovers

    out = study.report_dir
    out.mkdir(parents=True, exist_ok=True)
    rows = catalog_rows(study, recs)
    files = Outputs(force=True)
    names = ["index.html", "wear-per-day.png", "accuracy.png"] + [
        f"wear-{rr.spec.subject}-{rr.spec.session}.png" for rr in recs]
    keep_leftovers(study.root, [x for n in names for x in leftovers(out / n)])
    try:
        _report(study, recs, missing, rows, out, files)
    except BaseException:
        files.discard()
        raise
    return files.commit()[-1]


def _report(study: Study, recs: list[RecordingResults], missing: list[str], rows: list[dict[str, Any]], out: Path,
            files: Any) -> None:
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(study.name)} – gyrofree "
             f"study report</title><style>{STYLE}</style></head><body>",
             f"<h1>Study {html.escape(study.name)}</h1>"]
    if study.description:
        parts.append(f"<p>{html.escape(study.description)}</p>")
    parts.append(f"<p class='note'>{len(recs)} recordings, {len(rows)} sensor recordings"
                 + (f"; not yet complete: {html.escape(', '.join(missing))}" if missing else "") + ".</p>")
    parts += ["<h2>Summary</h2>", summary_table(rows),
              "<p class='note'>worn / not worn: hours per sensor (mean over the recording's sensors); "
              "completeness: received over expected samples within each day's recorded span; RMSE: total "
              "orientation error against the reference, pooled over sensors and days.</p>"]
    wear_per_day_figure(rows, files.reserve(out / "wear-per-day.png"))
    parts += ["<h2>Wear time per day</h2>", "<img src='wear-per-day.png' alt='wear time per subject and day'>"]
    acc = accuracy_figure(rows, files.reserve(out / "accuracy.png"))
    if acc is None:
        files.forget(out / "accuracy.png")
    parts.append("<h2>Accuracy per estimator</h2>")
    parts.append("<img src='accuracy.png' alt='accuracy per estimator'>" if acc else
                 "<p>No recording has a reference orientation: nothing to score.</p>")
    parts.append("<h2>Wear, completeness and gaps per subject and day</h2>")
    parts.append(f"<p class='note'>Non-wear (GGIR, van Hees et al. 2013): a {BLOCK_S // 60}-minute block is not "
                 f"worn when, over the {WINDOW_S // 60}-minute window centred on it, at least {MIN_AXES} of the "
                 f"3 accelerometer axes have a standard deviation below {SD_CRITERION_G * 1000:g} mg and a range "
                 f"below {RANGE_CRITERION_G * 1000:g} mg. Red marks: gaps of at least {MIN_GAP_S:g} s.</p>")
    for rr in recs:
        name = f"wear-{rr.spec.subject}-{rr.spec.session}.png"
        wear_figure(rr, files.reserve(out / name))
        parts += [f"<h3>{html.escape(rr.spec.key)}</h3>",
                  f"<img src='{html.escape(name)}' alt='wear and completeness of {html.escape(rr.spec.key)}'>"]
    parts.append("</body></html>\n")
    with files.open(out / "index.html") as f:
        f.write("\n".join(parts).encode())
