"""``gyrofree demo``: the whole pipeline on the bundled sample (a 3-sensor Xsens MTw Awinda trial).

convert -> process -> evaluate -> view, into one output folder; prints where everything went.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import typer

from toolkit.cli.common import console, user_errors, wide_console

SAMPLE_FILES = (
    "MT_012005D6_031-000_00B421AF.txt",
    "MT_012005D6_031-000_00B42263.txt",
    "MT_012005D6_031-000_00B4227B.txt",
)
DEMO_START = "2024-01-01T09:00:00Z"
"""The sample says ``Start Time: Unknown``: the demo states an explicit start rather than guess one."""


def sample_paths() -> list[Path]:
    """The bundled sample files (package data ``toolkit/data/sample``, Apache-2.0, from OpenSim)."""
    root = resources.files("toolkit") / "data" / "sample"
    return [Path(str(root / name)) for name in SAMPLE_FILES]


def run_demo(out_dir: Path, quiet: bool = False) -> dict[str, str]:
    from toolkit.cli.evaluate import table
    from toolkit.conventions import parse_time
    from toolkit.metrics.plot import plot_evaluation
    from toolkit.pipeline import ConvertOptions, ProcessOptions, ViewOptions, convert, evaluate, process, view

    out_dir.mkdir(parents=True, exist_ok=True)
    raw = out_dir / "demo.mcap"
    est = out_dir / "demo.processed.mcap"
    rrd = out_dir / "demo.rrd"
    report_json = out_dir / "accuracy.json"
    plot = out_dir / "accuracy.png"

    def say(msg: str) -> None:
        if not quiet:
            console.print(msg, markup=False)

    convert(sample_paths(), raw, ConvertOptions(subject="demo", start_ns=parse_time(DEMO_START), force=True))
    say(f"1/4 converted the bundled Xsens trial -> {raw}")
    report = process(raw, est, ProcessOptions(force=True))
    names = ", ".join(sorted({c.source for c in report.channels}))
    say(f"2/4 added orientation estimates ({names}) -> {est}")
    ev = evaluate(est).evaluation
    report_json.write_text(json.dumps(ev.as_dict(), indent=2) + "\n", encoding="utf-8")
    plot_evaluation(ev, plot, title="demo: estimates vs the Xsens filter")
    if not quiet:
        wide_console(stderr=True).print(table(ev))
    say(f"3/4 evaluated against the Xsens filter -> {report_json}, {plot}")
    view(est, rrd, ViewOptions(force=True))
    say(f"4/4 wrote the Rerun recording -> {rrd}")
    return {"archive": str(raw), "processed": str(est), "report": str(report_json), "plot": str(plot),
            "rrd": str(rrd)}


def register(app: typer.Typer) -> None:
    @app.command("demo")
    @user_errors
    def demo(
        out_dir: Path = typer.Option(Path("gyrofree-demo"), "-o", "--out", help="Folder for the demo outputs."),
        quiet: bool = typer.Option(False, "--quiet", "-q"),
    ) -> None:
        """Run the whole pipeline on the bundled sample and say how to open the result."""
        paths = run_demo(out_dir, quiet)
        if not quiet:
            console.print(
                "\nOpen the Rerun recording with the viewer installed in the environment:\n"
                f"    .venv/bin/rerun {paths['rrd']}\n"
                f"or in a browser:  .venv/bin/gyrofree view {paths['processed']} --serve-web\n"
                f"Inspect the archive:  .venv/bin/gyrofree info {paths['processed']}\n"
                f"Open {paths['processed']} in Foxglove to see the raw channels and 3-D transforms."
            )
