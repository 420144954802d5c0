"""``gyrofree export``: archive topics -> Parquet (one row per sample) or OpenSim ``.sto`` (quaternions)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from toolkit.cli.common import console, out, user_errors
from toolkit.cli.progress import cli_progress
from toolkit.conventions import parse_time


def register(app: typer.Typer) -> None:
    @app.command("export")
    @user_errors(flags={"topics": "--topic", "sources": "--source", "format": "--format",
                        "ground": "--opensim-ground"})
    def export_cmd(
        inputs: list[Path] = typer.Argument(..., help="Archive file(s), a folder or a glob (one recording)."),
        output: Path = typer.Option(..., "-o", "--output", help="OUT.parquet / OUT.sto for one topic or source, "
                                    "or a folder."),
        fmt: str = typer.Option("parquet", "--format", help="parquet (flat table per topic) or sto (OpenSim/"
                                "OpenSense quaternion table per orientation source)."),
        topic: list[str] = typer.Option(None, "--topic", help="Parquet: topic(s) to export (default: every imu "
                                        "and orientation topic)."),
        source: list[str] = typer.Option(None, "--source", help="sto: orientation source(s) to export (default: "
                                         "all, one file each)."),
        opensim_ground: bool = typer.Option(False, "--opensim-ground", help="sto: rotate into OpenSim's y-up "
                                            "ground (then sensor_to_opensim_rotations = 0 0 0; default: ENU z up, "
                                            "sensor_to_opensim_rotations = -1.5707963 0 0)."),
        start: str = typer.Option(None, "--start", help="Window start (ISO 8601 or ns)."),
        end: str = typer.Option(None, "--end", help="Window end (ISO 8601 or ns)."),
        force: bool = typer.Option(False, "--force", help="Replace existing files."),
        quiet: bool = typer.Option(False, "--quiet", "-q"),
        as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
    ) -> None:
        """Write a flat Parquet table per topic (timestamp_ns, timestamp, sensor, source, acc_*, gyr_*, mag_* or
        qw qx qy qz), or an OpenSim .sto of quaternions per orientation source (--format sto)."""
        from toolkit.pipeline import ExportOptions
        from toolkit.pipeline import export as export_stage

        opts = ExportOptions(format=fmt, topics=topic or None, sources=source or None,
                             ground="opensim" if opensim_ground else "enu", start_ns=parse_time(start, "start_ns"),
                             end_ns=parse_time(end, "end_ns"), force=force, progress=cli_progress(quiet or as_json))
        written = export_stage(inputs, output, opts).outputs
        if as_json:
            out.print_json(json.dumps({"outputs": written}))
        elif not quiet:
            for p, n in written.items():
                console.print(f"wrote {p} ({n} rows)")
