"""The convert stage: raw recordings -> one gyrofree archive (or one per UTC day/hour)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from converters import registry
from converters.registry import ConvertOptions as RecordingOptions
from toolkit import limits
from toolkit.archive.quantum import CONVERTED, Quantum
from toolkit.archive.topics import sanitize_name
from toolkit.archive.writer import SPLITS, SplitArchiveWriter
from toolkit.conventions import GLOBAL_FRAMES
from toolkit.errors import GyrofreeError, InputError, ParameterError
from toolkit.inputs import InputFile, Inputs, expand_inputs


@dataclass
class ConvertOptions(RecordingOptions):
    """How to convert: what the converters read (:class:`converters.registry.ConvertOptions`: ``subject``,
    ``start_ns``, ``rate_hz``, ``global_frame``, ``placement``, ``mapping``, ...) plus the stage's own
    choices."""

    format: str = "auto"
    """A converter name, or ``auto`` to detect it from the content."""
    split: str = "none"
    """``none``, ``day`` or ``hour``: one archive per UTC day/hour (``OUT.20240131.mcap``)."""
    force: bool = False
    """Replace an existing output."""
    quantum: str = ""
    """Quanta per channel, ``acc=1e-6,gyr=1e-6,mag=1e-6,orientation=1e-7`` (or ``=exact``) over the default
    :data:`toolkit.archive.quantum.CONVERTED` (sensor channels exact, orientation 1e-7)."""

    def check(self) -> None:
        """Raise :class:`ParameterError` for a value no converter can use."""
        if self.global_frame is not None and self.global_frame.upper() not in GLOBAL_FRAMES:
            raise ParameterError("global_frame", f"expected {', '.join(GLOBAL_FRAMES)}", self.global_frame)
        if self.rate_hz is not None and not limits.RATE_HZ.holds(self.rate_hz):
            raise ParameterError("rate_hz", f"expected a sample rate {limits.RATE_HZ.text()}", self.rate_hz)
        for name in ("placement", "mapping"):
            p = getattr(self, name)
            if p is not None and not Path(p).is_file():
                raise ParameterError(name, "no such file", str(p))
        if self.split not in SPLITS:
            raise ParameterError("split", f"expected one of {', '.join(SPLITS)}", self.split)
        Quantum.parse(self.quantum, CONVERTED)


@dataclass
class ConvertResult:
    """What a conversion wrote and found."""

    outputs: list[Path]
    format: str
    inputs: list[Path]
    subject: str
    sensors: list[str]
    warnings: list[str] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)
    """Folder files that are no recording format gyrofree knows."""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (paths as strings)."""
        d = asdict(self)
        for k in ("outputs", "inputs", "skipped"):
            d[k] = [str(p) for p in d[k]]
        return d


def group_by_format(inputs: list[InputFile], fmt: str) -> tuple[registry.Converter, list[Path], list[Path]]:
    """The converter for the inputs, the files it gets, and the folder files skipped as no known format."""
    if fmt != "auto":
        conv = registry.get(fmt)
        for f in inputs:
            registry.read_head(f.path)  # readable?
        return conv, [f.path for f in inputs], []
    kinds: dict[str, list[Path]] = {}
    convs = {}
    skipped: list[Path] = []
    for f in inputs:
        try:
            c = registry.detect(f.path)
        except GyrofreeError:
            if f.named:
                raise
            skipped.append(f.path)
            continue
        kinds.setdefault(c.name, []).append(f.path)
        convs[c.name] = c
    if not kinds:
        raise InputError(", ".join(str(p) for p in skipped), "no recording gyrofree knows among these; name a "
                         "file to see what was expected")
    if len(kinds) > 1:
        listing = "; ".join(f"{k}: {', '.join(x.name for x in v)}" for k, v in kinds.items())
        raise InputError(", ".join(str(p) for ps in kinds.values() for p in ps),
                         f"inputs are of several formats ({listing}); convert each recording separately")
    name = next(iter(kinds))
    return convs[name], kinds[name], skipped


def convert(inputs: Inputs, output: str | Path, options: ConvertOptions | None = None) -> ConvertResult:
    """Convert the recording ``inputs`` (files, folders, globs: one recording) into the archive ``output``.

    Raises :class:`~toolkit.errors.InputError` for inputs that are missing or no known format,
    :class:`~toolkit.errors.ParameterError` for an option no converter can use, and an
    :class:`~toolkit.errors.OutputError` when ``output`` exists and ``force`` is not set.
    """
    options = options or ConvertOptions()
    options.check()
    if options.global_frame is not None:
        options.global_frame = options.global_frame.upper()
    files = expand_inputs(inputs)
    fmt = options.format
    if fmt == "auto" and options.mapping is not None:
        fmt = "generic-csv"  # a column mapping only means something to the generic converter
    conv, paths, skipped = group_by_format(files, fmt)
    rec = conv.convert(paths, options)
    if options.subject:
        rec.info.subject = options.subject
    rec.info.subject = sanitize_name(rec.info.subject)
    inputs_read = [*paths, *skipped, *(p for p in (options.mapping, options.placement) if p)]
    with SplitArchiveWriter(output, rec.info, rec.sensors, split=options.split, force=options.force,
                            inputs=inputs_read, quantum=Quantum.parse(options.quantum, CONVERTED)) as w:
        if options.attach_source:
            for p in paths:
                w.attach(p.name, p.read_bytes(), "text/plain" if p.suffix.lower() in (".txt", ".csv") else
                         "application/octet-stream")
        for name, data in rec.attachments:
            w.attach(name, data)
        w.write_all(rec.blocks)
    return ConvertResult(outputs=list(w.paths), format=conv.name, inputs=paths, subject=rec.info.subject,
                         sensors=[s.name for s in rec.sensors], warnings=list(rec.info.warnings), skipped=skipped)
