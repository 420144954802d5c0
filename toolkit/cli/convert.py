"""``gyrofree convert``: raw recordings -> one MCAP archive (or one per day/hour with ``--split``)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from toolkit.cli.common import console, out, user_errors, warn
from toolkit.conventions import parse_time
from toolkit.pipeline import ConvertOptions, convert


def register(app: typer.Typer) -> None:
    @app.command("convert")
    @user_errors(flags={"format": "--format", "keep_personal_metadata": "--keep-personal-metadata"})
    def convert_cmd(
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
        quantum: str = typer.Option("", "--quantum", help="Store channels at a quantum: acc=1e-6,gyr=1e-6,"
                                    "mag=1e-6,orientation=1e-7 (powers of ten, or exact). Default: sensor "
                                    "channels exact (a text export at its printed precision), orientations 1e-7."),
    ) -> None:
        """Convert raw recordings (Xsens MT Manager, Xsens DOT, MVN, BROAD, APDM, OPPORTUNITY, CSV) to MCAP."""
        opts = ConvertOptions(
            subject=subject, start_ns=parse_time(start, "start_ns"), rate_hz=rate, global_frame=global_frame,
            placement=placement, mapping=mapping, keep_personal_metadata=keep_personal,
            attach_source=attach_source, format=fmt, split=split, force=force, quantum=quantum,
        )
        result = convert(inputs, output, opts)
        for w in result.warnings if not quiet else []:
            warn(w)
        if result.skipped and not quiet:
            console.print(f"skipped (no recording format): {', '.join(str(p) for p in result.skipped)}")
        if as_json:
            out.print_json(json.dumps(result.as_dict()))
        elif not quiet:
            console.print(f"wrote {', '.join(str(p) for p in result.outputs)} ({result.format}, "
                          f"{len(result.sensors)} sensor(s): {', '.join(result.sensors)})")
