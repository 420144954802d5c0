"""Body-placement mappings: which body segment each sensor is strapped to.

Two formats are read, told apart by content:

* OpenSense's ``myIMUMappings.xml`` (``<ExperimentalSensor name="_00B42268"><name_in_model>torso_imu
  </name_in_model>``): the sensor name loses its leading ``_``, the segment its trailing ``_imu``
  (``torso_imu`` -> ``torso``, ``tibia_r_imu`` -> ``tibia_r``);
* a small TOML file with a ``[placement]`` table: ``00B421AF = "pelvis"``.

Keys are device ids or sensor names, matched case-insensitively.
"""

from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from toolkit.errors import InputFormatError, UserError

OPENSENSE_FILE = "myIMUMappings.xml"


@dataclass
class Placement:
    """``segments[key]`` = body segment for a sensor key (upper-cased device id or name)."""

    source: str
    """File name the mapping came from."""
    segments: dict[str, str] = field(default_factory=dict)
    model_names: dict[str, str] = field(default_factory=dict)
    """OpenSense ``name_in_model`` as written (``torso_imu``), for the record."""
    trial_prefix: str = ""

    def segment_for(self, *keys: str) -> str:
        """Segment of the first key that the mapping names ('' when none does)."""
        return next((self.segments[k.upper()] for k in keys if k and k.upper() in self.segments), "")


def read_opensense(path: Path, data: bytes) -> Placement:
    """An OpenSense ``myIMUMappings.xml`` (XsensDataReaderSettings) read from ``data``, the bytes of ``path``."""
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:  # the parser's message, and its position
        raise InputFormatError(path, f"not well-formed XML ({e})", line=e.position[0], column=e.position[1]) from None
    sensors = root.findall(".//ExperimentalSensor")
    if not sensors:
        raise InputFormatError(path, "expected OpenSense <ExperimentalSensor name=...><name_in_model> entries "
                               "(an XsensDataReaderSettings file)")
    out = Placement(source=path.name, trial_prefix=(root.findtext(".//trial_prefix") or "").strip())
    for s in sensors:
        key = (s.get("name") or "").strip().lstrip("_").upper()
        model = (s.findtext("name_in_model") or "").strip()
        if not key or not model:
            raise InputFormatError(path, "an <ExperimentalSensor> lacks its name attribute or <name_in_model>")
        out.segments[key] = model[: -len("_imu")] if model.lower().endswith("_imu") else model
        out.model_names[key] = model
    return out


def read_toml(path: Path, data: bytes) -> Placement:
    """A TOML placement file (a ``[placement]`` table of ``sensor = "segment"``) read from ``data``."""
    try:
        table = tomllib.loads(data.decode("utf-8")).get("placement")
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputFormatError(path, f"not valid TOML ({e})") from None
    if not isinstance(table, dict) or not table:
        raise InputFormatError(path, 'expected a [placement] table such as  00B421AF = "pelvis"')
    out = Placement(source=path.name)
    for key, value in table.items():
        if not isinstance(value, str) or not value.strip():
            raise InputFormatError(path, f"placement of {key!r} must be a non-empty string (a body segment)")
        out.segments[str(key).upper()] = value.strip()
    return out


def read_placement(path: str | Path) -> Placement:
    """Read a placement mapping by content (XML -> OpenSense, else TOML)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: no such placement file") from None
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror})") from None
    xml = data[:256].lstrip(b"\xef\xbb\xbf").lstrip().startswith(b"<")
    return (read_opensense if xml else read_toml)(path, data)


def find_next_to(paths: list[Path]) -> Path | None:
    """An OpenSense ``myIMUMappings.xml`` in the folder of the inputs, if there is exactly one such folder."""
    folders = {p.resolve().parent for p in paths}
    if len(folders) != 1:
        return None
    candidate = folders.pop() / OPENSENSE_FILE
    return candidate if candidate.is_file() else None
