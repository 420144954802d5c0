"""``gyrofree export``: archive topics -> Parquet (one row per sample)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from toolkit.cli.common import console, out, parse_time, user_errors
from toolkit.export.parquet import export


def register(app: typer.Typer) -> None:
    @app.command("export")
    @user_errors
    def export_cmd(
        inputs: list[Path] = typer.Argument(..., help="Archive file(s), a folder or a glob (one recording)."),
        output: Path = typer.Option(..., "-o", "--output", help="OUT.parquet for one topic, or a folder."),
        topic: list[str] = typer.Option(None, "--topic", help="Topic(s) to export (default: every imu and "
                                        "orientation topic)."),
        start: str = typer.Option(None, "--start", help="Window start (ISO 8601 or ns)."),
        end: str = typer.Option(None, "--end", help="Window end (ISO 8601 or ns)."),
        force: bool = typer.Option(False, "--force", help="Replace existing files."),
        quiet: bool = typer.Option(False, "--quiet", "-q"),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
    ) -> None:
        """Write a flat Parquet table per topic: timestamp_ns, acc_*, gyr_*, mag_* or qw qx qy qz."""
        written = export(inputs, output, topic or None, force=force, start_ns=parse_time(start, "--start"),
                         end_ns=parse_time(end, "--end"))
        if as_json:
            out.print_json(json.dumps({"outputs": written}))
        elif not quiet:
            for p, n in written.items():
                console.print(f"wrote {p} ({n} rows)")
