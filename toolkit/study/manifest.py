"""What each study output was computed from: content-hash keys and manifests written last.

A task's *key* is the sha256 of a canonical JSON of everything that determines its outputs (the inputs'
sha256, the parameters, gyrofree's version).  When the task finishes, its manifest
``state/<subject>/<name>.<stage>.json`` records the key and each output's size and sha256; it is written
after the outputs (under a temporary name, then renamed), so a manifest exists only for complete outputs.
A task is up to date when its manifest has the current key and every output still has its recorded size and
sha256; otherwise it runs again and replaces its outputs.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from toolkit import __version__

MANIFEST_VERSION = 1


def file_sha256(path: Path) -> str:
    """sha256 (hex) of a file's content, streamed."""
    from converters.registry import source_file

    return source_file(Path(path)).sha256


def task_key(stage: str, **parts: Any) -> str:
    """The content-hash key of a task: sha256 of its stage, gyrofree's version and ``parts`` (JSON)."""
    doc = {"stage": stage, "gyrofree": __version__, "manifest": MANIFEST_VERSION, **parts}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (replacing it) through :mod:`toolkit.safe_output`: a temporary, fsync,
    rename."""
    from toolkit.safe_output import Outputs

    path.parent.mkdir(parents=True, exist_ok=True)
    with Outputs(force=True) as out, out.open(path) as f:
        f.write(data)


def write_json_atomic(path: Path, doc: Any) -> None:
    """A JSON document with sorted keys (the same bytes for the same content), written atomically."""
    write_atomic(path, (json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n").encode())


LEFTOVERS = "leftovers"
"""Folder of a study where a task moves what a killed run of it left (``*.incomplete``) before running
again: kept, never deleted (``gyrofree doctor`` reads an archive's), and out of the way."""


def keep_leftovers(root: Path, found: list[Path]) -> list[Path]:
    """Move crash leftovers of a task's outputs to ``<root>/leftovers/<same relative path>`` (a numbered
    name when one is there already); returns where they went."""
    moved = []
    for p in found:
        rel = p.resolve().relative_to(root.resolve())
        dst = root / LEFTOVERS / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        n = 1
        while os.path.lexists(dst):
            n += 1
            dst = root / LEFTOVERS / rel.with_name(f"{rel.name}.{n}")
        os.rename(p, dst)
        moved.append(dst)
    return moved


def describe_outputs(root: Path, paths: list[Path]) -> list[dict[str, Any]]:
    """``[{path (relative to root), bytes, sha256}]`` of finished outputs."""
    return [{"path": p.relative_to(root).as_posix(), "bytes": p.stat().st_size, "sha256": file_sha256(p)}
            for p in paths]


def read_manifest(path: Path) -> dict[str, Any] | None:
    """The manifest at ``path``, or None when it is missing or unreadable (then the task runs again)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def up_to_date(root: Path, manifest: dict[str, Any] | None, key: str) -> bool:
    """True when ``manifest`` has ``key`` and each of its outputs is on disk with its recorded size and sha256."""
    if not manifest or manifest.get("key") != key:
        return False
    for o in manifest.get("outputs", []):
        p = root / o["path"]
        try:
            if p.stat().st_size != o["bytes"]:
                return False
        except OSError:
            return False
        if file_sha256(p) != o["sha256"]:
            return False
    return True
