"""Recovering what a damaged or truncated archive holds (``gyrofree doctor --recover``).

Every usable chunk (its CRC holds, it decompresses and its records parse) is copied message by message,
bytes unchanged, into a new MCAP file written like any archive (zstd chunks, indexes, summary, CRCs; under
a temporary name, renamed when complete).  Metadata records and attachments whose CRC holds are copied too.

A file killed while being written has no gyrofree metadata (the writer adds it when it closes the file);
the recovered archive then gets a ``gyrofree.recording`` record rebuilt from what the data say (subject
and sensors from the topics, start time from the first sample) and ``gyrofree.sensor`` records with
statistics measured on the recovered samples, so every gyrofree command reads it.  Either way the
recording's ``warnings`` say that it was recovered, from which file, and what was lost.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema

from toolkit import __version__
from toolkit.archive import metadata as md
from toolkit.archive.codec import blocks as codec
from toolkit.archive.container.mcap_writer import McapWriter
from toolkit.archive.container.scan import AttachmentReport, ChunkReport, ScanReport, chunk_messages, scan
from toolkit.archive.stats import SensorStats
from toolkit.archive.topics import parse_topic
from toolkit.archive.verify import written_by_gyrofree
from toolkit.archive.writer import DEFAULT_CHUNK_SIZE
from toolkit.errors import UserError
from toolkit.model import RecordingInfo, SensorInfo
from toolkit.safe_output import Outputs


@dataclass
class RecoveryResult:
    """What :func:`recover` wrote."""

    output: Path
    scan: ScanReport
    messages: int = 0
    dropped_unknown_channel: int = 0
    """Messages whose channel was defined in a lost chunk (their topic is unknown)."""
    per_topic: dict[str, int] = field(default_factory=dict)
    rebuilt_metadata: bool = False
    warnings: list[str] = field(default_factory=list)


class _Copier:
    """Receives each usable chunk from :func:`~toolkit.archive.verify.scan` and copies its messages."""

    def __init__(self, writer: McapWriter):
        self.w = writer
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.new_schema: dict[int, int] = {}
        self.new_channel: dict[int, int] = {}
        self.messages = 0
        self.unknown = 0
        self.per_topic: dict[str, int] = {}
        self.imu: dict[str, SensorStats] = {}
        self.imu_channels: dict[str, set[str]] = {}
        self.orientation_sources: dict[str, set[str]] = {}
        self.orientation_spans: dict[str, int] = {}
        """Per sensor: the longest span of its orientation messages (ns)."""
        self.first_ns: int | None = None
        self.attachments = 0

    def attachment(self, a: AttachmentReport, data: bytes) -> None:
        """Copy a sound attachment as soon as it is read (none is held in memory)."""
        self.w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name,
                              media_type=a.media_type, data=data)
        self.attachments += 1

    def _channel_id(self, old: int) -> int | None:
        if old in self.new_channel:
            return self.new_channel[old]
        ch = self.channels.get(old)
        if ch is None:
            return None
        sid = 0
        if ch.schema_id:
            s = self.schemas.get(ch.schema_id)
            if s is None:
                return None
            if s.id not in self.new_schema:
                self.new_schema[s.id] = self.w.register_schema(s.name, s.encoding, s.data)
            sid = self.new_schema[s.id]
        self.new_channel[old] = self.w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata),
                                                             group=ch.metadata.get("sensor", ""))
        return self.new_channel[old]

    def __call__(self, _chunk: ChunkReport, records: list[Schema | Channel | Message]) -> None:
        for rec in chunk_messages(records, self.schemas, self.channels):
            cid = self._channel_id(rec.channel_id)
            if cid is None:
                self.unknown += 1
                continue
            self.w.add_message(cid, log_time=rec.log_time, data=rec.data, publish_time=rec.publish_time,
                               sequence=rec.sequence)
            self.messages += 1
            self._note(self.channels[rec.channel_id], rec)

    def _note(self, ch: Channel, msg: Message) -> None:
        self.per_topic[ch.topic] = self.per_topic.get(ch.topic, 0) + 1
        self.first_ns = msg.log_time if self.first_ns is None else min(self.first_ns, msg.log_time)
        schema = self.schemas.get(ch.schema_id)
        name = schema.name if schema else ""
        parts = parse_topic(ch.topic)
        if codec.KIND.get(name) == "imu" and parts is not None:
            b = codec.decode_message(name, msg.data, parts.sensor)
            self.imu.setdefault(b.sensor, SensorStats(None)).add(b.t_ns)
            chans = self.imu_channels.setdefault(b.sensor, set())
            chans.update(c for c in ("acc", "gyr", "mag") if getattr(b, c) is not None)
        elif codec.KIND.get(name) == "orientation" and parts is not None:
            self.orientation_sources.setdefault(parts.sensor, set()).add(parts.source)
            t = codec.decode_message(name, msg.data, parts.sensor, parts.source).t_ns
            if t.size:
                span = int(t[-1] - t[0])
                self.orientation_spans[parts.sensor] = max(self.orientation_spans.get(parts.sensor, 0), span)

    def stats(self, sensor: str) -> dict[str, Any]:
        """Statistics of the recovered samples of ``sensor`` (its imu channel), ``max_block_ns`` being the longest
        message of any of its block channels: time-window reads widen their start by it."""
        stats: dict[str, Any] = self.imu[sensor].as_dict() if sensor in self.imu else {}
        if sensor in self.orientation_spans:
            stats["max_block_ns"] = max(int(stats.get("max_block_ns") or 0), self.orientation_spans[sensor])
        return stats


def recover(path: str | Path, output: str | Path, *, force: bool = False,
            chunk_size: int = DEFAULT_CHUNK_SIZE) -> RecoveryResult:
    """Copy every usable chunk, metadata record and attachment of ``path`` into a new archive ``output``.

    Refuses (``UserError``) when ``path`` is not an MCAP file at all, when nothing is recoverable, or when
    ``output`` exists (without ``force``) or is ``path`` itself.  ``output`` is written under a temporary
    name (never ``path``'s: ``doctor RUN.mcap.incomplete --recover RUN.mcap`` keeps the leftover) and renamed
    when complete; on any failure nothing is left at ``output`` and ``path`` is untouched.
    """
    path, output = Path(path), Path(output)
    if output.resolve() == path.resolve():
        raise UserError(f"{output}: the recovered archive must not overwrite the damaged file")
    outputs = Outputs(force=force, inputs=[path])
    fh = outputs.open(output)
    try:
        w = McapWriter(fh, chunk_size=chunk_size, threads=False)
        w.start(profile="", library=f"gyrofree {__version__} (doctor --recover)")
        copier = _Copier(w)
        rep = scan(path, on_chunk=copier, on_attachment=copier.attachment)
        if not rep.mcap:
            raise UserError(f"{path}: {rep.problems[0] if rep.problems else 'not an MCAP file'}; nothing to recover")
        if copier.messages == 0 and not rep.metadata and not copier.attachments:
            raise UserError(f"{path}: no complete chunk, metadata or attachment survives; nothing to recover")
        result = RecoveryResult(output=output, scan=rep, messages=copier.messages,
                                dropped_unknown_channel=copier.unknown,
                                per_topic=dict(sorted(copier.per_topic.items())))
        _write_metadata(w, rep, copier, result, path)
        w.finish()
        fh.flush()
        os.fsync(fh.fileno())
        fh.close()
        outputs.commit()
    except BaseException:
        fh.close()
        outputs.discard()
        raise
    return result


def _lost(rep: ScanReport, copier: _Copier) -> list[str]:
    lost = []
    if rep.bad_chunks:
        lost.append(f"{len(rep.bad_chunks)} damaged chunk(s) dropped")
    if not rep.complete:
        lost.append(f"the file ends at byte {rep.readable_until} of {rep.size} (the last, incomplete chunk is lost)")
    if copier.unknown:
        lost.append(f"{copier.unknown} message(s) of channels defined only in a lost chunk dropped")
    return lost


def _write_metadata(w: McapWriter, rep: ScanReport, copier: _Copier, result: RecoveryResult, path: Path) -> None:
    lost = _lost(rep, copier)
    note = (f"recovered by gyrofree doctor from {path.name}: {copier.messages} message(s) in "
            f"{sum(1 for c in rep.chunks if c.usable)} chunk(s) kept" + (f"; {'; '.join(lost)}" if lost else ""))
    result.warnings.append(note)
    recording = rep.metadata_record(md.RECORDING)
    version = (recording or {}).get("archive_version", md.ARCHIVE_VERSION)
    damaged = [n for n, r in rep.metadata if n.startswith("gyrofree.") and not md.record_intact(n, r, version)]
    if damaged:  # never copied: re-signing them would pass damage off as sound
        note += f"; damaged metadata record(s) dropped: {', '.join(damaged)}"
        result.warnings[-1] = note
    if recording is not None and md.RECORDING in damaged:
        recording = None
    is_gyrofree = written_by_gyrofree(rep) or bool(copier.imu)
    wrote_sensor: set[str] = set()
    info: RecordingInfo | None = None
    sensors: list[tuple[SensorInfo, dict[str, Any]]] = []
    channels: list[dict[str, str]] = []
    for name, rec in rep.metadata:
        if name in damaged:
            continue
        if name == md.RECORDING:
            info = md.recording_from_record(rec)
            info.warnings = [*info.warnings, note]
        elif md.is_record(name, md.SENSOR):
            sensor, stats = md.sensor_from_record(rec)
            if sensor.name in copier.imu:  # statistics of what was recovered, not of what was written
                stats = copier.stats(sensor.name)
            sensors.append((sensor, stats))
            wrote_sensor.add(sensor.name)
        elif md.is_record(name, md.CHANNEL):
            channels.append({k: v for k, v in rec.items() if k != md.CHECKSUM})
        else:
            w.add_metadata(name, rec)
    if recording is None and is_gyrofree:
        result.rebuilt_metadata = True
        subjects = sorted({p.subject for t in copier.per_topic if (p := parse_topic(t)) is not None})
        info = RecordingInfo(
            subject=subjects[0] if subjects else "subject",
            start_ns=copier.first_ns,
            clock_source="recovered (first sample of the recovered data)",
            converter="gyrofree doctor --recover",
            converter_version=__version__,
            warnings=[note, "recording metadata was lost with the unfinished file and rebuilt from the data: "
                            "sources, frame detection and converter details are unknown"],
        )
    if is_gyrofree:
        names = sorted(set(copier.imu) | set(copier.orientation_sources))
        for name in names:
            if name in wrote_sensor:
                continue
            s = SensorInfo(name=name, channels=tuple(sorted(copier.imu_channels.get(name, ()))),
                           orientation_sources=tuple(sorted(copier.orientation_sources.get(name, ()))))
            sensors.append((s, copier.stats(name)))
    if info is not None:
        for name, rec in md.archive_records(info, sensors, channels):
            w.add_metadata(name, rec)
