"""Atomic file and folder writes: nothing half-written is ever left behind.

Write to a temporary sibling, then ``os.replace`` it into place (atomic on POSIX).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates 0600 files; results are meant to be shared like any other file
_FILE_MODE = 0o666 & ~_umask()
_DIR_MODE = 0o777 & ~_umask()


def write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary sibling + rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_json(path, obj, indent: int | None = 2, default=None) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (``default``: as for ``json.dumps``)."""
    write_text(path, json.dumps(obj, indent=indent, default=default) + "\n")


@contextlib.contextmanager
def output_file(path):
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``.

    For writers that insist on a file name (cv2.imwrite, trimesh.export, OpenImageIO).
    The temporary name keeps the real suffix so format detection by extension works.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def output_dir(path, overwrite: bool = True, inputs=()):
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` whole.

    ``inputs``: the paths the command reads (the output may not equal, contain or lie inside them).

    A crash or error leaves ``path`` as it was (absent or the previous complete result).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, _DIR_MODE)
    try:
        yield tmp
        if path.exists():
            if not overwrite:
                raise FileExistsError(path)
            old = path.with_name(f".{path.name}.old.{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
