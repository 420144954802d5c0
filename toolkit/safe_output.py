"""Every file a command writes goes through here: nothing already on disk is lost, ever.

One command's outputs form one :class:`Outputs` set.  Each output is checked before anything is written,
written under a temporary name that is created exclusively (``O_CREAT | O_EXCL | O_NOFOLLOW``: never an
existing file, never through a symbolic link), and all outputs are renamed to their final names together
once every one is complete (:meth:`Outputs.commit`); on a failure every temporary is removed
(:meth:`Outputs.discard`), so a command's outputs appear together or not at all.

The rules, checked for every output:

* an output that is one of the command's inputs is refused (``process --force`` may replace its input:
  the new archive holds everything the old one did);
* an existing output is refused unless ``force``; with ``force`` only a regular file is replaced, never a
  symbolic link, a folder or a device;
* a crash leftover (``OUT.incomplete``, the temporary of a run that was killed) is never overwritten or
  deleted: the output is refused with how to recover the leftover;
* the folder must exist and be writable.

The temporary of ``OUT`` is ``OUT.incomplete`` (a killed run leaves it there for ``gyrofree doctor``);
when that name is one of the inputs (``doctor OUT.incomplete --recover OUT``) another unique name
``OUT.<n>.incomplete`` is used, so a temporary is never an input.
"""

from __future__ import annotations

import glob
import os
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO

from toolkit.errors import OutputExistsError, UserError

INCOMPLETE_SUFFIX = ".incomplete"
_OPEN_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
_NOTHING = "nothing was written"


def incomplete_path(path: str | Path) -> Path:
    """Where a file being written lives until it is complete (and where a killed run leaves it)."""
    path = Path(path)
    return path.with_name(path.name + INCOMPLETE_SUFFIX)


def leftovers(path: str | Path) -> list[Path]:
    """Crash leftovers of ``path``: ``path.incomplete`` and ``path.<n>.incomplete`` that exist."""
    path = Path(path)
    found = [p for p in [incomplete_path(path)] if os.path.lexists(p)]
    pattern = glob.escape(str(path)) + ".*" + INCOMPLETE_SUFFIX
    found += sorted(Path(p) for p in glob.glob(pattern) if Path(p).name[len(path.name) + 1 : -len(INCOMPLETE_SUFFIX)]
                    .isdigit())
    return found


def how_to_recover(leftover: Path) -> str:
    """What to do with a crash leftover, said in the messages that refuse to touch it."""
    if leftover.name.endswith(".mcap" + INCOMPLETE_SUFFIX) or ".mcap." in leftover.name:
        return (f"rescue it with `gyrofree doctor {leftover} --recover NEW.mcap`, or move it away if it is not "
                "needed")
    return "move it away or delete it if it is not needed"


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _kind(mode: int) -> str:
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a named pipe"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def check_output(path: str | Path, force: bool = False, *, inputs: Iterable[str | Path] = (),
                 replace_inputs: bool = False) -> None:
    """Refuse ``path`` as an output (``UserError``, before anything is written) when writing it could lose
    something: see the module docstring for the rules."""
    path = Path(path)
    if path.name.endswith(INCOMPLETE_SUFFIX):
        raise UserError(f"{path}: an output name must not end in {INCOMPLETE_SUFFIX} (that marks files left by "
                        f"a run that did not finish); {_NOTHING}")
    if not path.name or path.name in (".", ".."):
        raise UserError(f"{path}: expected a file name; {_NOTHING}")
    for src in inputs:
        if _same_file(path, Path(src)):
            if replace_inputs and force:
                break
            if replace_inputs:
                raise OutputExistsError(path, what="is an input of this command")
            raise UserError(f"{path}: is an input of this command; choose another output name ({_NOTHING})")
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        st = None
    except OSError as e:
        raise UserError(f"{path}: cannot check the output ({e.strerror or e}); {_NOTHING}") from None
    if st is not None:
        if not stat.S_ISREG(st.st_mode):
            raise UserError(f"{path}: exists and is {_kind(st.st_mode)}; gyrofree replaces only regular files "
                            f"({_NOTHING})")
        if not force:
            raise OutputExistsError(path)
    left = [p for p in leftovers(path) if not any(_same_file(p, Path(s)) for s in inputs)]
    if left:
        raise UserError(f"{left[0]}: left by an earlier run that did not finish, and possibly the only copy of "
                        f"its data; gyrofree never overwrites it: {how_to_recover(left[0])} ({_NOTHING})")
    check_folder(path)


def check_folder(path: str | Path) -> None:
    """Refuse ``path`` when its folder does not exist or cannot be written."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"{path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{path}: the folder {parent} is not writable")


class Outputs:
    """The outputs of one command: checked, written under exclusive temporary names, renamed together.

    Use as a context manager (commit on success, discard on an exception), or call :meth:`commit` /
    :meth:`discard` yourself.  ``inputs`` are the command's input files: an output or a temporary is never
    one of them.
    """

    def __init__(self, *, force: bool = False, inputs: Iterable[str | Path] = (), replace_inputs: bool = False,
                 text_names: bool = False):
        self.force = force
        self.text_names = text_names
        """The outputs' names go to a library that takes them as UTF-8 text (pyarrow, Rerun): a name holding
        bytes of another encoding (``M\xfcller.rrd`` from a Latin-1 disk) is refused up front, not met there
        as a UnicodeEncodeError."""
        self.inputs = [Path(p) for p in inputs]
        self.replace_inputs = replace_inputs
        self._pending: list[tuple[Path, Path]] = []  # (temporary, final)
        self.committed: list[Path] = []

    def __enter__(self) -> Outputs:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()

    def check(self, path: str | Path) -> Path:
        """Refuse ``path`` now (before any work) if it may not be written; returns it as a ``Path``."""
        path = Path(path)
        if self.text_names:
            try:
                os.fspath(path).encode("utf-8")
            except UnicodeEncodeError:
                raise UserError(f"{path}: the name is not valid UTF-8 text (bytes of another encoding), which this "
                                f"output's writer needs; choose another name ({_NOTHING})") from None
        check_output(path, self.force, inputs=self.inputs, replace_inputs=self.replace_inputs)
        if any(_same_file(path, final) for _, final in self._pending):
            raise UserError(f"{path}: named twice as an output of this command ({_NOTHING})")
        return path

    def open(self, path: str | Path) -> BinaryIO:
        """Check ``path`` and create its temporary exclusively; returns it open for writing (binary)."""
        path = self.check(path)
        for n in range(1, 1000):
            tmp = incomplete_path(path) if n == 1 else path.with_name(f"{path.name}.{n}{INCOMPLETE_SUFFIX}")
            if any(_same_file(tmp, s) for s in self.inputs):
                continue
            try:
                fd = os.open(tmp, _OPEN_FLAGS, 0o666)
            except FileExistsError:
                if n == 1:  # not an input (checked above), so a leftover that appeared meanwhile: leave it
                    raise UserError(f"{tmp}: appeared while checking the output; gyrofree never overwrites it: "
                                    f"{how_to_recover(tmp)} ({_NOTHING})") from None
                continue
            except OSError as e:
                raise UserError(f"{path}: cannot create {tmp.name} ({e.strerror or e}); {_NOTHING}") from None
            self._pending.append((tmp, path))
            return os.fdopen(fd, "wb")
        raise UserError(f"{path}: no free temporary name next to it ({_NOTHING})")

    def reserve(self, path: str | Path) -> Path:
        """Like :meth:`open` for writers that take a file name (pyarrow, rerun, matplotlib): the temporary
        exists (empty) and is ours; write to the returned name."""
        self.open(path).close()
        return self._pending[-1][0]

    def temporary(self, path: str | Path) -> Path:
        """The temporary of a pending output ``path``."""
        for tmp, final in self._pending:
            if final == Path(path):
                return tmp
        raise KeyError(str(path))

    @property
    def pending(self) -> list[Path]:
        """Final names of outputs written but not yet committed."""
        return [final for _, final in self._pending]

    def commit(self) -> list[Path]:
        """Give every temporary its final name (after making it durable); returns the final names.

        Each final name is checked again just before (it may have appeared meanwhile): a refusal then
        discards everything not yet renamed."""
        try:
            for tmp, final in self._pending:
                _fsync(tmp)
                try:
                    st = os.lstat(final)
                except FileNotFoundError:
                    st = None
                if st is not None and (not stat.S_ISREG(st.st_mode) or not self.force) and not (
                        self.replace_inputs and self.force and any(_same_file(final, s) for s in self.inputs)):
                    raise UserError(f"{final}: appeared while it was being written; it is untouched and the new "
                                    f"file is discarded")
            folders = set()
            while self._pending:
                tmp, final = self._pending[0]
                os.replace(tmp, final)
                self._pending.pop(0)
                self.committed.append(final)
                folders.add(final.parent)
            for d in folders:
                _fsync_dir(d)
        except BaseException:
            self.discard()
            raise
        return list(self.committed)

    def discard(self) -> None:
        """Remove every temporary not yet committed (only ours: each was created exclusively)."""
        while self._pending:
            tmp, _ = self._pending.pop()
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass

    def forget(self, path: str | Path) -> None:
        """Drop one pending output, removing its temporary (e.g. a split file that stayed empty)."""
        for i, (tmp, final) in enumerate(self._pending):
            if final == Path(path):
                tmp.unlink(missing_ok=True)
                del self._pending[i]
                return


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder if str(folder) else ".", os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot sync a folder; the renames are done
    finally:
        os.close(fd)
