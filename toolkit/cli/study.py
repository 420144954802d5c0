"""``gyrofree study run|catalog|report`` and ``gyrofree simulate-study`` (docs/study.md)."""

from __future__ import annotations

from pathlib import Path

import typer

from toolkit.cli.common import console, user_errors
from toolkit.cli.progress import progress
from toolkit.conventions import parse_time

_RUN_STUDY = typer.Argument(..., help="Study folder (after `gyrofree study run`).")
_QUIET = typer.Option(False, "--quiet", "-q", help="Print nothing but errors.")


def _run(folder: Path, scheduler: str | None, workers: int | None, serial: bool, dashboard: bool,
         quiet: bool) -> None:
    from toolkit.study.config import Study, load_study
    from toolkit.study.run import run_study

    loaded: list[Study] = []

    def load() -> Study:  # called by run_study: with a LocalCluster while its workers start
        loaded.append(load_study(folder))
        return loaded[0]

    with progress("tasks", total=None, unit="tasks", quiet=quiet, transient=False) as bar:

        def listener(event: str, payload: object) -> None:
            if event == "started":
                where, study = payload.cluster, loaded[0]  # type: ignore[attr-defined]
                bar.log(f"study {study.name}: {len(study.recordings)} recordings on {where}")
                if payload.dashboard:  # type: ignore[attr-defined]
                    bar.log(f"Dask dashboard: {payload.dashboard}")  # type: ignore[attr-defined]
            elif event == "total":
                bar.update(total=payload)  # type: ignore[arg-type]
            elif event == "result":
                bar.advance(1)
                r = payload
                if not r.ok:  # type: ignore[attr-defined]
                    bar.log(f"FAILED {r.label}: {r.error}")  # type: ignore[attr-defined]
                elif not bar.enabled:
                    bar.log(f"{r.status} {r.label} ({r.seconds:.2f} s, {r.cpu_seconds:.2f} s CPU, "  # type: ignore[attr-defined]
                            f"peak RSS {r.peak_rss_bytes / 1e6:.0f} MB on {r.worker})")  # type: ignore[attr-defined]

        summary = run_study(load, scheduler=scheduler, workers=workers, serial=serial, dashboard=dashboard,
                            listener=listener)
    for r in summary.failed:
        if r.traceback and not quiet:
            console.print(r.traceback, markup=False, highlight=False)
    if not quiet:
        console.print(f"{len(summary.results)} tasks in {summary.seconds:.1f} s: {summary.count('done')} computed, "
                      f"{summary.count('up-to-date')} up to date, {len(summary.failed)} failed", markup=False)
    if not summary.ok:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    study_app = typer.Typer(help="Studies: many subjects and days, run on Dask, catalogued and reported "
                            "(docs/study.md).", no_args_is_help=True)
    app.add_typer(study_app, name="study")

    @study_app.command("run")
    @user_errors
    def run_cmd(
        folder: Path = typer.Argument(..., help="Study folder (holds study.toml)."),
        scheduler: str = typer.Option(None, "--scheduler", help="Address of a running Dask scheduler, e.g. "
                                      "tcp://host:8786; default: a LocalCluster on this machine."),
        workers: int = typer.Option(None, "--workers", "-j", min=1, help="Worker processes of the LocalCluster "
                                    "(default: one per core); not used with --scheduler."),
        serial: bool = typer.Option(False, "--serial", help="Run the tasks one by one in this process, without "
                                    "Dask (debugging; the same outputs)."),
        dashboard: bool = typer.Option(True, "--dashboard/--no-dashboard", help="Serve the LocalCluster's Dask "
                                       "dashboard (on a free port; its link is printed)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="Print only failures."),
    ) -> None:
        """Convert, process and evaluate every recording of the study, skipping what is up to date.

        Tasks: one conversion per recording, then one per UTC day (process, evaluate, wear/gaps).  Exit
        status 0 when every task succeeded, 1 when any failed (each failure is printed), 2 on bad input.
        """
        if scheduler and workers:
            raise typer.BadParameter("--workers sizes the LocalCluster; a --scheduler's cluster has its own "
                                     "workers", param_hint="--workers")
        _run(folder, scheduler, workers, serial, dashboard, quiet)

    @study_app.command("catalog")
    @user_errors
    def catalog_cmd(folder: Path = _RUN_STUDY, quiet: bool = _QUIET) -> None:
        """Write catalog.parquet: one row per subject x session x sensor (span, rates, samples, gaps, wear
        time per day, channels, estimators, accuracy, archives and their sha256)."""
        from toolkit.study.catalog import write_catalog
        from toolkit.study.config import load_study

        study = load_study(folder)
        path, rows, missing = write_catalog(study)
        if not quiet:
            if missing:
                console.print(f"left out (run incomplete): {', '.join(missing)}", markup=False)
            console.print(f"wrote {path} ({rows} rows)", markup=False)

    @study_app.command("report")
    @user_errors
    def report_cmd(folder: Path = _RUN_STUDY, quiet: bool = _QUIET) -> None:
        """Write report/index.html with PNG figures: wear time and completeness per subject and day, gaps,
        accuracy per estimator, and a summary table."""
        from toolkit.study.config import load_study
        from toolkit.study.report import write_report

        study = load_study(folder)
        path = write_report(study)
        if not quiet:
            console.print(f"wrote {path}", markup=False)

    @app.command("simulate-study")
    @user_errors
    def simulate_study_cmd(
        folder: Path = typer.Argument(..., help="Study folder to create."),
        subjects: int = typer.Option(6, "--subjects", min=1, help="Number of subjects (S01, S02, ...)."),
        days: float = typer.Option(2.0, "--days", help="Days per subject (may be fractional, e.g. 0.25)."),
        sensors: int = typer.Option(5, "--sensors", min=1, help="Sensors per subject."),
        rate: float = typer.Option(10.0, "--rate", help="Sample rate in Hz."),
        seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives the same study."),
        start: str = typer.Option("2024-01-01T00:00:00Z", "--start", help="Start of every recording (ISO 8601)."),
        gaps: bool = typer.Option(True, "--gaps/--no-gaps", help="Lost packets and outages."),
        nonwear: bool = typer.Option(True, "--nonwear/--no-nonwear", help="A period each day with the sensors "
                                     "off, lying on a table."),
        estimator: list[str] = typer.Option(None, "--estimator", "-e", help="Estimators the study runs "
                                            "(repeatable; default seed and gyrofree)."),
        force: bool = typer.Option(False, "--force", help="Rewrite study.toml and raw/ of an existing study."),
        quiet: bool = _QUIET,
    ) -> None:
        """Build a study folder of simulated recordings (raw CSV per sensor, a column mapping, study.toml),
        with gaps and non-wear periods; then `gyrofree study run FOLDER`."""
        from toolkit.study.simulate import StudySimConfig, simulate_study

        if not rate > 0:
            raise typer.BadParameter(f"{rate}: expected a positive rate in Hz", param_hint="--rate")
        if not days > 0:
            raise typer.BadParameter(f"{days}: expected a positive number of days", param_hint="--days")
        cfg = StudySimConfig(subjects=subjects, days=days, sensors=sensors, rate_hz=rate, seed=seed,
                             start_ns=parse_time(start) or 0, gaps=gaps, nonwear=nonwear,
                             estimators=tuple(estimator) if estimator else StudySimConfig.estimators)
        with progress("simulating", total=subjects, unit="subjects", quiet=quiet) as bar:
            simulate_study(folder, cfg, force=force, on_subject=lambda s: bar.advance(1))
        if not quiet:
            console.print(f"wrote {folder}/study.toml and raw/ ({subjects} subjects x {days:g} days x {sensors} "
                          f"sensors at {rate:g} Hz); next: gyrofree study run {folder}", markup=False)
