"""``gyrofree info``: what a recording holds (subject, sensors, span, rates, gaps, channels, sizes)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.table import Table

from toolkit.archive.metadata import dec, iso_from_ns
from toolkit.archive.reader import Archive
from toolkit.cli.common import out, styled, user_errors, warn


def summarize(archive: Archive) -> dict[str, Any]:
    """A JSON-ready summary of an archive (one or several files read as one recording)."""
    info = archive.info
    sensors = []
    for s in archive.sensors:
        st = archive.sensor_stats.get(s.name, {})
        first, last = st.get("first_ns"), st.get("last_ns")
        sensors.append({
            "name": s.name,
            "device_id": s.device_id,
            "product": s.product,
            "firmware": s.firmware,
            "placement": s.placement,
            "channels": list(s.channels),
            "nominal_rate_hz": s.nominal_rate_hz,
            "observed_rate_hz": st.get("observed_rate_hz"),
            "samples": st.get("samples", 0),
            "start": iso_from_ns(first),
            "end": iso_from_ns(last),
            "duration_s": (last - first) / 1e9 if first is not None and last is not None else 0.0,
            "gaps": st.get("gaps", 0),
            "gap_total_s": st.get("gap_total_s", 0.0),
            "storage": st.get("storage", {}),
        })
    # from the first sample to the last: the files' message times end at the last message's first sample
    ends = [st[k] for st in archive.sensor_stats.values() for k in ("first_ns", "last_ns") if st.get(k) is not None]
    start, end = min([archive.start_ns, *ends]), max([archive.end_ns, *ends])
    return {
        "files": [{"path": str(p), "bytes": p.stat().st_size} for p in archive.paths],
        "archive_version": archive.version,
        "subject": info.subject,
        "session": info.session,
        "start": iso_from_ns(info.start_ns),
        "clock_source": info.clock_source,
        "frame": info.frame,
        "source_frame": info.source_frame,
        "converter": f"{info.converter} {info.converter_version}".strip(),
        "sources": [s.__dict__ for s in info.sources],
        "warnings": info.warnings,
        "span": {"start": iso_from_ns(start), "end": iso_from_ns(end), "duration_s": (end - start) / 1e9},
        "sensors": sensors,
        "channels": [{"topic": c.topic, "schema": c.schema, "kind": c.kind, "messages": c.messages,
                      **_quantum(c.metadata)} for c in archive.channels()],
        "derived_channels": archive.channel_records,
    }


def _quantum(metadata: dict[str, str]) -> dict[str, Any]:
    """What a channel's metadata says it is stored at: ``quantum`` (``"1e-07"``, ``"exact"``, or per field for an
    imu channel) and, for an orientation, ``angle_error_max_rad`` (the worst-case rotation angle of that
    rounding; ``""`` when exact).  Nothing for channels that state none (transforms, events, v1 archives)."""
    if "quantum" not in metadata:
        return {}
    per_field = dec(metadata["quantum"])  # an imu channel's is JSON; an orientation's stays the text it is
    out: dict[str, Any] = {"quantum": per_field if isinstance(per_field, dict) else metadata["quantum"]}
    if "angle_error_max_rad" in metadata:
        out["angle_error_max_rad"] = metadata["angle_error_max_rad"]
    return out


def _stored_at(ch: dict[str, Any]) -> str:
    """The channels table's ``stored at`` cell: ``acc exact, gyr exact, mag 1e-06`` or ``1e-07 (≤ 2e-07 rad)``."""
    q = ch.get("quantum")
    if isinstance(q, dict):
        return ", ".join(f"{k} {v}" for k, v in q.items())
    if q is None:
        return ""
    bound = ch.get("angle_error_max_rad")
    return f"{q} (≤ {bound} rad)" if bound else str(q)


def _pairs(d: dict[str, Any], prefix: str = "") -> str:
    """``{"a": 1, "b": {"c": 2}}`` -> ``a=1, b.c=2``: a record for people, not JSON."""
    items = [_pairs(v, f"{prefix}{k}.") if isinstance(v, dict) else f"{prefix}{k}={v}" for k, v in sorted(d.items())]
    return ", ".join(i for i in items if i)


def _print(summary: dict[str, Any]) -> None:
    size = sum(f["bytes"] for f in summary["files"])
    out.print(styled((", ".join(f["path"] for f in summary["files"]), "bold"), f"  ({size / 1e6:.2f} MB)"))
    out.print(styled("subject ", (summary["subject"], "bold"),
                     f", session {summary['session']}" if summary["session"] else ""))
    out.print(f"start {summary['start']} (clock: {summary['clock_source'] or 'unknown'}), "
              f"span {summary['span']['duration_s']:.3f} s until {summary['span']['end']}")
    sf = summary["source_frame"]
    out.print(f"frame {summary['frame']} (y = magnetic north)" + (f"; source frame: {_pairs(sf)}" if sf else ""))
    out.print(f"converter {summary['converter']}; sources: "
              + ", ".join(f"{s['name']} ({s['size']} B, sha256 {s['sha256'][:12]}…)" for s in summary["sources"]))
    t = Table(title="sensors", show_lines=False)
    for col in ("sensor", "placement", "product", "channels", "rate (nominal/observed Hz)", "samples",
                "duration s", "gaps", "gap s"):
        t.add_column(col)
    for s in summary["sensors"]:
        nominal = f"{s['nominal_rate_hz']:g}" if s["nominal_rate_hz"] else "?"
        observed = f"{s['observed_rate_hz']:.3f}" if s["observed_rate_hz"] else "?"
        t.add_row(s["name"], s["placement"] or "-", s["product"] or "-", " ".join(s["channels"]),
                  f"{nominal} / {observed}", str(s["samples"]), f"{s['duration_s']:.3f}", str(s["gaps"]),
                  f"{s['gap_total_s']:.3f}")
    out.print(t)
    c = Table(title="channels")
    for col in ("topic", "schema", "messages", "stored at"):
        c.add_column(col)
    for ch in summary["channels"]:
        c.add_row(ch["topic"], ch["schema"], str(ch["messages"]), _stored_at(ch))
    out.print(c)
    for s in summary["sensors"]:
        if s["storage"]:
            parts = [f"{ch} " + ", ".join(f"{n} at {k if k == 'float64' else '1e-' + k}" for k, n in h.items())
                     for ch, h in s["storage"].items()]
            out.print(f"stored {s['name']}: " + "; ".join(parts), markup=False)
    for rec in summary["derived_channels"]:
        params = rec.get("parameters")
        out.print(f"derived {rec.get('topic', '?')}: {rec.get('estimator', '')}"
                  + (f" ({_pairs(params)})" if isinstance(params, dict) and params else ""))
    for w in summary["warnings"]:
        warn(w, out)


def register(app: typer.Typer) -> None:
    @app.command("info")
    @user_errors
    def info(
        inputs: list[Path] = typer.Argument(..., help="Archive file(s), a folder or a glob (one recording)."),
        as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
        verify: bool = typer.Option(False, "--verify", help="Check chunk CRCs and source checksums."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but errors; with --verify the "
                                   "exit status says whether the archive is sound (0) or damaged (1)."),
    ) -> None:
        """Summary of a recording: subject, sensors, time span, rates, gaps, channels, sizes."""
        with Archive(inputs) as a:
            summary = summarize(a)
        code = 0
        if verify:
            from toolkit.archive.verify import verify as run_verify

            report = run_verify([Path(p["path"]) for p in summary["files"]])
            summary["verify"] = report.as_dict() if hasattr(report, "as_dict") else report
            ok = report.ok if hasattr(report, "ok") else bool(report.get("ok"))
            code = 0 if ok else 1
        if quiet:
            pass
        elif as_json:
            out.print_json(json.dumps(summary, default=str))
        else:
            _print(summary)
            if verify:
                out.print(report.text() if hasattr(report, "text") else str(summary["verify"]))
                out.print(f"verify: {'OK' if code == 0 else 'FAILED'}")
        if code:
            raise typer.Exit(code)
