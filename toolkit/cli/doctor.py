"""``gyrofree doctor FILE.mcap [--recover OUT.mcap]``: what a damaged or truncated archive holds, and its rescue.

Exit status: 0 the file is sound (or ``--recover`` wrote the new archive), 1 damage was found and reported,
2 the file is not an MCAP file at all / cannot be read / nothing is recoverable / the output is refused.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from toolkit.archive import metadata as md
from toolkit.archive.metadata import iso_from_ns
from toolkit.archive.recover import recover
from toolkit.archive.verify import ScanReport, scan, written_by_gyrofree
from toolkit.cli.common import console, out, styled, user_errors, warn
from toolkit.errors import UserError


def report(rep: ScanReport) -> dict[str, Any]:
    """A JSON-ready description of a scanned file."""
    span = rep.time_span()
    rec = rep.metadata_record(md.RECORDING)
    return {
        "path": str(rep.path),
        "bytes": rep.size,
        "mcap": rep.mcap,
        "library": rep.library,
        "gyrofree": written_by_gyrofree(rep),
        "complete": rep.complete,
        "readable_until": rep.readable_until,
        "chunks": {"usable": sum(1 for c in rep.chunks if c.usable), "damaged": len(rep.bad_chunks),
                   "without_crc": sum(1 for c in rep.chunks if c.crc == "none")},
        "span": None if span is None else {"start": iso_from_ns(span[0]), "end": iso_from_ns(span[1]),
                                           "duration_s": (span[1] - span[0]) / 1e9},
        "messages": rep.messages,
        "topics": rep.topic_counts(),
        "metadata": [name for name, _ in rep.metadata],
        "recording": None if rec is None else {k: rec[k] for k in ("subject", "session", "start_time", "converter")
                                               if k in rec},
        "attachments": [{"name": a.name, "bytes": a.size, "crc": a.crc} for a in rep.attachments],
        "data_crc": rep.data_crc,
        "summary_crc": rep.summary_crc,
        "problems": rep.problems,
        "sound": rep.complete and not rep.problems,
    }


def _show(r: dict[str, Any], quiet: bool, as_json: bool) -> None:
    """The report ``r`` as JSON (``--json``), as text, or not at all (``--quiet``)."""
    if quiet:
        return
    if as_json:
        out.print_json(json.dumps(r))
    else:
        _print(r)


def _print(r: dict[str, Any]) -> None:
    out.print(styled((r["path"], "bold"), f": {r['bytes']} bytes" + (f", written by {r['library']}" if r["library"]
                                                                     else "")))
    if not r["mcap"]:
        out.print(f"  state: {r['problems'][0]}")
        return
    if r["sound"]:
        state = "complete and sound (every CRC holds)"
    elif r["complete"]:
        state = "complete, but damaged"
    else:
        state = f"unfinished: readable until byte {r['readable_until']} (no footer: truncated or killed while written)"
    out.print(f"  state: {state}")
    c = r["chunks"]
    out.print(f"  chunks: {c['usable']} usable, {c['damaged']} damaged"
              + (f", {c['without_crc']} without CRC" if c["without_crc"] else ""))
    if r["span"]:
        s = r["span"]
        out.print(f"  time span of usable chunks: {s['start']} .. {s['end']} ({s['duration_s']:.3f} s)")
    out.print(f"  messages in usable chunks: {r['messages']}")
    for topic, n in r["topics"].items():
        out.print(f"    {topic}  {n}")
    if r["recording"]:
        out.print("  gyrofree metadata: " + ", ".join(f"{k} {v}" for k, v in r["recording"].items()))
    elif r["gyrofree"]:
        out.print("  gyrofree metadata: absent (it is written when the file is closed); --recover rebuilds it")
    else:
        out.print("  not a gyrofree archive (no gyrofree metadata or schemas)")
    for a in r["attachments"]:
        out.print(f"  attachment {a['name']} ({a['bytes']} bytes, CRC {a['crc']})")
    for p in r["problems"]:
        out.print(styled("  ", ("problem:", "yellow"), " ", p))


def register(app: typer.Typer) -> None:
    @app.command("doctor")
    @user_errors
    def doctor(
        file: Path = typer.Argument(..., help="An archive (.mcap, or a .mcap.incomplete left by a crash)."),
        recover_to: Path = typer.Option(None, "--recover", help="Write every usable chunk into this new archive."),
        force: bool = typer.Option(False, "--force", help="Replace an existing --recover output."),
        as_json: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but errors; the exit status "
                                   "tells the result."),
    ) -> None:
        """Report what a damaged or truncated archive holds; with --recover, rescue its complete chunks.

        Reads the file record by record from the start, checking every CRC, so it works on files whose
        summary or footer is missing.  Exit 0: sound (or recovered), 1: damage found, 2: unreadable.
        """
        if not file.exists():
            raise UserError(f"{file}: no such file")
        if recover_to is not None:
            res = recover(file, recover_to, force=force)
            r = report(res.scan)
            r["recovered"] = {"output": str(res.output), "messages": res.messages, "topics": res.per_topic,
                              "rebuilt_metadata": res.rebuilt_metadata, "warnings": res.warnings}
            _show(r, quiet, as_json)
            if not (quiet or as_json):
                console.print(f"recovered {res.messages} message(s) into {res.output}"
                              + (" (recording metadata rebuilt from the data)" if res.rebuilt_metadata else ""))
                for w in res.warnings:
                    warn(w)
            return
        rep = scan(file)
        r = report(rep)
        _show(r, quiet, as_json)
        if not rep.mcap:
            raise UserError(f"{file}: {rep.problems[0]}; expected an MCAP archive")
        if not r["sound"]:
            if not (as_json or quiet):
                console.print(f"damage found; `gyrofree doctor {file} --recover NEW.mcap` writes every usable "
                              "chunk into a new archive")
            raise typer.Exit(1)
