"""Copying an archive's typed records into another: the messages of channels that hold no blocks, events or
previews (a sensor's magnetometer calibration, any record written with ``ArchiveWriter.write_message``),
decoded by the schema embedded in the file and written again with their log time, sensor and channel metadata.
``upgrade`` and ``process`` copy them, so that no record is lost on the way."""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from toolkit.archive.codec.blocks import KIND
from toolkit.archive.codec.schemas import TRANSFORM_SCHEMA
from toolkit.archive.writer import ArchiveWriter


def copy_typed_messages(path: Path, w: ArchiveWriter, skip: Collection[str] = ()) -> None:
    """Write again every message of the file ``path`` on a channel that holds no blocks, events or previews,
    except on the topics ``skip`` (those the caller writes itself)."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            return
        wanted = [ch.topic for ch in summary.channels.values()
                  if (sc := summary.schemas.get(ch.schema_id)) is not None and sc.encoding == "protobuf"
                  and sc.name not in KIND and sc.name != TRANSFORM_SCHEMA and ch.topic not in skip]
        if not wanted:
            return
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=wanted, log_time_order=False):
            meta = {k: v for k, v in channel.metadata.items() if k not in ("sensor", "kind")}
            w.write_message(channel.topic, decoded, message.log_time, channel.metadata.get("sensor", ""), meta)
