"""The units of work of a study run, as plain functions of picklable arguments (Dask ships them to workers).

* :func:`convert_task` — one per recording: raw files -> ``archive/<subject>/<session>[.<YYYYMMDD>].mcap``
  (one archive per UTC day with ``split = "day"``);
* :func:`day_task` — one per archive file (a day of a multi-day recording): process (estimates) ->
  ``processed/...``, then evaluate against the reference and measure wear/completeness/gaps ->
  ``results/<subject>/<name>.json``;
* :func:`recording_task` — what the runner submits per recording: the conversion, and for a recording within
  one UTC day its day task too.

Each task first checks its manifest (:mod:`toolkit.study.manifest`): when its inputs (by content hash) and
parameters are unchanged and its outputs intact, it returns at once with ``status = "up-to-date"``.  A task
never raises: a failure comes back as ``status = "failed"`` with the error message (and the traceback for
anything that is not bad input), so that one recording cannot stop the others and nothing unpicklable
crosses the wire.
"""

from __future__ import annotations

import os
import re
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit.errors import UserError
from toolkit.safe_output import INCOMPLETE_SUFFIX, leftovers
from toolkit.study import manifest as mf
from toolkit.study.config import RecordingSpec
from toolkit.study.stages import convert_recording, evaluate_archive_file, process_archive
from toolkit.study.wear import wear_summary

CONVERT = "convert"
DAY = "day"


@dataclass
class TaskResult:
    """What a task did; ``outputs`` relative to the study folder."""

    stage: str
    recording: str
    """``<subject>/<session>``."""
    name: str
    """The output's name without suffix: ``<session>`` or ``<session>.<YYYYMMDD>``."""
    status: str = "done"
    """``done`` (computed now), ``up-to-date`` (nothing to do) or ``failed``."""
    outputs: list[dict[str, Any]] = field(default_factory=list)
    error: str = ""
    traceback: str = ""
    seconds: float = 0.0
    """Wall time inside the task."""
    cpu_seconds: float = 0.0
    """CPU time of the task's process (all its threads) while the task ran: with one task per worker process,
    the task's own; against ``seconds`` it shows waiting (I/O, a busy machine) and extra threads."""
    started: float = 0.0
    """When the task began (``time.time()`` of the machine it ran on, s since the epoch)."""
    worker: str = ""
    peak_rss_bytes: int = 0
    leftovers: list[str] = field(default_factory=list)
    """What a killed earlier run of this task had left, moved to ``leftovers/`` (relative paths)."""

    @property
    def ok(self) -> bool:
        return self.status != "failed"

    @property
    def label(self) -> str:
        return f"{self.stage} {self.recording.split('/')[0]}/{self.name}"


def _peak_rss() -> int:
    """This process's own peak resident set size in bytes (Linux ``VmHWM``; ``ru_maxrss`` elsewhere, which
    may carry a parent's high-water mark across fork)."""
    try:
        for line in open("/proc/self/status", encoding="ascii"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _run(result: TaskResult, fn: Any, *args: Any) -> TaskResult:
    result.started = time.time()
    t0, c0 = time.perf_counter(), time.process_time()
    result.worker = f"{os.uname().nodename}:{os.getpid()}"
    try:
        fn(result, *args)
    except UserError as e:
        result.status, result.error = "failed", str(e)
    except Exception as e:  # a bug: keep the traceback for the report
        result.status, result.error = "failed", f"{type(e).__name__}: {e}"
        result.traceback = traceback.format_exc()
    result.seconds = time.perf_counter() - t0
    result.cpu_seconds = time.process_time() - c0
    result.peak_rss_bytes = _peak_rss()
    return result


def _keep(root: Path, found: list[Path]) -> list[str]:
    return [p.relative_to(root).as_posix() for p in mf.keep_leftovers(root, found)]


def convert_manifest_path(root: Path, spec: RecordingSpec) -> Path:
    return root / "state" / spec.subject / f"{spec.session}.convert.json"


def day_manifest_path(root: Path, subject: str, name: str) -> Path:
    return root / "state" / subject / f"{name}.day.json"


def convert_key(root: Path, spec: RecordingSpec) -> str:
    """Content hash of a recording's conversion: its raw files, mapping/placement files and parameters."""
    files = [{"name": p.relative_to(root).as_posix() if p.is_relative_to(root) else p.name,
              "sha256": mf.file_sha256(p)} for p in spec.inputs]
    side = {k: (mf.file_sha256(p) if p is not None else None) for k, p in (("mapping", spec.mapping),
                                                                           ("placement", spec.placement))}
    return mf.task_key(CONVERT, inputs=files, side=side, parameters=spec.convert_parameters())


def convert_task(root: Path, spec: RecordingSpec) -> TaskResult:
    """Convert one recording (see the module doc); ``outputs`` are its archives in time order."""
    return _run(TaskResult(CONVERT, spec.key, spec.session), _convert, Path(root), spec)


def _convert(result: TaskResult, root: Path, spec: RecordingSpec) -> None:
    key = convert_key(root, spec)
    path = convert_manifest_path(root, spec)
    old = mf.read_manifest(path)
    if mf.up_to_date(root, old, key):
        result.status, result.outputs = "up-to-date", list(old["outputs"])  # type: ignore[index]
        return
    out_dir = root / "archive" / spec.subject
    out_dir.mkdir(parents=True, exist_ok=True)
    mine = re.compile(rf"^{re.escape(spec.session)}(\.\d{{8}})?\.mcap(\.\d+)?{re.escape(INCOMPLETE_SUFFIX)}$")
    result.leftovers = _keep(root, [p for p in out_dir.iterdir() if mine.match(p.name)]
                             + leftovers(path))
    written = convert_recording(spec, out_dir / f"{spec.session}.mcap")
    outputs = mf.describe_outputs(root, written)
    mf.write_json_atomic(path, {"key": key, "stage": CONVERT, "recording": spec.key, "outputs": outputs})
    # Archives of an earlier conversion that this one did not write again (the inputs changed their days).
    keep = {o["path"] for o in outputs}
    for o in (old or {}).get("outputs", []):
        if o["path"] not in keep and (root / o["path"]).is_file():
            (root / o["path"]).unlink()
    result.outputs = outputs


def day_key(spec: RecordingSpec, archive: dict[str, Any], recording_archives: list[dict[str, Any]]) -> str:
    """Content hash of a day task: its archive, the recording's other archives (the wear windows at the
    day's edges read into them), the estimators and the reference."""
    return mf.task_key(DAY, archive=archive["sha256"], recording=[a["sha256"] for a in recording_archives],
                       estimators=spec.estimator_specs(), reference=spec.reference)


def output_name(archive_rel: str) -> str:
    """``archive/S01/week1.20240101.mcap`` -> ``week1.20240101``."""
    return Path(archive_rel).name.removesuffix(".mcap")


def day_task(root: Path, spec: RecordingSpec, archive: dict[str, Any],
             recording_archives: list[dict[str, Any]]) -> TaskResult:
    """Process, evaluate and measure one archive of a recording (see the module doc)."""
    name = output_name(archive["path"])
    return _run(TaskResult(DAY, spec.key, name), _day, Path(root), spec, archive, recording_archives)


def _day(result: TaskResult, root: Path, spec: RecordingSpec, archive: dict[str, Any],
         recording_archives: list[dict[str, Any]]) -> None:
    subject, name = spec.subject, result.name
    key = day_key(spec, archive, recording_archives)
    path = day_manifest_path(root, subject, name)
    old = mf.read_manifest(path)
    if mf.up_to_date(root, old, key):
        result.status, result.outputs = "up-to-date", list(old["outputs"])  # type: ignore[index]
        return
    src = root / archive["path"]
    processed = root / "processed" / subject / f"{name}.mcap"
    out = root / "results" / subject / f"{name}.json"
    processed.parent.mkdir(parents=True, exist_ok=True)
    result.leftovers = _keep(root, [x for p in (processed, out, path) for x in leftovers(p)])
    process_archive(src, processed, spec.estimator_specs())
    evaluation = evaluate_archive_file(processed, spec.reference, root)
    rates, sensors, span = _archive_facts(src)
    wear = wear_summary([root / a["path"] for a in recording_archives], span[0], span[1], rates)
    doc = {
        "recording": spec.key,
        "subject": subject,
        "session": spec.session,
        "archive": archive,
        "processed": {"path": processed.relative_to(root).as_posix()},
        "sensors": {s: {**sensors[s], **wear.get(s, {})} for s in sensors},
        "estimators": _estimators_of(processed, spec.reference),
        "reference": spec.reference,
        "evaluation": evaluation,
    }
    mf.write_json_atomic(out, doc)
    outputs = mf.describe_outputs(root, [processed, out])
    mf.write_json_atomic(path, {"key": key, "stage": DAY, "recording": spec.key, "outputs": outputs})
    result.outputs = outputs


def recording_task(root: Path, spec: RecordingSpec) -> list[TaskResult]:
    """:func:`convert_task`, and when it wrote one archive (a recording within one UTC day) that archive's
    :func:`day_task` right after it in the same call: a one-day recording is one unit of work on one worker,
    without a round trip through the client between its two steps.  The results in order (the convert's
    alone when it failed or wrote one archive per day, whose day tasks the caller submits)."""
    res = convert_task(root, spec)
    if not res.ok or len(res.outputs) != 1:
        return [res]
    return [res, day_task(root, spec, res.outputs[0], res.outputs)]


def _archive_facts(path: Path) -> tuple[dict[str, float], dict[str, dict[str, Any]], tuple[int, int]]:
    """Per sensor: the rate estimators and wear use, and what the catalog lists; the file's time span."""
    from toolkit.archive.reader import Archive

    with Archive(path) as a:
        rates: dict[str, float] = {}
        facts: dict[str, dict[str, Any]] = {}
        for s in a.sensors:
            st = a.sensor_stats.get(s.name, {})
            rate = s.nominal_rate_hz or st.get("observed_rate_hz") or 0.0
            rates[s.name] = float(rate)
            facts[s.name] = {"placement": s.placement or "", "device_id": s.device_id or "",
                             "nominal_rate_hz": s.nominal_rate_hz, "observed_rate_hz": st.get("observed_rate_hz"),
                             "gap_total_s": st.get("gap_total_s"), "channels": list(s.channels or ())}
        return rates, facts, (a.start_ns, a.end_ns)


def _estimators_of(path: Path, reference: str) -> dict[str, list[str]]:
    from toolkit.archive.reader import Archive

    with Archive(path) as a:
        return {s: [x for x in a.orientation_sources(s) if x != reference] for s in a.sensor_names}
