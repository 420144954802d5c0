"""Errors that reach the user as a message and exit status 2 (never a traceback unless ``--debug``)."""

from __future__ import annotations


class UserError(Exception):
    """Bad input or a refused request: the message names the file, the line/column where it applies and
    what was expected.  The CLI prints it and exits with status 2."""

    exit_code = 2


class InputFormatError(UserError):
    """An input file is not what its format requires."""

    def __init__(self, path: object, message: str, line: int | None = None, column: str | int | None = None):
        where = f"{path}"
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column {column}"
        super().__init__(f"{where}: {message}")
        self.path, self.line, self.column = path, line, column
