"""``gyrofree process``: add estimated-orientation channels to an archive (docs/design.md, "The stages")."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from toolkit.cli.common import console, user_errors
from toolkit.cli.progress import cli_progress
from toolkit.estimators import registry
from toolkit.pipeline import ProcessOptions, process
from toolkit.pipeline.process import DEFAULT_ESTIMATORS

ESTIMATOR_HELP = ("Estimator to run, NAME[:key=value,...] (repeatable), e.g. seed:window_s=0.2. Add name=CHANNEL "
                  "to run variants of one estimator side by side (seed:window_s=0.2,name=seed_w02 writes "
                  ".../orientation/seed_w02). "
                  f"Default: {', '.join(DEFAULT_ESTIMATORS)}, each on every sensor that has its inputs "
                  "(vqf needs a gyroscope). `gyrofree process --list` shows estimators and parameters.")


def list_estimators() -> None:
    for name in registry.names():
        cls = registry.get(name)
        opt = f" (+{', '.join(cls.optional_inputs)} if present)" if cls.optional_inputs else ""
        params = ", ".join(f"{k}={v}" for k, v in cls.defaults.items()) or "no parameters"
        print(f"{name}: {cls.description}\n  inputs: {', '.join(cls.inputs)}{opt}\n  {params}")


def register(app: typer.Typer) -> None:
    @app.command("process")
    @user_errors
    def process_cmd(
        inputs: list[Path] = typer.Argument(None, help="Input archive(s): .mcap files, a folder or a glob "
                                            "(a day-split recording is read as one)."),
        output: Path = typer.Option(None, "-o", "--output", help="Output archive (.mcap): the input plus the "
                                    "estimate channels /<subject>/<sensor>/orientation/<NAME>."),
        estimator: list[str] = typer.Option(None, "--estimator", "-e", help=ESTIMATOR_HELP),
        sensor: list[str] = typer.Option(None, "--sensor", help="Only these sensors (repeatable); default all."),
        force: bool = typer.Option(False, "--force", help="Replace an existing output (also the input itself)."),
        workers: int = typer.Option(0, "--workers", "-j", min=0, help="Threads estimating sensors in parallel "
                                    "(0: one per CPU core, at most one per sensor)."),
        mag_calibration: str = typer.Option("auto", "--mag-calibration", help="auto (default): calibrate the "
                                            "magnetometer (hard and soft iron) of each sensor with an estimator that "
                                            "reads the corrected field (not seed unless seed:mag_calibration=on), "
                                            "with the calibration stored "
                                            "in the input, else one fitted from the recording per stretch of "
                                            "constant distortion (stored in the output as "
                                            "/<subject>/<sensor>/calibration/mag), and feed it to those estimators; "
                                            "none: the field as stored."),
        quantum: str = typer.Option("", "--quantum", help="The estimates' quantum: orientation=1e-7 (the default: "
                                    "a rotation within 2e-7 rad, 1.15e-5 degrees, of the float64 estimate), "
                                    "another power of ten (orientation=1e-6), or orientation=exact (lossless "
                                    "float64). Copied channels always stay exactly as the input stored them."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress or summary on stderr."),
        list_: bool = typer.Option(False, "--list", help="List the estimators, their inputs and parameters."),
    ) -> None:
        """Estimate orientation from the archive's sensor data and write it as new channels.

        Everything in the input (imu, reference orientations, events, metadata, attachments) is copied;
        rerunning an estimator replaces its channel.  Each channel's metadata records the estimator, its
        parameters and its inputs.
        """
        if list_:
            list_estimators()
            return
        if not inputs:
            raise typer.BadParameter("give at least one input archive", param_hint="INPUTS")
        if output is None:
            raise typer.BadParameter("give the output archive with -o OUT.mcap", param_hint="-o")
        rep = process(inputs, output, ProcessOptions(estimators=list(estimator or []) or None, sensors=sensor or None,
                                                     force=force, workers=workers, mag_calibration=mag_calibration,
                                                     quantum=quantum, progress=cli_progress(quiet)))
        if quiet:
            return
        for c in rep.channels:
            rate = c.samples / c.seconds if c.seconds > 0 else float("inf")
            defaults = registry.get(c.estimator).defaults
            changed = {k: v for k, v in c.parameters.items() if k in defaults and v != defaults[k]
                       and not (isinstance(v, float) and v != v)}
            params = ", ".join(f"{k}={v}" for k, v in changed.items())
            console.print(f"{c.topic}: {c.estimated}/{c.samples} samples estimated"
                          f"{f' ({params})' if params else ''}, {rate:,.0f} samples/s", markup=False)
        for line in rep.calibration:
            console.print(line, markup=False)
        for s in rep.skipped:
            console.print(f"skipped {s}", markup=False)
        for t in rep.replaced:
            console.print(f"replaced {t}", markup=False)
        if rep.channels:
            bound = (f" (angle error at most {float(rep.angle_error_max_rad):.3g} rad, "
                     f"{math.degrees(float(rep.angle_error_max_rad)):.3g} degrees)" if rep.angle_error_max_rad else "")
            console.print(f"estimates stored at {rep.quantum}{bound}", markup=False)
        console.print(f"wrote {rep.output} in {rep.seconds:.2f} s", markup=False)
