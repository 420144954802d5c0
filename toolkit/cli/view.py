"""``gyrofree view``: archives -> a Rerun recording (``.rrd``), optionally opened in the native or web viewer."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import typer

from toolkit.cli.common import console, user_errors
from toolkit.cli.progress import cli_progress
from toolkit.conventions import parse_time
from toolkit.errors import ParameterError
from toolkit.inputs import archive_paths


def _split_list(values: list[str] | None) -> list[str] | None:
    if not values:
        return None
    out = [x.strip() for v in values for x in v.split(",") if x.strip()]
    return out or None


def register(app: typer.Typer) -> None:
    @app.command("view")
    @user_errors(flags={"split": "--split-rrd", "estimates": "--estimate", "sensors": "--sensors",
                        "max_rrd_bytes": "--max-rrd-size"})
    def view(
        inputs: list[Path] = typer.Argument(..., help="Archive files, folders of .mcap or globs (one recording)."),
        rrd: Path | None = typer.Option(None, "--rrd", help="Output .rrd (default: <first input>.rrd here; a "
                                        "temporary file with --spawn/--serve-web)."),
        spawn: bool = typer.Option(False, "--spawn", help="Open the written .rrd in Rerun's native viewer."),
        serve_web: bool = typer.Option(False, "--serve-web", help="Serve the .rrd to Rerun's web viewer (runs until "
                                       "Ctrl-C)."),
        bind: str = typer.Option("127.0.0.1", "--bind", help="Address the web viewer listens on (--serve-web)."),
        web_port: int = typer.Option(9090, "--web-port", help="HTTP port of the web viewer."),
        grpc_port: int = typer.Option(9876, "--grpc-port", help="gRPC port the web viewer reads from."),
        sensors: list[str] | None = typer.Option(None, "--sensors", help="Sensors to show (repeat or comma list)."),
        start: str | None = typer.Option(None, "--start", help="Full-rate window start (ISO 8601, UTC if naive)."),
        end: str | None = typer.Option(None, "--end", help="Full-rate window end (default: start + --window)."),
        window: float = typer.Option(3600.0, "--window", help="Default full-rate window length in seconds."),
        split_rrd: str = typer.Option("none", "--split-rrd", help="none | day: one .rrd per UTC day, each with the "
                                      "whole overview."),
        reference: str = typer.Option("reference", "--reference", help="Orientation source estimates are compared "
                                      "with."),
        estimate: list[str] | None = typer.Option(None, "--estimate", help="Estimates to compare (default: all)."),
        overview_interval: float | None = typer.Option(None, "--overview-interval", help="Overview bin width in s "
                                                       "(default: automatic, 60 s for long recordings)."),
        no_overview: bool = typer.Option(False, "--no-overview", help="Skip the overview of the whole span."),
        max_rrd_size: str = typer.Option("1GB", "--max-rrd-size", help="Size budget of every .rrd (e.g. 500MB, "
                                         "2GB; 0 = none): a larger estimate is refused before writing."),
        full_rate_max: float = typer.Option(7200.0, "--full-rate-max", help="Windows up to this many seconds at "
                                            "full rate; longer ones (a day) in 1-s min/mean/max envelopes."),
        first_tab: str | None = typer.Option(None, "--tab", help="Tab the viewer opens on: Trial, Errors, "
                                             "'Error split' or Overview."),
        force: bool = typer.Option(False, "--force", help="Replace an existing .rrd."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress and no report, only errors."),
    ) -> None:
        """Write a Rerun recording of signals, orientations, body, error timelines, gaps and an overview."""
        from toolkit.view import ViewOptions
        from toolkit.view.blueprint import TAB_NAMES
        from toolkit.view.rrd_budget import parse_size, size_text
        from toolkit.view.serve import Stopped, spawn_viewer
        from toolkit.view.serve import serve_web as run_web_viewer

        if split_rrd not in ("none", "day"):
            raise ParameterError("split", "expected none or day", split_rrd)
        if window <= 0:
            raise ParameterError("window_s", "expected a positive number of seconds", window)
        if first_tab is not None and first_tab not in TAB_NAMES:
            raise ParameterError("first_tab", f"expected one of {', '.join(TAB_NAMES)}", first_tab)
        try:
            budget = None if max_rrd_size.strip() in ("0", "none") else parse_size(max_rrd_size)
        except ValueError:
            raise ParameterError("max_rrd_bytes", "expected a size such as 500MB or 2GB", max_rrd_size) from None
        temp_dir: Path | None = None
        if rrd is None:
            stem = archive_paths(inputs)[0].stem  # the first archive a glob or folder names, not the pattern
            if spawn or serve_web:
                temp_dir = Path(tempfile.mkdtemp(prefix="gyrofree-view-"))
                rrd = temp_dir / f"{stem}.rrd"
            else:
                rrd = Path(f"{stem}.rrd")
        opts = ViewOptions(
            sensors=_split_list(sensors), start_ns=parse_time(start, "start_ns"), end_ns=parse_time(end, "end_ns"),
            window_s=window, split=split_rrd, reference=reference, estimates=_split_list(estimate),
            overview=not no_overview, overview_interval_s=overview_interval, force=force,
            max_rrd_bytes=budget, full_rate_max_s=full_rate_max, first_tab=first_tab, progress=cli_progress(quiet),
        )
        from toolkit.pipeline import view as view_stage

        try:
            result = view_stage(inputs, rrd, opts)
        except BaseException:
            if temp_dir is not None:
                shutil.rmtree(temp_dir, ignore_errors=True)
            raise
        paths, dropped = result.paths, result.dropped_samples
        if dropped:
            console.print("warning: samples that go back in time (duplicated or out-of-order blocks in the archive) "
                          "were left out: " + ", ".join(f"{s} {n}" for s, n in dropped.items()))
        for p in paths:
            f = result.files.get(str(p), {})
            if f and not quiet:
                console.print(f"{p}: {f['resolution']}, estimated {size_text(f['estimated_bytes'])}, wrote "
                              f"{size_text(p.stat().st_size)}", markup=False)
            if budget is not None and p.stat().st_size > budget:
                console.print(f"warning: {p} is {size_text(p.stat().st_size)}, over the --max-rrd-size budget of "
                              f"{size_text(budget)} (the estimate was {size_text(f.get('estimated_bytes', 0))})",
                              markup=False)
        if not quiet:
            console.print(f"wrote {', '.join(str(p) for p in paths)} ({result.size_bytes / 1e6:.1f} MB) in "
                          f"{result.seconds:.1f} s", markup=False)
        if spawn:
            spawn_viewer(paths)
            console.print("opened the native viewer")
        if serve_web:
            status = 0
            try:
                status = run_web_viewer(paths, bind, web_port, grpc_port, on_ready=lambda url: console.print(
                    f"serving the web viewer at {url} (Ctrl-C stops it)", markup=False))
            except KeyboardInterrupt:
                console.print("stopped the web viewer")
                status = 130
            except Stopped as e:
                console.print(f"stopped the web viewer (signal {e.signum})")
                status = 128 + e.signum
            finally:
                if temp_dir is not None:
                    shutil.rmtree(temp_dir, ignore_errors=True)
            if status:
                raise typer.Exit(status)
            return
        if not spawn and not serve_web and not quiet:
            console.print(f"open it with: rerun {' '.join(str(p) for p in paths)}")
