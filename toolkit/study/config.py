"""``study.toml``: what a study holds and how each recording is converted, processed and evaluated.

A study folder::

    study.toml            this file
    raw/                  the recordings as they came off the sensors (any layout; globs name them)
    archive/<subject>/<session>[.<YYYYMMDD>].mcap     written by ``gyrofree study run`` (one file per UTC day
    processed/<subject>/<session>[.<YYYYMMDD>].mcap   when the recording spans several days)
    results/<subject>/<session>[.<YYYYMMDD>].json     evaluation and wear/completeness per sensor
    state/                manifests: what each output was computed from (content hashes)
    catalog.parquet       ``gyrofree study catalog``
    report/index.html     ``gyrofree study report``

The file::

    [study]
    name = "ward-2024"                  # required

    [defaults]                          # every key of a [[recording]] except subject/session/inputs
    format = "generic-csv"
    mapping = "raw/mapping.toml"        # paths are relative to the study folder
    estimators = ["seed", "gyrofree"]   # NAME or NAME:key=value,... as for `gyrofree process -e`

    [[recording]]
    subject = "S01"
    session = "week1"
    inputs = ["raw/S01/*.csv"]          # globs, relative to the study folder
    start = "2024-03-04T08:00:00Z"      # when the files carry no absolute time

Every key is checked: an unknown key, a glob that matches nothing, a bad time or estimator is a
:class:`StudyConfigError` naming the file and the key (exit status 2).
"""

from __future__ import annotations

import glob
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit.errors import InputError, ParameterError, UserError

STUDY_FILE = "study.toml"

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]*$")

RECORDING_KEYS = {"subject", "session", "inputs"}
"""Keys only a [[recording]] has."""
OPTION_KEYS = {"format", "mapping", "placement", "start", "rate", "global_frame", "estimators", "reference",
               "split"}
"""Keys a [[recording]] and [defaults] share."""
STUDY_KEYS = {"name", "description"}
TOP_KEYS = {"study", "defaults", "recording"}
SPLITS = ("day", "none")


class StudyConfigError(InputError):
    """``study.toml`` is not what a study needs; the message names the file and the key."""

    def __init__(self, path: Path, key: str, message: str):
        super().__init__(path, f"{key}: {message}")
        self.key = key


@dataclass(frozen=True)
class RecordingSpec:
    """One recording of the study: where its raw files are and how to turn them into results.

    Paths are absolute (resolved against the study folder); ``start_ns`` is int ns since the epoch (UTC).
    """

    subject: str
    session: str
    inputs: tuple[Path, ...]
    format: str = "auto"
    mapping: Path | None = None
    placement: Path | None = None
    start_ns: int | None = None
    rate_hz: float | None = None
    global_frame: str | None = None
    estimators: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] | None = None
    """``(estimator, ((key, value), ...))`` pairs (key ``name`` names the channel); None: `process`'s defaults."""
    reference: str = "reference"
    split: str = "day"
    """``day``: one archive per UTC day (one task per day after conversion); ``none``: one archive."""

    @property
    def key(self) -> str:
        """``<subject>/<session>``: the recording's name in the study."""
        return f"{self.subject}/{self.session}"

    def estimator_specs(self) -> list[tuple[str, dict[str, Any]]] | None:
        return None if self.estimators is None else [(n, dict(p)) for n, p in self.estimators]

    def convert_parameters(self) -> dict[str, Any]:
        """What, besides the inputs' content, determines the converted archive (for its content hash)."""
        return {"subject": self.subject, "session": self.session, "format": self.format,
                "start_ns": self.start_ns, "rate_hz": self.rate_hz, "global_frame": self.global_frame,
                "split": self.split}


@dataclass(frozen=True)
class Study:
    """A parsed ``study.toml`` and the folder it lives in."""

    root: Path
    name: str
    description: str = ""
    recordings: tuple[RecordingSpec, ...] = field(default_factory=tuple)

    @property
    def path(self) -> Path:
        return self.root / STUDY_FILE

    def archive_dir(self, subject: str) -> Path:
        return self.root / "archive" / subject

    def processed_dir(self, subject: str) -> Path:
        return self.root / "processed" / subject

    def results_dir(self, subject: str) -> Path:
        return self.root / "results" / subject

    def state_dir(self, subject: str) -> Path:
        return self.root / "state" / subject

    @property
    def catalog_path(self) -> Path:
        return self.root / "catalog.parquet"

    @property
    def report_dir(self) -> Path:
        return self.root / "report"


def _check_keys(path: Path, where: str, table: dict[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise StudyConfigError(path, f"{where}{unknown[0]}", f"unknown key; expected one of "
                               f"{', '.join(sorted(allowed))}")


def _name(path: Path, key: str, value: Any) -> str:
    if not isinstance(value, str) or not _NAME_RE.match(value):
        raise StudyConfigError(path, key, f"{value!r}: expected a name of letters, digits, '_' and '-' "
                               "(it becomes a folder and a topic segment)")
    return value


def _file(root: Path, path: Path, key: str, value: Any) -> Path:
    if not isinstance(value, str) or not value or "\0" in value:
        raise StudyConfigError(path, key, f"{value!r}: expected a file path relative to the study folder")
    p = (root / value).resolve()
    if not p.is_file():
        raise StudyConfigError(path, key, f"{value}: no such file")
    return p


def _time(path: Path, key: str, value: Any) -> int:
    import datetime as dt

    from toolkit.conventions import check_log_time

    if isinstance(value, dt.datetime):  # a TOML offset date-time
        d = value
    elif isinstance(value, str):
        try:
            d = dt.datetime.fromisoformat(value.strip().replace("Z", "+00:00"))
        except ValueError:
            raise StudyConfigError(path, key, f"{value!r}: expected an ISO 8601 time such as "
                                   "2024-01-31T08:00:00Z") from None
    else:
        raise StudyConfigError(path, key, f"{value!r}: expected an ISO 8601 time such as 2024-01-31T08:00:00Z")
    if d.tzinfo is None:
        d = d.replace(tzinfo=dt.UTC)
    delta = d - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    ns = (delta.days * 86400 + delta.seconds) * 10**9 + delta.microseconds * 1000
    try:
        return check_log_time(ns, key)
    except (ValueError, UserError) as e:
        raise StudyConfigError(path, key, f"{value!r}: {str(e).removeprefix(f'{key} {ns} ns ')}") from None


def _estimators(path: Path, key: str, value: Any) -> tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]:
    from toolkit.estimators import registry

    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise StudyConfigError(path, key, f"{value!r}: expected a list of estimator specs such as "
                               "[\"seed\", \"seed:window_s=0.2\"]")
    out = []
    for spec in value:
        try:
            parsed = registry.parse_spec(spec)
        except ParameterError as e:
            raise StudyConfigError(path, key, f"{spec!r}: {e.reason}") from None
        try:  # the values themselves, at a nominal 1 Hz (a span too long at a recording's own rate shows per task)
            parsed.cls(1.0, **parsed.params)
        except ValueError as e:
            raise StudyConfigError(path, key, f"{spec!r}: {e}") from None
        params = dict(parsed.params)
        if parsed.name != parsed.estimator:
            params[registry.NAME_KEY] = parsed.name
        out.append((parsed.estimator, tuple(sorted(params.items()))))
    return tuple(out)


def _options(root: Path, path: Path, where: str, table: dict[str, Any]) -> dict[str, Any]:
    """The option keys of a [defaults] or [[recording]] table, checked, as RecordingSpec fields."""
    from converters import registry as converters

    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{where}{k}"
        if k == "format":
            if not isinstance(v, str):
                raise StudyConfigError(path, key, f"{v!r}: expected a format name or \"auto\"")
            if v != "auto":
                try:
                    converters.check_format(v)  # by name: the converters (numba) load in the tasks
                except UserError as e:
                    raise StudyConfigError(path, key, str(e)) from None
            out["format"] = v
        elif k in ("mapping", "placement"):
            out[k] = _file(root, path, key, v)
        elif k == "start":
            out["start_ns"] = _time(path, key, v)
        elif k == "rate":
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
                raise StudyConfigError(path, key, f"{v!r}: expected a positive sample rate in Hz")
            out["rate_hz"] = float(v)
        elif k == "global_frame":
            if not isinstance(v, str) or v.upper() not in ("ENU", "NWU", "NED"):
                raise StudyConfigError(path, key, f"{v!r}: expected ENU, NWU or NED")
            out["global_frame"] = v.upper()
        elif k == "estimators":
            out["estimators"] = _estimators(path, key, v)
        elif k == "reference":
            out["reference"] = _name(path, key, v)
        elif k == "split":
            if v not in SPLITS:
                raise StudyConfigError(path, key, f"{v!r}: expected one of {', '.join(SPLITS)}")
            out["split"] = v
    return out


def _inputs(root: Path, path: Path, key: str, value: Any) -> tuple[Path, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v and "\0" not in v
                                                           for v in value):
        raise StudyConfigError(path, key, f"{value!r}: expected a list of globs relative to the study folder")
    found: dict[Path, None] = {}
    for pattern in value:
        if Path(pattern).is_absolute() or ".." in Path(pattern).parts:
            raise StudyConfigError(path, key, f"{pattern}: expected a glob inside the study folder")
        matched = sorted(Path(m) for m in glob.glob(str(root / pattern), recursive=True) if Path(m).is_file())
        if not matched:
            raise StudyConfigError(path, key, f"{pattern}: no file matches")
        for m in matched:
            found[m.resolve()] = None
    return tuple(found)


def load_study(folder: str | Path) -> Study:
    """Read and check ``<folder>/study.toml``; globs are expanded now (each must match a file)."""
    root = Path(folder).resolve()
    path = root / STUDY_FILE
    if not root.is_dir():
        raise UserError(f"{folder}: no such study folder")
    if not path.is_file():
        raise UserError(f"{folder}: holds no {STUDY_FILE} (see docs/study.md, or `gyrofree simulate-study`)")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise StudyConfigError(path, "syntax", str(e)) from None
    except UnicodeDecodeError:
        raise StudyConfigError(path, "syntax", "not UTF-8 text") from None
    _check_keys(path, "", doc, TOP_KEYS)
    study = doc.get("study")
    if not isinstance(study, dict):
        raise StudyConfigError(path, "study", "missing [study] table with the study's name")
    _check_keys(path, "study.", study, STUDY_KEYS)
    if "name" not in study:
        raise StudyConfigError(path, "study.name", "missing; give the study a name")
    name = _name(path, "study.name", study["name"])
    description = study.get("description", "")
    if not isinstance(description, str):
        raise StudyConfigError(path, "study.description", "expected a string")
    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise StudyConfigError(path, "defaults", "expected a table [defaults]")
    _check_keys(path, "defaults.", defaults, OPTION_KEYS)
    base = _options(root, path, "defaults.", defaults)
    recs = doc.get("recording")
    if not isinstance(recs, list) or not recs or not all(isinstance(r, dict) for r in recs):
        raise StudyConfigError(path, "recording", "expected at least one [[recording]] table")
    specs: list[RecordingSpec] = []
    seen: set[str] = set()
    for i, r in enumerate(recs):
        where = f"recording[{i}]."
        _check_keys(path, where, r, RECORDING_KEYS | OPTION_KEYS)
        if "subject" not in r:
            raise StudyConfigError(path, f"{where}subject", "missing")
        if "inputs" not in r:
            raise StudyConfigError(path, f"{where}inputs", "missing; give the recording's files as globs")
        subject = _name(path, f"{where}subject", r["subject"])
        session = _name(path, f"{where}session", r.get("session", "session"))
        if f"{subject}/{session}" in seen:
            raise StudyConfigError(path, f"{where}session", f"{subject}/{session} appears twice; give each "
                                   "recording of a subject its own session name")
        seen.add(f"{subject}/{session}")
        opts = {**base, **_options(root, path, where, {k: v for k, v in r.items() if k in OPTION_KEYS})}
        inputs = _inputs(root, path, f"{where}inputs", r["inputs"])
        specs.append(RecordingSpec(subject=subject, session=session, inputs=inputs, **opts))
    return Study(root=root, name=name, description=description, recordings=tuple(specs))
