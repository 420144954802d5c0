"""The converter registry: every input format, its content sniffing and its conversion.

A converter module defines one :class:`Converter` and registers it with :func:`register`.
``gyrofree convert --format auto`` asks each converter's :meth:`Converter.sniff` about each input file
(content first; the extension is only a hint) and hands all files of one format to its
:meth:`Converter.convert`, which returns a :class:`~toolkit.model.Recording` whose blocks stream.
"""

from __future__ import annotations

import hashlib
import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from toolkit.errors import ParameterError, UserError
from toolkit.inputs import open_input
from toolkit.model import Recording, SourceFile


@dataclass
class ConvertOptions:
    """What the user said on the command line (``gyrofree convert``)."""

    subject: str | None = None
    start_ns: int | None = None
    """``--start`` as ns since the epoch: absolute time when the file carries none."""
    rate_hz: float | None = None
    """``--rate``: sample rate when neither header nor counters give it."""
    global_frame: str | None = None
    """``--global-frame ENU|NWU|NED``: override the detected/assumed export frame."""
    placement: Path | None = None
    """Placement mapping (OpenSense ``myIMUMappings.xml`` or TOML ``[placement] <sensor> = "<segment>"``)."""
    mapping: Path | None = None
    """Column mapping (TOML) for the generic CSV converter."""
    keep_personal_metadata: bool = False
    attach_source: bool = False
    block_s: float = 10.0
    """Seconds of samples per block a converter yields.  The archive writer stores messages of about one
    second whatever this is; larger blocks only mean fewer Python objects per recording (10 s: a tenth of
    the per-block work of 1 s, and still kilobytes per sensor)."""


class Converter(Protocol):
    name: str
    """``--format`` value."""
    description: str

    def sniff(self, path: Path, head: bytes) -> bool:
        """True when ``head`` (the first 64 KiB of ``path``) is this format."""
        ...

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        """Convert the files of one recording (one sensor per file, or one file of many sensors)."""
        ...


_REGISTRY: dict[str, Converter] = {}
SNIFF_BYTES = 65536


def register(conv: Converter) -> Converter:
    _REGISTRY[conv.name] = conv
    return conv


# Converter modules by the format each registers, in the order their sniffing is asked (the most specific
# first; generic-csv last).  The names as data: checking a format name (a study.toml) imports no converter.
CONVERTER_MODULES = {"xsens-mt": "xsens_mt", "xsens-dot": "xsens_dot", "mvnx": "mvnx", "opportunity": "opportunity",
                     "apdm": "apdm", "broad": "broad", "generic-csv": "generic_csv"}


def converters() -> dict[str, Converter]:
    """Every registered converter by name; a module imported directly (tests, plugins) registered itself
    early, the rest are imported here (for the side effect of registering)."""
    for mod in CONVERTER_MODULES.values():
        importlib.import_module(f"converters.{mod}")
    return dict(_REGISTRY)


_WIDE = (("UTF-32 LE", b"\xff\xfe\0\0", (False, True, True, True)),
         ("UTF-32 BE", b"\0\0\xfe\xff", (True, True, True, False)),
         ("UTF-16 LE", b"\xff\xfe", (False, True, False, True)),
         ("UTF-16 BE", b"\xfe\xff", (True, False, True, False)))
"""Wide text: its name, its byte order mark, and which of every four bytes are zero in BOM-less text of mostly
ASCII characters (BOMs are tried first: UTF-32's starts like UTF-16's)."""
MTB_HINT = ("an Xsens MT Manager binary log (.mtb); gyrofree reads its text export. Open the .mtb in MT Manager "
            "and export it as text (File > Export, the ASCII/text exporter, one .txt per sensor), then convert "
            "the .txt files")


def _wide_encoding(head: bytes) -> tuple[str, str] | None:
    """(name, iconv name) of UTF-16/UTF-32 text, by its byte order mark or by where its zero bytes are."""
    for name, bom, _ in _WIDE:
        if head.startswith(bom):
            return name, name.split()[0]
    n = min(len(head), 256) // 4 * 4
    zeros = tuple(bool(all(b == 0 for b in head[k:n:4])) for k in range(4))
    return next(((name, name.replace(" ", "")) for name, _, pattern in _WIDE
                 if n >= 4 and b"\0" in head[:n] and zeros == pattern), None)


def read_head(path: Path) -> bytes:
    """The first :data:`SNIFF_BYTES` of ``path``; refuses folders, missing files, and UTF-16 or UTF-32 text
    (Windows "Unicode" exports) with a clear message instead of a parse error."""
    with open_input(path, "; give the files (or a glob) to convert") as f:
        head = f.read(SNIFF_BYTES)
    if (found := _wide_encoding(head)) is not None:
        kind, iconv = found
        raise UserError(f"{path}: the file is {kind} text; gyrofree reads UTF-8/ASCII exports. Save it again as "
                        f"UTF-8 (e.g. iconv -f {iconv} -t UTF-8 {path.name} > {path.stem}-utf8{path.suffix})")
    return head


def detect(path: Path) -> Converter:
    """The converter whose sniffing accepts ``path``, or a UserError saying what was expected."""
    head = read_head(path)
    if not head:
        raise UserError(f"{path}: file is empty; expected one of: {', '.join(sorted(converters()))}")
    for conv in converters().values():
        if conv.sniff(path, head):
            return conv
    if path.suffix.lower() == ".mtb" or head.startswith(b"\xfa\xff"):
        raise UserError(f"{path}: {MTB_HINT}")
    kinds = "; ".join(f"{c.name} ({c.description})" for c in converters().values())
    raise UserError(f"{path}: not a recording format gyrofree knows. Expected one of: {kinds}. "
                    "Set format to force one, or format generic-csv with a mapping for other CSV files")


def check_format(name: str) -> str:
    """``name`` when it is a format (of :data:`CONVERTER_MODULES` or registered), without importing a converter."""
    if name not in CONVERTER_MODULES and name not in _REGISTRY:
        known = ", ".join(sorted({*CONVERTER_MODULES, *_REGISTRY}))
        raise ParameterError("format", f"unknown; expected auto or one of {known}", name)
    return name


def get(name: str) -> Converter:
    return converters()[check_format(name)]


def source_file(path: Path) -> SourceFile:
    """Name, sha256 and size of an input file (streamed)."""
    with open(path, "rb") as f:
        sha256 = hashlib.file_digest(f, "sha256").hexdigest()
        return SourceFile(name=path.name, sha256=sha256, size=f.tell())
