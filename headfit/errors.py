"""The project's own error type: one line for the user, naming the file and the problem."""

from __future__ import annotations

import json
import os
from pathlib import Path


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
    options : tuple of str
        The parameters the message speaks of (``"auto_landmarks"``, ``"timeout"``): the library
        names no command-line flag; the ``headfit`` command adds its own spelling of them.
    """

    def __init__(self, message: str, path: str | os.PathLike | None = None, exit_code: int = 2,
                 options: tuple = ()):
        self.message = message
        self.path = None if path is None else os.fspath(path)
        self.exit_code = exit_code
        self.options = tuple(options)
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class _Duplicate(Exception):
    pass


def read_json(path, what: str = "file"):
    """Read a JSON file for the user, turning every failure into one :class:`HeadfitError` line.

    Parameters
    ----------
    path : path-like
    what : str
        What the file is, for the message ("landmark file", "keyframe file", ...).

    Examples
    --------
    >>> read_json("/nonexistent.json", "landmark file")
    Traceback (most recent call last):
    ...
    headfit.errors.HeadfitError: /nonexistent.json: landmark file not found
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise HeadfitError(f"{what} not found", path=path) from None
    except IsADirectoryError:
        raise HeadfitError(f"{what} expected, found a folder", path=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise HeadfitError(f"cannot read {what} ({e.__class__.__name__})", path=path) from None
    def no_duplicates(pairs):
        # json keeps the last of duplicated keys silently; for a hand-edited file that hides a
        # mistake (two "hairline" clicks), so it is an error here
        seen = {}
        for k, v in pairs:
            if k in seen:
                raise _Duplicate(k)
            seen[k] = v
        return seen

    try:
        return json.loads(text, object_pairs_hook=no_duplicates)
    except _Duplicate as e:
        raise HeadfitError(f"key {e.args[0]!r} given more than once", path=path) from None
    except json.JSONDecodeError as e:
        raise HeadfitError(f"invalid JSON at line {e.lineno} column {e.colno}: {e.msg}", path=path) from None
    except RecursionError:
        raise HeadfitError("invalid JSON: nested too deeply", path=path) from None
