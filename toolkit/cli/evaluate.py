"""``gyrofree evaluate``: measure orientation estimates against the reference (docs/design.md, "The stages")."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.table import Table

from toolkit.cli.common import console, out, user_errors
from toolkit.cli.progress import cli_progress
from toolkit.errors import ParameterError
from toolkit.inputs import archive_paths
from toolkit.metrics.evaluate import Evaluation
from toolkit.pipeline import EvaluateOptions, evaluate
from toolkit.safe_output import Outputs


def _fmt(v: Any, spec: str = ".2f") -> str:
    return "–" if v is None else format(v, spec)


def _delay(r: dict[str, Any]) -> str:
    """The delay cell: ms, or the search limit it hit (no measurement), or how many sensors hit it."""
    if r.get("delay_at_limit"):
        limit = r.get("max_lag_ms")
        return f"at ±{limit:.0f} limit" if limit is not None else "at limit"
    text = _fmt(r.get("delay_ms"), ".1f")
    hit = r.get("delay_at_limit_sensors")
    return f"{text} ({hit} at limit)" if hit else text


def table(ev: Evaluation) -> Table:
    """The rich table of an evaluation: one row per sensor and estimate, then the pooled rows."""
    aligned = ev.align == "heading"
    t = Table(title=f"estimates vs {ev.reference}" + (" (movement phase only)" if ev.movement_mask else "")
              + (", heading aligned" if aligned else ""),
              caption="dev.: deviation angle mean ± std; corr.: mean Pearson r of the R elements; RMSE: total, "
              "head.: heading, incl.: inclination RMSE; delay > 0: the estimate lags"
              + ("; offset: heading of the reference's frame removed (estimate ≈ rotated reference)" if aligned
                 else ""))
    cols = [("sensor", "left"), ("estimate", "left"), ("scored", "right"), ("dev. °", "right"), ("corr.", "right"),
            ("RMSE °", "right"), ("head. °", "right"), ("incl. °", "right"), ("delay ms", "right")]
    if aligned:
        cols.append(("offset °", "right"))
    for col, just in cols:
        t.add_column(col, justify=just, no_wrap=True)  # type: ignore[arg-type]

    def row(sensor: str, name: str, r: dict[str, Any], style: str | None = None) -> None:
        dev = "–" if r.get("deviation_mean_deg") is None else \
            f"{r['deviation_mean_deg']:.2f} ± {r['deviation_std_deg']:.2f}"
        cells = [sensor, name, f"{r.get('scored', 0):,}", dev, _fmt(r.get("correlation"), ".4f"),
                 _fmt(r.get("total_rmse_deg")), _fmt(r.get("heading_rmse_deg")), _fmt(r.get("inclination_rmse_deg")),
                 _delay(r)]
        if aligned:
            cells.append(_fmt(r.get("heading_offset_deg"), ".1f"))
        t.add_row(*cells, style=style)

    for s, per in ev.sensors.items():
        for name in ev.estimates:
            if name in per:
                row(s, name, per[name])
    if len(ev.sensors) > 1:
        for name in ev.estimates:
            row("all", name, ev.overall[name], style="bold")
    return t


def register(app: typer.Typer) -> None:
    @app.command("evaluate", help=(
        "Score estimated orientations against the reference, per sensor and overall.\n\n"
        "Measures (definitions in docs/accuracy.md): deviation angle (mean ± std), correlation (mean Pearson r "
        "of the rotation-matrix elements), total / heading / inclination RMSE of q_est ⊗ q_ref*, and the delay "
        "of the estimate in ms (positive: the estimate lags).\n\n"
        "Scored: samples where the reference is finite and, if the recording has a movement mask, inside it."))
    @user_errors(flags={"plot": "--plot"})
    def evaluate_cmd(
        inputs: list[Path] = typer.Argument(..., help="Archive(s) with estimate channels (after `gyrofree "
                                            "process`): .mcap files, a folder or a glob, read as one recording."),
        reference: str = typer.Option("reference", "--reference", help="Orientation source to compare against."),
        estimate: list[str] = typer.Option(None, "--estimate", "-e", help="Estimate channel(s) to score "
                                           "(repeatable); default every orientation source except the reference."),
        json_out: Path = typer.Option(None, "--json", help="Write the full results (per sensor, pooled, "
                                      "timelines) as JSON to this .json file ('-' for stdout)."),
        plot: Path = typer.Option(None, "--plot", help="Write a PNG: per-sensor bars of deviation and correlation "
                                  "and the error over time."),
        max_lag_s: float = typer.Option(0.5, "--max-lag", min=0.0, help="Delay search range, ± seconds."),
        align: str = typer.Option("none", "--align", help="Remove a constant offset of the reference before "
                                  "scoring: 'heading' estimates (per sensor and estimate) and removes the heading "
                                  "between the reference's global frame and magnetic north (optical and MVN "
                                  "references are not aligned to north); 'none' scores as stored."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress, table or messages; only errors "
                                   "(and the JSON asked for)."),
    ) -> None:
        """Score estimated orientations against the reference, per sensor and overall."""
        if plot is not None and plot.suffix.lower() != ".png":
            raise ParameterError("plot", "expected a .png file name", str(plot))
        # the reports replace existing files without --force: a name of another kind (an archive) is a slip
        if json_out is not None and str(json_out) != "-" and json_out.suffix.lower() != ".json":
            raise ParameterError("json", "expected a .json file name (or '-' for stdout)", str(json_out))
        # The JSON and the PNG appear together or not at all; both are checked before the evaluation.
        outputs = Outputs(force=True, inputs=archive_paths(inputs))
        files = [p for p in (json_out, plot) if p is not None and str(p) != "-"]
        for p in files:
            outputs.check(p)
        res = evaluate(inputs, EvaluateOptions(reference=reference, estimates=estimate or None, max_lag_s=max_lag_s,
                                               align=align, progress=cli_progress(quiet)))
        ev = res.evaluation
        with outputs:
            if json_out is not None and str(json_out) != "-":
                with outputs.open(json_out) as fh:
                    fh.write((json.dumps(ev.as_dict(), indent=2) + "\n").encode("utf-8"))
            if plot is not None:
                from toolkit.metrics.plot import plot_evaluation

                plot_evaluation(ev, outputs.reserve(plot), title=f"{res.title}: estimates vs {reference}")
        if str(json_out) == "-":
            print(json.dumps(ev.as_dict(), indent=2))
        elif not quiet:
            out.print(table(ev))
        for p in files if not quiet else []:
            console.print(f"wrote {p}")
