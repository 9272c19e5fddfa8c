"""The project's own error type: one line for the user, naming the file and the problem."""

from __future__ import annotations

import os


class HeadfitError(Exception):
    """An error caused by the user's input, reported as one line without a traceback.

    Parameters
    ----------
    message : str
        What is wrong, in plain words ("truncated: expected 40000 values, found 39000").
    path : str or os.PathLike, optional
        The file or folder the problem is in; it is named first in the message.
    exit_code : int
        Exit status of the CLI (2 = bad input / usage, as documented in the README).
    """

    def __init__(self, message: str, path: str | os.PathLike | None = None, exit_code: int = 2):
        self.message = message
        self.path = None if path is None else os.fspath(path)
        self.exit_code = exit_code
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message
