"""``catalog.parquet``: one row per subject x session x sensor, built from the results of ``study run``.

Columns (types as Arrow writes them; DuckDB and polars read them as they are)::

    study, subject, session, sensor, placement, device_id     string
    start, end                timestamp[ns, tz=UTC]  first and last sample of the sensor
    span_s                    float64   end - start in s
    nominal_rate_hz, observed_rate_hz   float64 (null when unknown)
    samples, gaps             int64     samples received; gaps (steps > 1.5 sample periods)
    gap_total_s               float64   time missing inside the span, s
    worn_s, nonwear_s         float64   time covered by samples in worn / non-wear 15-min blocks, s
    wear_per_day              list<struct<day: date32, worn_s, nonwear_s, observed_s: float64,
                                          completeness: float64>>   per UTC day; completeness = samples /
                                          (rate x the part of the day inside the sensor's span)
    channels, estimators      list<string>
    accuracy                  list<struct<estimator: string, scored: int64, deviation_mean_deg,
                                          deviation_std_deg, total_rmse_deg, heading_rmse_deg,
                                          inclination_rmse_deg, correlation, delay_ms: float64>>
                                          (pooled over the days; empty without a reference)
    archives, archive_sha256, processed, processed_sha256   list<string>: the files (relative to the study
                                          folder) in time order and their sha256

Example (DuckDB): ``SELECT subject, sensor, unnest(wear_per_day, recursive := true) FROM 'catalog.parquet'``.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.conventions import NS_PER_S
from toolkit.errors import InputFormatError, UserError
from toolkit.study import manifest as mf
from toolkit.study.config import RecordingSpec, Study
from toolkit.study.tasks import convert_manifest_path, day_manifest_path, output_name
from toolkit.study.wear import DAY_NS

ACCURACY_FIELDS = ("deviation_mean_deg", "deviation_std_deg", "total_rmse_deg", "heading_rmse_deg",
                   "inclination_rmse_deg", "correlation", "delay_ms")


@dataclass
class RecordingResults:
    """A recording's per-day results (``results/<subject>/<name>.json``) in time order."""

    spec: RecordingSpec
    days: list[dict[str, Any]]
    """The result documents; each has ``archive`` and ``processed`` with ``path`` and ``sha256``."""


def _read_results(path: Path, root: Path) -> dict[str, Any]:
    """One day's results document; an InputFormatError naming the file (line and column when it is not
    JSON) when it is damaged: ``study run`` writes it again (its manifest no longer matches)."""
    again = f"`gyrofree study run {root}` writes it again"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise InputFormatError(path, f"not UTF-8 text ({e.reason}); {again}") from None
    except json.JSONDecodeError as e:
        raise InputFormatError(path, f"not valid JSON ({e.msg}); {again}", line=e.lineno, column=e.colno) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("processed"), dict):
        raise InputFormatError(path, f"expected a JSON object with a recording day's results; {again}")
    return doc


def load_results(study: Study) -> tuple[list[RecordingResults], list[str]]:
    """Every recording whose run is complete (convert and all day tasks up to their manifests), and the
    ``<subject>/<session>`` of those that are not."""
    done, missing = [], []
    for spec in study.recordings:
        conv = mf.read_manifest(convert_manifest_path(study.root, spec))
        if not conv:
            missing.append(spec.key)
            continue
        days = []
        for a in conv.get("outputs", []):
            name = output_name(a["path"])
            man = mf.read_manifest(day_manifest_path(study.root, spec.subject, name))
            res = study.root / "results" / spec.subject / f"{name}.json"
            if not man or not res.is_file():
                days = None
                break
            doc = _read_results(res, study.root)
            doc["archive"] = a
            doc["processed"] = next((o for o in man["outputs"] if o["path"].endswith(".mcap")), doc["processed"])
            days.append(doc)
        if days is None:
            missing.append(spec.key)
        else:
            done.append(RecordingResults(spec, days))
    return done, missing


def per_day(sensor_days: list[dict[str, Any]], rate: float, first_ns: int, last_ns: int) -> list[dict[str, Any]]:
    """Per UTC day of a sensor: worn, non-wear and observed seconds, and completeness (samples over the
    samples expected at ``rate`` in the part of the day inside ``[first_ns, last_ns]``)."""
    acc: dict[int, list[float]] = {}
    for s in sensor_days:
        b = s.get("blocks")
        if not b:
            continue
        t0 = int(b["origin_ns"])
        step = int(b["block_s"]) * NS_PER_S
        for i, (n, worn, nw) in enumerate(zip(b["samples"], b["worn_s"], b["nonwear"], strict=True)):
            day = (t0 + i * step) // DAY_NS
            a = acc.setdefault(day, [0.0, 0.0, 0.0])
            a[0] += worn
            a[1] += (n / rate if rate > 0 else 0.0) if nw else 0.0
            a[2] += n
    out = []
    for day in sorted(acc):
        worn, nonwear, n = acc[day]
        lo, hi = max(first_ns, day * DAY_NS), min(last_ns, (day + 1) * DAY_NS)
        expected = rate * max(hi - lo, 0) / NS_PER_S + 1 if rate > 0 else 0.0
        out.append({"day": dt.date(1970, 1, 1) + dt.timedelta(days=int(day)), "worn_s": round(worn, 6),
                    "nonwear_s": round(nonwear, 6), "observed_s": round(n / rate, 6) if rate > 0 else None,
                    "completeness": round(min(n / expected, 1.0), 6) if expected > 0 else None})
    return out


def accuracy(days: list[dict[str, Any]], sensor: str) -> list[dict[str, Any]]:
    """Scores of each estimate of ``sensor`` pooled over the days (``toolkit.metrics.summary.combine``)."""
    from toolkit.metrics.summary import combine

    per: dict[str, list[dict[str, Any]]] = {}
    for d in days:
        ev = d.get("evaluation") or {}
        for name, r in (ev.get("sensors", {}).get(sensor) or {}).items():
            per.setdefault(name, []).append(r)
    out = []
    for name in sorted(per):
        c = combine(per[name])
        row = {"estimator": name, "scored": int(c.get("scored") or 0)}
        for k in ACCURACY_FIELDS:
            v = c.get(k)
            row[k] = None if v is None or not np.isfinite(v) else float(v)
        out.append(row)
    return out


def catalog_rows(study: Study, recordings: list[RecordingResults]) -> list[dict[str, Any]]:
    """The catalog's rows as dicts (see the module doc)."""
    rows = []
    for rr in recordings:
        spec, days = rr.spec, rr.days
        sensors: list[str] = []
        for d in days:
            sensors += [s for s in d["sensors"] if s not in sensors]
        for sensor in sensors:
            parts = [d["sensors"][sensor] for d in days if sensor in d["sensors"]]
            firsts = [p["first_ns"] for p in parts if p.get("first_ns") is not None]
            lasts = [p["last_ns"] for p in parts if p.get("last_ns") is not None]
            info = parts[0]
            rate = float(info.get("nominal_rate_hz") or info.get("observed_rate_hz") or 0.0)
            observed = [p["observed_rate_hz"] for p in parts if p.get("observed_rate_hz")]
            first, last = (min(firsts), max(lasts)) if firsts else (None, None)
            wear = per_day(parts, rate, first, last) if first is not None else []
            rows.append({
                "study": study.name, "subject": spec.subject, "session": spec.session, "sensor": sensor,
                "placement": info.get("placement") or "", "device_id": info.get("device_id") or "",
                "start": first, "end": last,
                "span_s": (last - first) / NS_PER_S if first is not None else None,
                "nominal_rate_hz": info.get("nominal_rate_hz"),
                "observed_rate_hz": float(np.median(observed)) if observed else None,
                "samples": int(sum(int(p.get("samples") or 0) for p in parts)),
                "gaps": int(sum(int(p.get("gaps") or 0) for p in parts)),
                "gap_total_s": float(sum(float(p.get("gap_total_s") or 0.0) for p in parts)),
                "worn_s": float(sum(w["worn_s"] for w in wear)),
                "nonwear_s": float(sum(w["nonwear_s"] for w in wear)),
                "wear_per_day": wear,
                "channels": list(info.get("channels") or []),
                "estimators": sorted({e for d in days for e in d.get("estimators", {}).get(sensor, [])}),
                "accuracy": accuracy(days, sensor),
                "archives": [d["archive"]["path"] for d in days],
                "archive_sha256": [d["archive"]["sha256"] for d in days],
                "processed": [d["processed"]["path"] for d in days],
                "processed_sha256": [d["processed"].get("sha256", "") for d in days],
            })
    return rows


def schema() -> Any:
    import pyarrow as pa

    f64, s = pa.float64(), pa.string()
    day = pa.struct([("day", pa.date32()), ("worn_s", f64), ("nonwear_s", f64), ("observed_s", f64),
                     ("completeness", f64)])
    acc = pa.struct([("estimator", s), ("scored", pa.int64())] + [(k, f64) for k in ACCURACY_FIELDS])
    ts = pa.timestamp("ns", tz="UTC")
    return pa.schema([("study", s), ("subject", s), ("session", s), ("sensor", s), ("placement", s),
                      ("device_id", s), ("start", ts), ("end", ts), ("span_s", f64), ("nominal_rate_hz", f64),
                      ("observed_rate_hz", f64), ("samples", pa.int64()), ("gaps", pa.int64()),
                      ("gap_total_s", f64), ("worn_s", f64), ("nonwear_s", f64), ("wear_per_day", pa.list_(day)),
                      ("channels", pa.list_(s)), ("estimators", pa.list_(s)), ("accuracy", pa.list_(acc)),
                      ("archives", pa.list_(s)), ("archive_sha256", pa.list_(s)), ("processed", pa.list_(s)),
                      ("processed_sha256", pa.list_(s))])


def write_catalog(study: Study) -> tuple[Path, int, list[str]]:
    """Write ``catalog.parquet`` (atomically); returns its path, its row count and the recordings left out
    because their run is incomplete.  Raises UserError when no recording is complete."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    recs, missing = load_results(study)
    if not recs:
        raise UserError(f"{study.root}: no recording has results yet; run `gyrofree study run {study.root}` first")
    from toolkit.safe_output import Outputs, leftovers

    table = pa.Table.from_pylist(catalog_rows(study, recs), schema=schema())
    path = study.catalog_path
    mf.keep_leftovers(study.root, leftovers(path))
    with Outputs(force=True) as out:
        pq.write_table(table, out.reserve(path))
    return path, table.num_rows, missing
