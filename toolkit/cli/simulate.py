"""``gyrofree simulate``: write a physically consistent simulated recording (see :mod:`toolkit.simulate`)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import typer

from toolkit.cli.common import console, out, user_errors
from toolkit.cli.progress import progress
from toolkit.conventions import parse_time


def register(app: typer.Typer) -> None:
    @app.command("simulate")
    @user_errors
    def simulate(
        output: Path = typer.Option(..., "-o", "--output", help="Output archive (.mcap)."),
        sensors: int = typer.Option(5, "--sensors", help="Number of sensors (placements pelvis, torso, femur_r, "
                                    "tibia_r, foot_r, femur_l, ...)."),
        duration: str = typer.Option("1h", "--duration", help="Length: 24h, 90m, 7d, 1d12h, 30s or seconds."),
        rate: float = typer.Option(50.0, "--rate", help="Sample rate in Hz."),
        seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives the same recording."),
        gaps: bool = typer.Option(False, "--gaps", help="Drop single packets and add longer outages."),
        disturbance: bool = typer.Option(False, "--disturbance",
                                         help="Add magnetic disturbances (logged on the event track "
                                         "'disturbance')."),
        dip: float = typer.Option(65.0, "--dip", help="Inclination of the Earth's field in degrees."),
        split: str = typer.Option("none", "--split", help="One archive per UTC 'day' or 'hour', or 'none'."),
        subject: str = typer.Option("sim", "--subject", help="Subject name (a topic segment)."),
        start: str = typer.Option("2024-01-01T00:00:00Z", "--start", help="Absolute start time (ISO 8601)."),
        force: bool = typer.Option(False, "--force", help="Replace existing output files."),
        workers: int = typer.Option(min(2, os.cpu_count() or 1), "--workers", "-j", min=1,
                                    help="Threads computing sensors in parallel (same result for any number)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress and no summary on stderr."),
        json_out: bool = typer.Option(False, "--json", help="Print a machine-readable summary on stdout."),
    ) -> None:
        """Write a simulated recording: smooth human-like orientations with rests and activity bouts, gravity
        and the Earth's field rotated into each sensor, linear accelerations, gyro = true angular rate, noise,
        and the true orientation as orientation/reference."""
        from toolkit.archive.quantum import SIMULATED
        from toolkit.archive.writer import SplitArchiveWriter
        from toolkit.simulate import SimConfig, Simulator, parse_duration

        cfg = SimConfig(sensors=sensors, duration_s=parse_duration(duration), rate_hz=rate, seed=seed, gaps=gaps,
                        disturbance=disturbance, subject=subject, start_ns=parse_time(start) or 0, dip_deg=dip,
                        workers=workers)
        sim = Simulator(cfg)
        rec = sim.recording()
        t0 = time.perf_counter()
        samples = 0
        with (SplitArchiveWriter(output, rec.info, rec.sensors, split=split, force=force, quantum=SIMULATED) as w,
              progress("simulating", total=sim.progress_total(), unit="samples", quiet=quiet) as bar):
            slots = cfg.n_samples
            for block in rec.blocks:
                w.write(block)
                if block.__class__.__name__ == "ImuBlock":
                    samples += len(block)
                    bar.update(completed=min(samples, slots * len(rec.sensors)))
        paths = w.paths
        elapsed = time.perf_counter() - t0
        summary = {
            "outputs": [str(p) for p in paths],
            "sensors": [s.name for s in rec.sensors],
            "samples": samples,
            "duration_s": cfg.duration_s,
            "rate_hz": cfg.rate_hz,
            "seed": cfg.seed,
            "bytes": sum(p.stat().st_size for p in paths),
            "elapsed_s": round(elapsed, 3),
        }
        if json_out:
            out.print(json.dumps(summary), markup=False, highlight=False)
        if not quiet:
            files = ", ".join(str(p) for p in paths) if len(paths) <= 3 else f"{len(paths)} files ({paths[0]} ...)"
            console.print(f"simulated {len(rec.sensors)} sensors x {cfg.duration_s:g} s at {cfg.rate_hz:g} Hz: "
                          f"{samples:,} samples in {elapsed:.1f} s -> {files}", markup=False)
