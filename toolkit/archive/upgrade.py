"""Rewriting an archive in the current format (``gyrofree upgrade``): v1 (float64 columns) -> v2.

Every sample is kept exactly: the upgrade writes with every channel :data:`exact
<toolkit.archive.codec.blocks_v2.EXACT>` (values with few decimals as scaled integers, the others as
lossless float64), orientations included.  Events, derived-channel records, attachments and the messages of
channels that hold no blocks (a sensor's magnetometer calibration, any record written with
``ArchiveWriter.write_message``: decoded by the schema embedded in the file and written again) are copied;
the FrameTransform previews are regenerated (they are derived from the orientations).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from toolkit.archive.codec.blocks_v2 import EXACT
from toolkit.archive.quantum import Quantum
from toolkit.archive.reader import Archive
from toolkit.archive.typed_messages import copy_typed_messages
from toolkit.archive.writer import ArchiveWriter

LOSSLESS = Quantum(acc=EXACT, gyr=EXACT, mag=EXACT, orientation=EXACT)
"""Every channel exact: what :func:`upgrade` writes."""


def upgrade(inputs: str | Path | Iterable[str | Path], output: str | Path, *, force: bool = False,
            quantum: Quantum = LOSSLESS) -> Path:
    """Read an archive (one file or a split recording) of any version this gyrofree reads and write it as one
    archive of the current version at ``output``; returns ``output``."""
    with Archive(inputs) as a:
        with ArchiveWriter(output, a.info, a.sensors, force=force, inputs=a.paths, quantum=quantum) as w:
            for rec in a.channel_records:
                w.add_channel_metadata(rec)
            for name, media_type, data in a.attachments():
                w.attach(name, data, media_type)
            source = ", ".join(map(str, a.paths))
            for block in a.iter_blocks(per_chunk=True):
                w.write_copied(block, source)
            for path in a.paths:
                copy_typed_messages(path, w)
    return Path(output)
