"""``gyrofree info --verify``: every check of the container scan (:func:`~toolkit.archive.container.scan.scan`),
plus the gyrofree metadata, the summary statistics against the messages actually present, and the sha256
and size of each source file recorded in ``gyrofree.recording`` against an attached copy when there is one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit.archive import metadata as md
from toolkit.archive.container.scan import AttachmentReport, ChunkReport, ScanReport, scan

__all__ = ["AttachmentReport", "ChunkReport", "RecordingVerifyReport", "ScanReport", "VerifyReport", "scan",
           "verify", "verify_archive", "written_by_gyrofree"]


def written_by_gyrofree(rep: ScanReport) -> bool:
    """Written by gyrofree: a ``gyrofree.recording`` record, gyrofree schemas, or gyrofree's library name in
    the MCAP header (when metadata and chunks are lost)."""
    return (rep.metadata_record(md.RECORDING) is not None
            or any(s.name.startswith("gyrofree.") for s in rep.schemas.values())
            or rep.library.startswith("gyrofree "))


@dataclass
class VerifyReport:
    """Result of :func:`verify_archive`: ``ok`` is True when no problem was found."""

    path: Path
    checks: list[str] = field(default_factory=list)
    """What was checked and passed, one line each."""
    problems: list[str] = field(default_factory=list)
    """What failed, one line each (file damage, CRC mismatches, source files that differ)."""
    notes: list[str] = field(default_factory=list)
    """What could not be checked (no CRC written, source not attached)."""
    scan: ScanReport | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "ok": self.ok, "checks": self.checks, "problems": self.problems,
                "notes": self.notes}

    def text(self) -> str:
        lines = [f"{self.path}: {'OK' if self.ok else 'DAMAGED'}"]
        lines += [f"  ok       {c}" for c in self.checks]
        lines += [f"  PROBLEM  {p}" for p in self.problems]
        lines += [f"  note     {n}" for n in self.notes]
        return "\n".join(lines)


def verify_archive(path: str | Path) -> VerifyReport:
    """Check one archive file end to end (``gyrofree info --verify``).

    Checks: MCAP structure (magic, every record parses, footer and closing magic present), the CRC of every
    chunk, attachment, the data section and the summary; the summary statistics against the messages
    present; the ``gyrofree.recording`` metadata; and for each source file listed there, its sha256 and size
    against the attachment of the same name when the archive carries one (``--attach-source``).

    Raises :class:`~toolkit.errors.UserError` only when the file cannot be opened; damage is reported in
    the returned :class:`VerifyReport` (``ok`` False), never raised.
    """
    rep = scan(path)
    v = VerifyReport(path=Path(path), scan=rep)
    v.problems += rep.problems
    if not rep.mcap:
        return v
    if rep.complete:
        v.checks.append(f"MCAP structure complete ({rep.size} bytes, footer and closing magic present)")
    good = [c for c in rep.chunks if c.crc == "ok"]
    unchecked = [c for c in rep.chunks if c.crc == "none"]
    if rep.chunks and not rep.bad_chunks:
        v.checks.append(f"{len(good)} chunk CRC(s) match" + (f", {len(unchecked)} without CRC" if unchecked else ""))
    elif not rep.chunks:
        v.notes.append("the file holds no chunk")
    if unchecked:
        v.notes.append(f"{len(unchecked)} chunk(s) carry no CRC (written with CRCs off): contents not checked")
    if rep.data_crc == "ok":
        v.checks.append("data section CRC matches")
    elif rep.data_crc == "none" and rep.data_end:
        v.notes.append("no data section CRC written")
    if rep.summary_crc == "ok":
        v.checks.append("summary CRC matches")
    for a in rep.attachments:
        if a.crc == "ok":
            v.checks.append(f"attachment {a.name!r} CRC matches")
    if rep.statistics is not None:
        want = dict(rep.statistics.channel_message_counts)
        have = rep.messages_per_channel
        diff = [cid for cid in set(want) | set(have) if int(want.get(cid, 0)) != int(have.get(cid, 0))]
        if diff:
            topics = ", ".join(rep.channels[c].topic if c in rep.channels else str(c) for c in sorted(diff))
            v.problems.append(f"message counts differ from the summary statistics on {topics}")
        else:
            v.checks.append(f"{rep.messages} messages, as the summary statistics say")
    rec = rep.metadata_record(md.RECORDING)
    if rec is None:
        if written_by_gyrofree(rep):
            v.problems.append(f"no {md.RECORDING} metadata (the file was not closed by gyrofree)")
        else:
            v.problems.append(f"not a gyrofree archive: no {md.RECORDING} metadata "
                              f"(written by {rep.library or 'an unknown library'})")
        return v
    version = rec.get("archive_version", "")
    problem = md.check_archive_version(version)
    if problem:
        v.problems.append(problem)
    else:
        v.checks.append(f"{md.RECORDING} metadata present (archive version {version})")
        _verify_metadata(v, rep, version)
    _verify_sources(v, rec, [a for a in rep.attachments if a.crc != "bad"])
    return v


def _verify_metadata(v: VerifyReport, rep: ScanReport, version: str) -> None:
    """Every gyrofree metadata record's checksum (archive v2 and later), and no two records of one name."""
    mine = [(n, r) for n, r in rep.metadata if n.startswith("gyrofree.")]
    bad = []
    for name, rec in mine:
        try:
            md.check_record(rep.path, name, rec, version)
        except md.MetadataDamaged as e:
            bad.append(str(e))
    v.problems += bad
    if not bad and version.isdigit() and int(version) >= 2:
        v.checks.append(f"{len(mine)} metadata record checksum(s) match")
    names = [n for n, _ in mine]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice and version.isdigit() and int(version) >= 2:
        v.problems.append(f"metadata records share a name: {', '.join(twice)}")


def _verify_sources(v: VerifyReport, rec: dict[str, str], attached: list[AttachmentReport]) -> None:
    try:
        sources = json.loads(rec.get("sources", "[]"))
    except ValueError:
        v.problems.append(f"{md.RECORDING}: the sources field is not valid JSON")
        return
    by_name: dict[str, AttachmentReport] = {}
    for a in attached:
        by_name.setdefault(a.name, a)
        by_name.setdefault(Path(a.name).name, a)
    for s in sources:
        name = str(s.get("name", ""))
        a = by_name.get(name)
        if a is None:
            v.notes.append(f"source {name}: not attached, sha256 {str(s.get('sha256', ''))[:12]}… not checked")
        elif a.sha256 != s.get("sha256"):
            v.problems.append(f"source {name}: attached copy has sha256 {a.sha256[:12]}…, the metadata records "
                              f"{str(s.get('sha256'))[:12]}…")
        elif s.get("size") is not None and int(s["size"]) != a.size:
            v.problems.append(f"source {name}: attached copy has {a.size} bytes, the metadata records {s['size']}")
        else:
            v.checks.append(f"source {name}: attached copy matches the recorded sha256 and size")


@dataclass
class RecordingVerifyReport:
    """:func:`verify` of every file of a recording (a day-split recording has several)."""

    reports: list[VerifyReport]

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.reports)

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "files": [r.as_dict() for r in self.reports]}

    def text(self) -> str:
        return "\n".join(r.text() for r in self.reports)


def verify(paths: str | Path | list[str | Path] | tuple[str | Path, ...]) -> RecordingVerifyReport:
    """:func:`verify_archive` on each file (``gyrofree info --verify``); ``.ok`` is True when all pass."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    return RecordingVerifyReport([verify_archive(p) for p in paths])
