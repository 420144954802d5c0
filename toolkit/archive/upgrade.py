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

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from toolkit.archive.codec.blocks import KIND
from toolkit.archive.codec.blocks_v2 import EXACT
from toolkit.archive.codec.schemas import TRANSFORM_SCHEMA
from toolkit.archive.quantum import Quantum
from toolkit.archive.reader import Archive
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
                _copy_records(path, w)
    return Path(output)


def _copy_records(path: Path, w: ArchiveWriter) -> None:
    """Write again every message of the file ``path`` on a channel that holds no blocks, events or previews,
    decoded by its embedded schema, with its log time, sensor and channel metadata."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            return
        wanted = [ch.topic for ch in summary.channels.values()
                  if (sc := summary.schemas.get(ch.schema_id)) is not None and sc.encoding == "protobuf"
                  and sc.name not in KIND and sc.name != TRANSFORM_SCHEMA]
        if not wanted:
            return
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=wanted, log_time_order=False):
            meta = {k: v for k, v in channel.metadata.items() if k not in ("sensor", "kind")}
            w.write_message(channel.topic, decoded, message.log_time, channel.metadata.get("sensor", ""), meta)
