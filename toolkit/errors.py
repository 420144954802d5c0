"""The errors gyrofree raises for bad input or a refused request: one hierarchy, one home.

Every error here is the user's to fix, and its message says where: an input error names the file (and line
or column), a parameter error names the *parameter* of the library call (``start_ns``, ``estimators``), not
a command-line flag.  The command line maps parameters to its flags (:mod:`toolkit.cli.common`), prints the
message and exits with status 2.  Anything else that escapes the library is a bug and surfaces as one.

::

    GyrofreeError
    ├── InputError            an input file, folder or glob: missing, unreadable, not what was expected
    │   └── InputFormatError  ... at a line/column of a file in a known format
    ├── ParameterError        a parameter value the call cannot use
    └── OutputError           an output that cannot be written as asked (is an input, ...)
        └── OutputExistsError ... because it exists and ``force`` was not given
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any


class GyrofreeError(Exception):
    """Bad input or a refused request: the message names the file, the line/column where it applies and
    what was expected, or the parameter and what it accepts.  The CLI prints it and exits with status 2."""

    exit_code = 2

    def render(self, flag: Callable[[str], str]) -> str:
        """The message for a front end that calls parameter ``p`` ``flag(p)`` (the CLI: its flags)."""
        return str(self)


UserError = GyrofreeError
"""The name the code used before the hierarchy existed; raise a subclass where one fits."""


class InputError(GyrofreeError):
    """An input (file, folder, glob, archive) is missing, unreadable or not what the call needs."""

    def __init__(self, path: object, message: str):
        super().__init__(f"{path}: {message}")
        self.path = path


class InputFormatError(InputError):
    """An input file is not what its format requires, at a line and/or column when known."""

    def __init__(self, path: object, message: str, line: int | None = None, column: str | int | None = None):
        where = f"{path}"
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column {column}"
        GyrofreeError.__init__(self, f"{where}: {message}")
        self.path, self.line, self.column = path, line, column


_NO_VALUE: Any = object()


class ParameterError(GyrofreeError):
    """A parameter of a library call has a value the call cannot use.

    ``parameter`` is the Python name (``start_ns``, ``estimators``); ``value`` the value given (shown in the
    message when passed); ``reason`` what was expected.  The CLI shows the flag instead of the parameter,
    and the text the user typed instead of the value when it has it.
    """

    def __init__(self, parameter: str, reason: str, value: Any = _NO_VALUE):
        self.parameter = parameter
        self.value = value
        self.reason = reason
        super().__init__(self.describe(parameter))

    def describe(self, name: str, shown: Any = _NO_VALUE) -> str:
        """The message with the parameter called ``name`` (a flag, say) and the value shown as ``shown``."""
        if shown is _NO_VALUE:
            shown = self.value
        if shown is _NO_VALUE:
            return f"{name}: {self.reason}"
        return f"{name} {shown!r}: {self.reason}"

    def render(self, flag: Callable[[str], str]) -> str:
        return self.describe(flag(self.parameter))


class OutputError(GyrofreeError):
    """An output cannot be written as asked (it exists, it is one of the inputs, ...); nothing was written."""

    def __init__(self, path: str | Path, message: str):
        super().__init__(f"{path}: {message}")
        self.path = path


class OutputExistsError(OutputError):
    """The output exists (or is one of the inputs) and the call was not told to replace it (parameter
    ``force``)."""

    def __init__(self, path: str | Path, parameter: str = "force", what: str = "exists"):
        self.parameter, self.what = parameter, what
        GyrofreeError.__init__(self, self._text(path, f"{parameter}=True"))
        self.path = path

    def _text(self, path: str | Path, how: str) -> str:
        return f"{path}: {self.what}; pass {how} to replace it (nothing was written)"

    def render(self, flag: Callable[[str], str]) -> str:
        return self._text(self.path, flag(self.parameter))
