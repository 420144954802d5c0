"""The pipeline stages a study task runs, called through the library (never the command line)."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from toolkit.study.config import RecordingSpec


def convert_recording(spec: RecordingSpec, output: Path) -> list[Path]:
    """Convert the recording's raw files into ``output`` (``<session>.mcap``), or with ``split = "day"`` and
    more than one UTC day into ``<session>.<YYYYMMDD>.mcap`` per day; returns the files in time order.
    Existing outputs of the same names are replaced (each file appears atomically).

    The converter is chosen as :func:`toolkit.pipeline.convert` chooses it; the archive is written here
    rather than by that stage because a study names the session (``pipeline.ConvertOptions`` has no
    session: the converters call it after the first file)."""
    from converters import registry
    from toolkit.archive.topics import sanitize_name
    from toolkit.archive.writer import SplitArchiveWriter
    from toolkit.inputs import InputFile
    from toolkit.pipeline import ConvertOptions
    from toolkit.pipeline.convert import group_by_format

    opts = ConvertOptions(subject=spec.subject, start_ns=spec.start_ns, rate_hz=spec.rate_hz,
                          global_frame=spec.global_frame, placement=spec.placement, mapping=spec.mapping,
                          format=spec.format, split=spec.split, force=True)
    opts.check()
    fmt = "generic-csv" if spec.format == "auto" and spec.mapping is not None else spec.format
    conv, paths, _ = group_by_format([InputFile(p, True) for p in spec.inputs], fmt)
    rec = registry.get(conv.name).convert(paths, opts)
    rec.info.subject = sanitize_name(spec.subject)
    rec.info.session = spec.session
    side = [p for p in (spec.mapping, spec.placement) if p is not None]
    with SplitArchiveWriter(output, rec.info, rec.sensors, split=spec.split, force=True,
                            inputs=[*paths, *side]) as w:
        for name, data in rec.attachments:
            w.attach(name, data)
        w.write_all(rec.blocks)
    paths = sorted(w.paths)
    if len(paths) == 1 and paths[0] != output:
        os.replace(paths[0], output)  # one day: the plain name
        paths = [output]
    return paths


def process_archive(src: Path, output: Path, specs: list[tuple[str, dict[str, Any]]] | None) -> None:
    """``pipeline.process``: add the estimate channels of ``specs`` (None: the defaults) to ``src``, written
    to ``output``; one thread (the study's parallelism is across tasks)."""
    from toolkit.pipeline import ProcessOptions, process

    process(src, output, ProcessOptions(estimators=list(specs) if specs is not None else None, force=True,
                                        workers=1))


def _finite(x: Any) -> Any:
    """JSON-safe: NaN and infinities become None, numpy scalars Python numbers."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, str | bytes):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def evaluate_archive_file(path: Path, reference: str, root: Path) -> dict[str, Any] | None:
    """``pipeline.evaluate``: scores of every estimate against ``orientation/<reference>``, with the
    input named relative to the study folder; None when no sensor has the reference."""
    from toolkit.archive.reader import Archive
    from toolkit.pipeline import EvaluateOptions, evaluate

    with Archive(path) as a:
        if not any(reference in a.orientation_sources(s) for s in a.sensor_names):
            return None
    ev = evaluate(path, EvaluateOptions(reference=reference)).evaluation.as_dict()
    ev["inputs"] = [Path(p).resolve().relative_to(root).as_posix() for p in ev.get("inputs", [])]
    return _finite(ev)
