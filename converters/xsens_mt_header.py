"""The header of an Xsens MT Manager text export: ``//`` lines, the column line and the delimiter.

Three header dialects occur:

* MT Manager 4.x (*short*): ``// Start Time: Unknown``, ``// Update Rate: 100.0Hz``, ``// Filter Profile:``,
  ``// Option Flags: AHS Disabled ICC Disabled``, ``// Firmware Version: 4.0.2``;
* MT Manager 2019–2022 (*long*): ``// General information:`` / ``//  MT Manager version:`` /
  ``//  XDA version:`` / ``// Device information:`` / ``//  DeviceId:`` / ``//  ProductCode:`` / ... /
  ``// Coordinate system: ENU`` — and no update-rate line;
* no header at all: the file starts with the column line.

The column line that follows names the columns (``PacketCounter``, ``Acc_X``, ``Mat[1][1]``, ...), separated by
tab, comma, semicolon or spaces.  A UTF-8 byte-order mark and CRLF line endings are accepted.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit import conventions as cv
from toolkit.errors import GyrofreeError, InputFormatError
from toolkit.limits import RATE_HZ

BOM = b"\xef\xbb\xbf"

KNOWN_GROUPS: dict[str, tuple[str, ...]] = {
    "counter": ("PacketCounter",),
    "sample_time_fine": ("SampleTimeFine",),
    "date": ("Year", "Month", "Day", "Second"),
    "utc": ("UTC_Nano", "UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour", "UTC_Minute", "UTC_Second", "UTC_Valid"),
    "acc": ("Acc_X", "Acc_Y", "Acc_Z"),
    "gyr": ("Gyr_X", "Gyr_Y", "Gyr_Z"),
    "mag": ("Mag_X", "Mag_Y", "Mag_Z"),
    "quat": ("Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3"),
    "euler": ("Roll", "Pitch", "Yaw"),
    # written in column order Mat[1][1] Mat[2][1] Mat[3][1] Mat[1][2] ...; Mat[i][j] is row i, column j of R_GS
    "mat": tuple(f"Mat[{i}][{j}]" for j in (1, 2, 3) for i in (1, 2, 3)),
}
"""The columns whose meaning the converter knows, in the groups an export writes together (a group is present
or absent as a whole); any other column is kept out of the archive and reported."""
KNOWN_COLUMNS = frozenset(c for g in KNOWN_GROUPS.values() for c in g)
# The data columns mark a column line as MT Manager's (sniffing), not the generic counters (Xsens DOT CSV also
# starts with PacketCounter,SampleTimeFine but has Quat_W / FreeAcc_X).
_MARKER_COLUMNS = frozenset(c for g in ("acc", "gyr", "mag", "quat", "euler", "mat") for c in KNOWN_GROUPS[g])

DELIMITERS = {"\t": "tab", ";": "semicolon", ",": "comma", " ": "space"}
"""The delimiters, in the order a column line is tried for them (spaces last: runs of them)."""
TEXT_FIELDS = ("Filter Profile", "Hardware Version", "MT Manager version", "XDA version", "Coordinate system",
               "Start Time")
"""Header lines kept in ``SensorInfo.extra`` (snake_case keys) as written; the coordinate system upper-cased."""

_KEY_VALUE = re.compile(r"^//\s*(?P<key>[^:]+?)\s*:\s*(?P<value>.*?)\s*$")
_FLAG = re.compile(r"\s*([^,]+?)\s+(Enabled|Disabled)\b", re.IGNORECASE)
_RATE = re.compile(r"^\s*([-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|[-+]?inf(?:inity)?|nan)\s*Hz\s*$",
                   re.IGNORECASE)


@dataclass
class MtHeader:
    """What the header lines and the column line of one export say.

    ``columns`` are the column names in file order; ``data_line`` is the 1-based line number of the first
    data row; ``data_offset`` its byte offset in the file.
    """

    path: Path
    columns: list[str]
    delimiter: str
    data_line: int
    data_offset: int
    style: str
    """``short`` (MT Manager 4.x), ``long`` (2019–2022) or ``none`` (headerless)."""
    fields: dict[str, str] = field(default_factory=dict)
    """Every ``// key: value`` line, as written (keys stripped)."""
    trailing_delimiter: bool = False
    """Lines end with a delimiter (an empty last cell that is not a column)."""
    field_lines: dict[str, int] = field(default_factory=dict)
    """1-based line of every ``// key: value`` field."""

    def text(self, key: str) -> str:
        """The value of the ``// key: value`` line as written, '' when there is none."""
        return self.fields.get(key, "")

    @property
    def update_rate_hz(self) -> float | None:
        """``// Update Rate: 100.0Hz`` in Hz, None when absent."""
        text = self.fields.get("Update Rate", "")
        m = _RATE.search(text)
        if not text:
            return None
        if not m or not RATE_HZ.holds(float(m.group(1))):
            raise InputFormatError(self.path, f"update rate {text!r}: expected a number of Hz {RATE_HZ.text()}, "
                                   "such as '100.0Hz'", line=self.field_lines.get("Update Rate"))
        return float(m.group(1))

    @property
    def start_ns(self) -> int | None:
        """``// Start Time:`` as ns since the epoch (UTC when it names no zone); None when unknown or not a time.
        A time outside :data:`toolkit.conventions.TIME_RANGE_TEXT` is refused with its line."""
        text = self.text("Start Time").strip()
        try:
            t = None if text.lower() in ("unknown", "n/a") or text.isdigit() else cv.parse_time(text, in_range=False)
        except GyrofreeError:
            return None
        if t is not None and not cv.EARLIEST_NS <= t <= cv.LATEST_NS:
            raise InputFormatError(self.path, f"Start Time {text!r}: expected a time within {cv.TIME_RANGE_TEXT} "
                                   "(or give start_ns)", line=self.field_lines.get("Start Time"))
        return t

    def metadata(self) -> dict[str, Any]:
        """Header facts for ``SensorInfo.extra`` (typed where the meaning is known)."""
        out: dict[str, Any] = {"header_style": self.style, "delimiter": DELIMITERS[self.delimiter],
                               "columns": list(self.columns), "header": dict(self.fields)}
        out.update({key.lower().replace(" ", "_"): v.upper() if key == "Coordinate system" else v
                    for key in TEXT_FIELDS if (v := self.text(key))})
        if "Option Flags" in self.fields:  # 4.x writes them space separated, 2022 comma separated
            out["option_flags"] = {name.strip(): state.lower() == "enabled"
                                   for name, state in _FLAG.findall(self.fields["Option Flags"])}
        if (rate := self.update_rate_hz) is not None:
            out["update_rate_hz"] = rate
        if unknown := [c for c in self.columns if c not in KNOWN_COLUMNS]:
            out["ignored_columns"] = unknown
        return out


def split_column_line(line: str) -> tuple[list[str], str]:
    """Column names and delimiter of a column line (tab, then semicolon, comma, runs of spaces)."""
    d = next((d for d in DELIMITERS if d in line), " ")  # the first the line has; spaces as runs of them
    return (line.split() if d == " " else [c.strip() for c in line.split(d)]), d


def _split_head(head: bytes) -> tuple[list[tuple[int, str]], tuple[int, str, int] | None]:
    """The ``//`` and blank lines at the start of ``head`` (a BOM skipped) as ``(1-based line, text)``, and the
    first other line as ``(line, text, byte offset of its end)``."""
    start = len(BOM) if head.startswith(BOM) else 0
    lines = []
    for lineno, raw in enumerate(head[start:].split(b"\n"), start=1):
        end = min(start + len(raw) + 1, len(head))
        line = raw.rstrip(b"\r").decode("utf-8", errors="replace")
        if line.strip() and not line.startswith("//"):
            return lines, (lineno, line, end)
        lines.append((lineno, line))
        start = end
    return lines, None


def sniff(head: bytes) -> bool:
    """True when ``head`` starts like an MT Manager export (``//`` lines and/or its column line)."""
    comments, column = _split_head(head)
    names = split_column_line(column[1])[0] if column else []
    if not any(n in _MARKER_COLUMNS for n in names):
        return False
    if any(line.startswith("//") for _, line in comments):
        return True
    # headerless: the column line alone must read as MT Manager's (mostly its own column names)
    known = sum(n in KNOWN_COLUMNS for n in names)
    return names[0] in KNOWN_COLUMNS and 3 * known >= 2 * len(names)


def read_header(path: Path, max_bytes: int = 1 << 20) -> MtHeader:
    """Parse the ``//`` lines and the column line of ``path``; raise InputFormatError when they are wrong."""
    with open(path, "rb") as f:
        head = f.read(max_bytes)
    comments, column = _split_head(head)
    if column is None:
        raise InputFormatError(path, "no column header line found (expected a line naming PacketCounter, Acc_X, "
                               "... after the '//' header lines)")
    pairs = [(lineno, m["key"], m["value"]) for lineno, line in comments if (m := _KEY_VALUE.match(line))]
    # section titles such as "General information:" (the long dialect) are no fields
    titles = {k for _, k, v in pairs if v == "" and k.lower().endswith(("information", "settings"))}
    fields = {k: v for _, k, v in pairs if k not in titles}
    field_lines = {k: lineno for lineno, k, _ in pairs if k not in titles}
    lineno, line, end = column
    columns, delim = split_column_line(line)
    named = any(n in _MARKER_COLUMNS for n in columns)  # the column line names MT Manager's columns
    if not named and not any(name in line for name in _MARKER_COLUMNS):
        raise InputFormatError(path, "expected the column header line of an MT Manager export "
                               "(PacketCounter, Acc_X, ..., Quat_q0 or Mat[1][1]) after the '//' lines, "
                               f"found {line[:60]!r}", line=lineno)
    if not named or (delim == " " and len(columns) < 2):
        raise InputFormatError(path, "cannot tell the delimiter of the column line (expected tab, comma, semicolon "
                               "or spaces between column names)" + ("" if named else f", found {line[:60]!r}"),
                               line=lineno)
    trailing = delim != " " and len(columns) > 1 and columns[-1] == ""
    if trailing:  # every line ends with a delimiter: an empty last cell that is no column
        columns = columns[:-1]
    if "" in columns:
        raise InputFormatError(path, f"column line has an empty column name (column {columns.index('') + 1})",
                               line=lineno)
    if dup := sorted({c for c in columns if columns.count(c) > 1}):
        raise InputFormatError(path, f"column line names {', '.join(dup)} more than once", line=lineno)
    return MtHeader(path=path, columns=columns, delimiter=delim, data_line=lineno + 1, data_offset=end,
                    style="long" if titles else ("short" if fields else "none"), fields=fields,
                    trailing_delimiter=trailing, field_lines=field_lines)
