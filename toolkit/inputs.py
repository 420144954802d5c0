"""Expanding what a user names as input — files, folders and globs — into the files a stage reads.

One rule for every stage: a named file is taken as is, a glob takes the regular files it matches, a folder
takes its regular, non-hidden files that fit the stage (recordings for ``convert``, ``*.mcap`` for the
stages reading archives).  The result has no duplicates (the same file reached twice counts once) and says
for each file whether the user named it: a named file that is no known format is an error, a side file found
in a folder (notes, scripts, legends) is skipped.
"""

from __future__ import annotations

import glob
import stat
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from toolkit.errors import InputError

PathLike = str | Path
"""A path as a string or :class:`~pathlib.Path`."""
Inputs = PathLike | Iterable[PathLike]
"""One path or several (files, folders, globs)."""

SIDE_SUFFIXES = frozenset({".xml", ".toml", ".json", ".md", ".py", ".license", ".pdf", ".png", ".jpg"})
"""Files in a folder that describe the recording (or the study) rather than hold it."""
SIDE_PREFIXES = ("LICENSE", "README", "NOTICE")


@dataclass(frozen=True)
class InputFile:
    """One file to read, and whether the user named it (directly or by a glob) or a folder held it."""

    path: Path
    named: bool


def recording_file(path: Path) -> bool:
    """A folder's file that may hold a recording (not hidden, not a side file)."""
    return (not path.name.startswith(".") and path.suffix.lower() not in SIDE_SUFFIXES
            and not path.name.upper().startswith(SIDE_PREFIXES))


def archive_file(path: Path) -> bool:
    """A folder's file that is an archive (``*.mcap``, not hidden)."""
    return path.suffix == ".mcap" and not path.name.startswith(".")


def open_input(path: Path, folder: str) -> BinaryIO:
    """``path`` opened to read bytes; an InputError naming it when it is missing, unreadable or a folder
    (``folder`` follows "is a folder" and says what was expected instead)."""
    try:
        return open(path, "rb")  # noqa: SIM115 - the caller closes it
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, f"is a folder{folder}") from None
    except OSError as e:
        raise InputError(path, f"cannot open ({e.strerror})") from None


def as_list(inputs: Inputs) -> list[PathLike]:
    """One path or an iterable of them -> a list."""
    return [inputs] if isinstance(inputs, (str, Path)) else list(inputs)


def expand_inputs(inputs: Inputs, fits: Callable[[Path], bool] = recording_file,
                  what: str = "recording file") -> list[InputFile]:
    """Files, folders and globs -> unique :class:`InputFile` in the order named (folders and globs sorted).

    ``fits`` picks a folder's files, ``what`` names them in the error for a folder without one.  Raises
    :class:`~toolkit.errors.InputError` for a path that does not exist, a glob that matches nothing and a
    folder with nothing that fits.
    """
    found: list[InputFile] = []
    for item in as_list(inputs):
        p = Path(item)
        if p.is_dir():
            inside = sorted(x for x in p.iterdir() if x.is_file() and fits(x))
            if not inside:
                raise InputError(p, f"folder holds no {what}")
            found += [InputFile(x, False) for x in inside]
        elif p.exists():
            if stat.S_ISFIFO(p.stat().st_mode) or stat.S_ISSOCK(p.stat().st_mode):
                # opening a FIFO waits for a writer; a pipe (`<(zcat x.gz)`) cannot be read twice
                raise InputError(p, "is a pipe, not a file: gyrofree reads an input more than once and seeks in "
                                 "it (a pipe can be read once, a FIFO waits for a writer); save it to a file first")
            found.append(InputFile(p, True))
        elif any(c in str(item) for c in "*?["):
            matched = sorted(Path(x) for x in glob.glob(str(item)) if Path(x).is_file())
            if not matched:
                raise InputError(item, "no file matches")
            found += [InputFile(x, True) for x in matched]
        else:
            raise InputError(p, "no such file or folder")
    unique: dict[Path, InputFile] = {}
    for f in found:
        key = f.path.resolve()
        prev = unique.get(key)
        unique[key] = InputFile(prev.path if prev else f.path, f.named or (prev.named if prev else False))
    return list(unique.values())


def archive_paths(inputs: Inputs) -> list[Path]:
    """The ``.mcap`` files of archive inputs (files, folders of ``*.mcap``, globs), without duplicates."""
    return [f.path for f in expand_inputs(inputs, archive_file, ".mcap file")]
