"""``gyrofree convert``: raw recordings -> one MCAP archive (or one per day/hour with ``--split``)."""

from __future__ import annotations

import glob
import json
from pathlib import Path

import typer

from converters import registry
from converters.registry import ConvertOptions
from toolkit.archive.writer import SplitArchiveWriter
from toolkit.cli.common import console, out, parse_time, user_errors, warn
from toolkit.errors import UserError

# Files in a folder that describe the recording (or the study) rather than hold it.
_SIDE_SUFFIXES = {".xml", ".toml", ".json", ".md", ".py", ".license", ".pdf", ".png", ".jpg"}


def expand_inputs(inputs: list[str]) -> list[tuple[Path, bool]]:
    """Files, folders (their regular, non-hidden files) and globs -> unique ``(path, named)`` pairs.

    ``named`` is True for a file the user named (or a glob matched) and False for one found in a folder:
    a named file that is no known format is an error, a folder's side file (notes, scripts, legends) is
    skipped.
    """
    found: list[tuple[Path, bool]] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            inside = sorted(x for x in p.iterdir() if x.is_file() and not x.name.startswith(".")
                            and x.suffix.lower() not in _SIDE_SUFFIXES
                            and not x.name.upper().startswith(("LICENSE", "README", "NOTICE")))
            if not inside:
                raise UserError(f"{p}: folder holds no recording file")
            found += [(x, False) for x in inside]
        elif p.exists():
            found.append((p, True))
        elif any(c in item for c in "*?["):
            matched = sorted(Path(x) for x in glob.glob(item) if Path(x).is_file())
            if not matched:
                raise UserError(f"{item}: no file matches")
            found += [(x, True) for x in matched]
        else:
            raise UserError(f"{p}: no such file or folder")
    unique: dict[Path, tuple[Path, bool]] = {}
    for path, named in found:
        key = path.resolve()
        prev = unique.get(key)
        unique[key] = (path, named or (prev[1] if prev else False))
    return list(unique.values())


def group_by_format(inputs: list[tuple[Path, bool]], fmt: str) -> tuple[registry.Converter, list[Path],
                                                                         list[Path]]:
    """The converter for the inputs, the files it gets, and the folder files skipped as no known format."""
    if fmt != "auto":
        conv = registry.get(fmt)
        for p, _ in inputs:
            registry.read_head(p)  # readable?
        return conv, [p for p, _ in inputs], []
    kinds: dict[str, list[Path]] = {}
    convs = {}
    skipped: list[Path] = []
    for p, named in inputs:
        try:
            c = registry.detect(p)
        except UserError:
            if named:
                raise
            skipped.append(p)
            continue
        kinds.setdefault(c.name, []).append(p)
        convs[c.name] = c
    if not kinds:
        raise UserError(f"no recording gyrofree knows among {', '.join(str(p) for p in skipped)}; "
                        "name a file to see what was expected")
    if len(kinds) > 1:
        listing = "; ".join(f"{k}: {', '.join(x.name for x in v)}" for k, v in kinds.items())
        raise UserError(f"inputs are of several formats ({listing}); convert each recording separately")
    name = next(iter(kinds))
    return convs[name], kinds[name], skipped


def run_convert(inputs: list[str], output: Path, *, fmt: str = "auto", options: ConvertOptions | None = None,
                split: str = "none", force: bool = False, quiet: bool = False) -> dict:
    """Convert ``inputs`` into ``output``; returns a summary (paths, sensors, samples, warnings)."""
    options = options or ConvertOptions()
    paths = expand_inputs(inputs)
    if fmt == "auto" and options.mapping is not None:
        fmt = "generic-csv"  # a column mapping only means something to the generic converter
    conv, paths, skipped = group_by_format(paths, fmt)
    rec = conv.convert(paths, options)
    if options.subject:
        rec.info.subject = options.subject
    from toolkit.archive.topics import sanitize_name

    rec.info.subject = sanitize_name(rec.info.subject)
    with SplitArchiveWriter(output, rec.info, rec.sensors, split=split, force=force,
                            inputs=[*paths, *skipped, *(p for p in (options.mapping, options.placement) if p)]) as w:
        if options.attach_source:
            for p in paths:
                w.attach(p.name, p.read_bytes(), "text/plain" if p.suffix.lower() in (".txt", ".csv") else
                         "application/octet-stream")
        for name, data in rec.attachments:
            w.attach(name, data)
        w.write_all(rec.blocks)
    written = w.paths
    summary = {
        "outputs": [str(p) for p in written],
        "format": conv.name,
        "inputs": [str(p) for p in paths],
        "subject": rec.info.subject,
        "sensors": [s.name for s in rec.sensors],
        "warnings": list(rec.info.warnings),
        "skipped": [str(p) for p in skipped],
    }
    return summary


def register(app: typer.Typer) -> None:
    @app.command("convert")
    @user_errors
    def convert(
        inputs: list[str] = typer.Argument(..., help="Recording files, folders or globs (one recording)."),
        output: Path = typer.Option(..., "-o", "--output", help="Output archive (.mcap)."),
        fmt: str = typer.Option("auto", "--format", help="Input format, or auto to detect it from the content."),
        subject: str = typer.Option(None, "--subject", help="Subject name (a topic segment)."),
        start: str = typer.Option(None, "--start", help="Absolute start time (ISO 8601) when files carry none."),
        rate: float = typer.Option(None, "--rate", help="Sample rate in Hz when neither header nor counters say."),
        global_frame: str = typer.Option(None, "--global-frame", help="Override the export's global frame: "
                                         "ENU, NWU or NED."),
        placement: Path = typer.Option(None, "--placement", help="Body placement mapping (OpenSense "
                                       "myIMUMappings.xml or TOML)."),
        mapping: Path = typer.Option(None, "--mapping", help="Column mapping (TOML) for --format generic-csv."),
        keep_personal: bool = typer.Option(False, "--keep-personal-metadata",
                                           help="Keep names and paths found in the source metadata."),
        attach_source: bool = typer.Option(False, "--attach-source", help="Attach the original files."),
        split: str = typer.Option("none", "--split", help="One archive per day, per hour, or none."),
        force: bool = typer.Option(False, "--force", help="Replace an existing output."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but errors."),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
    ) -> None:
        """Convert raw recordings (Xsens MT Manager, Xsens DOT, MVN, BROAD, APDM, OPPORTUNITY, CSV) to MCAP."""
        if global_frame is not None and global_frame.upper() not in ("ENU", "NWU", "NED"):
            raise UserError(f"--global-frame {global_frame!r}: expected ENU, NWU or NED")
        if rate is not None and not rate > 0:
            raise UserError(f"--rate {rate}: expected a positive sample rate in Hz")
        for p, what in ((placement, "--placement"), (mapping, "--mapping")):
            if p is not None and not p.is_file():
                raise UserError(f"{what} {p}: no such file")
        opts = ConvertOptions(
            subject=subject,
            start_ns=parse_time(start, "--start"),
            rate_hz=rate,
            global_frame=global_frame.upper() if global_frame else None,
            placement=placement,
            mapping=mapping,
            keep_personal_metadata=keep_personal,
            attach_source=attach_source,
        )
        summary = run_convert(inputs, output, fmt=fmt, options=opts, split=split, force=force, quiet=quiet)
        for w in summary["warnings"] if not quiet else []:
            warn(w)
        if summary["skipped"] and not quiet:
            console.print(f"skipped (no recording format): {', '.join(summary['skipped'])}")
        if as_json:
            out.print_json(json.dumps(summary))
        elif not quiet:
            console.print(f"wrote {', '.join(summary['outputs'])} ({summary['format']}, "
                          f"{len(summary['sensors'])} sensor(s): {', '.join(summary['sensors'])})")
