"""Atomic, safe outputs: nothing half-written is ever left behind, nothing a user owns is touched.

Every file and folder headfit writes goes through this module.

* Writes go to a temporary sibling, then ``os.replace`` moves it into place (atomic on POSIX).
* **The output rule** (:func:`check_output_dir`, :func:`check_output_file`): headfit never
  deletes or overwrites what it did not write. A missing output is created (the command line
  asks for its parent folder to exist, so a typo makes no stray folders; library calls make
  missing parents). An existing output folder is replaced only when it is headfit's own earlier
  output of the same kind, recognised by the marker file :data:`MARKER` it holds, and when it
  holds no file headfit did not write; an existing file only when it carries :data:`MARK`
  (a comment, text chunk or metadata field every standalone file headfit writes has). An
  output that equals, contains or lies inside one of the command's inputs, the current folder
  or one of its parents is refused. Refusals are one :class:`~headfit.errors.HeadfitError` line.
* Operating-system failures while writing (full disk, read-only or unwritable folder) become one
  :class:`~headfit.errors.HeadfitError` line naming the output; the temporaries are removed.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import tempfile
import zlib
from pathlib import Path

from headfit import __version__
from headfit.errors import HeadfitError

#: The byte string every standalone file headfit writes carries near its start (an OBJ/MTL/PLY
#: comment, a PNG text chunk, a GIF comment, an MP4 metadata comment, a glb's asset.extras).
MARK = "written by headfit"
#: The file inside every output folder headfit writes: JSON with the kind and the files written.
MARKER = ".headfit-output"
#: How much of a file's head :func:`is_headfit_file` reads to find :data:`MARK`.
_MARK_WINDOW = 1 << 16
#: Operating-system errors that are the user's situation, not a bug: reported as one line.
_USER_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOENT,
                errno.ENOTDIR, errno.EISDIR, errno.ENAMETOOLONG, errno.EEXIST, errno.EXDEV}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates 0600 files; results are meant to be shared like any other file
_FILE_MODE = 0o666 & ~_umask()
_DIR_MODE = 0o777 & ~_umask()


# ---------------------------------------------------------------------------------------------
# Marks: how headfit recognises its own earlier output
# ---------------------------------------------------------------------------------------------
def mark_png(data: bytes) -> bytes:
    """PNG bytes with a ``tEXt`` chunk ``Software: written by headfit`` after the header chunk.

    Examples
    --------
    >>> import numpy as np, cv2
    >>> png = mark_png(cv2.imencode(".png", np.zeros((2, 2, 3), np.uint8))[1].tobytes())
    >>> MARK.encode() in png and cv2.imdecode(np.frombuffer(png, np.uint8), 1).shape
    (2, 2, 3)
    """
    sig, ihdr_end = 8, 8 + 4 + 4 + 13 + 4  # signature, IHDR (length, type, 13 bytes, CRC)
    if data[:sig] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise ValueError("not a PNG")
    body = b"tEXt" + b"Software\0" + MARK.encode()
    chunk = (len(body) - 4).to_bytes(4, "big") + body + zlib.crc32(body).to_bytes(4, "big")
    return data[:ihdr_end] + chunk + data[ihdr_end:]


def mark_jpeg(data: bytes) -> bytes:
    """JPEG bytes with a comment segment (``COM``) saying :data:`MARK`, right after the start
    of image, so :func:`is_headfit_file` finds it.

    Examples
    --------
    >>> import numpy as np, cv2
    >>> jpg = mark_jpeg(cv2.imencode(".jpg", np.zeros((2, 2, 3), np.uint8))[1].tobytes())
    >>> MARK.encode() in jpg[:64] and cv2.imdecode(np.frombuffer(jpg, np.uint8), 1).shape
    (2, 2, 3)
    """
    if data[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG")
    text = MARK.encode()
    return data[:2] + b"\xff\xfe" + (len(text) + 2).to_bytes(2, "big") + text + data[2:]


def is_headfit_file(path) -> bool:
    """True when the file at ``path`` carries :data:`MARK` in its first 64 KiB (headfit wrote it)."""
    try:
        with open(path, "rb") as f:
            return MARK.encode() in f.read(_MARK_WINDOW)
    except OSError:
        return False


def read_marker(folder) -> dict | None:
    """The :data:`MARKER` record of an output folder headfit wrote, or None."""
    try:
        rec = json.loads((Path(folder) / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("written_by") == MARK else None


def _is_temporary(name: str) -> bool:
    # the temporaries this module makes, left by a killed run: headfit's too
    return name.startswith(".") and (".tmp" in name or ".old." in name)


def _files_under(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                  if not p.is_dir() and p.name != MARKER)


def foreign_files(folder) -> list[str]:
    """Files in ``folder`` that headfit did not write (relative paths), by the folders' markers.

    A file counts as headfit's when the marker of its folder (or of a folder above it) lists it,
    when it carries :data:`MARK` itself, or when it is a temporary this module makes.
    """
    folder = Path(folder)
    rec = read_marker(folder)
    listed = set(rec.get("files", [])) if rec else set()
    foreign = []
    for p in sorted(folder.iterdir()):
        rel = p.name
        if rel == MARKER or _is_temporary(rel):
            continue
        if p.is_dir() and not p.is_symlink():
            inner = [f"{rel}/{f}" for f in foreign_files(p)]
            # a sub-folder with its own marker answers for itself; else the parent's list does
            foreign += inner if read_marker(p) else [f for f in inner if f not in listed]
        elif rel not in listed and not is_headfit_file(p):
            foreign.append(rel + ("/" if p.is_dir() else ""))
    return foreign


def write_marker(folder, kind: str, files=None) -> None:
    """Write the :data:`MARKER` of an output folder (``files``: default every file in it)."""
    folder = Path(folder)
    rec = {"written_by": MARK, "version": __version__, "kind": kind,
           "files": _files_under(folder) if files is None else sorted(files)}
    write_json(folder / MARKER, rec)


# ---------------------------------------------------------------------------------------------
# The output rule
# ---------------------------------------------------------------------------------------------
def _resolved(path) -> Path:
    return Path(os.path.abspath(os.path.expanduser(os.fspath(path))))


def _within(a: Path, b: Path) -> bool:
    """``a`` equals ``b`` or lies inside it (both absolute, symlinks resolved)."""
    a, b = a.resolve(), b.resolve()
    return a == b or b in a.parents


def _check_common(path, inputs, what: str, parents: bool = False) -> Path:
    raw = os.fspath(path)
    if raw in ("", ".", "..") or Path(raw).name in ("", ".", ".."):
        raise HeadfitError(f"cannot write the {what} here: name a new {what} (e.g. -o result)", path=raw)
    out = _resolved(path)
    cwd = Path.cwd().resolve()
    if _within(cwd, out):
        raise HeadfitError(f"is the current folder or holds it: name a new {what}", path=raw)
    for inp in inputs or ():
        if inp is None:
            continue
        src = _resolved(inp)
        if _within(out, src):
            rel = "is" if out.resolve() == src.resolve() else "lies inside"
            raise HeadfitError(f"{rel} the input {src}: write the {what} somewhere else", path=raw)
        if _within(src, out):
            raise HeadfitError(f"holds the input {src}: write the {what} somewhere else", path=raw)
    parent = out.parent
    if not parents and not parent.is_dir():
        raise HeadfitError(f"folder {parent} does not exist: create it first or choose another {what}",
                           path=raw)
    existing = next(p for p in out.parents if p.exists())
    if not existing.is_dir():
        raise HeadfitError(f"{existing} is a file, not a folder: choose another {what}", path=raw)
    if out.is_symlink():
        raise HeadfitError(f"is a symbolic link: name the {what} itself", path=raw)
    return out


def check_output_dir(path, inputs=(), kind: str = "output", deep: bool = True, parents: bool = False) -> Path:
    """Refuse an output folder headfit may not (re)place; returns its absolute path.

    Parameters
    ----------
    path : path-like
        The output folder.
    inputs : iterable of path-like
        What the command reads: the output may not equal, contain or lie inside one of them.
    kind : str
        What the folder holds ("adapt", "scan", "demo", ...): an earlier headfit output of
        another kind is not replaced.
    deep : bool
        Also refuse a marked folder holding files headfit did not write (default). False for a
        folder that is added to, never replaced whole (a batch's output root).
    parents : bool
        Allow missing parent folders (:func:`output_dir` makes them); the command line does not.

    Raises
    ------
    HeadfitError
        One line naming ``path`` and what to do.
    """
    out = _check_common(path, inputs, "output folder", parents)
    raw = os.fspath(path)
    if not out.exists():
        return out
    if not out.is_dir():
        raise HeadfitError("exists and is a file: headfit writes a folder here; choose a new name", path=raw)
    entries = list(out.iterdir())
    if not entries:
        return out
    rec = read_marker(out)
    if rec is None:
        names = ", ".join(sorted(p.name + ("/" if p.is_dir() else "") for p in entries)[:4])
        raise HeadfitError(f"exists and holds files headfit did not write ({names}"
                           f"{', …' if len(entries) > 4 else ''}): choose a new or empty folder", path=raw)
    if rec.get("kind") != kind:
        raise HeadfitError(f"holds an earlier headfit {rec.get('kind')!r} output, not a {kind!r} one: "
                           "choose another folder", path=raw)
    extra = foreign_files(out) if deep else []
    if extra:
        raise HeadfitError(f"holds files headfit did not write ({', '.join(extra[:4])}"
                           f"{', …' if len(extra) > 4 else ''}): move them away or choose another folder",
                           path=raw)
    return out


def check_output_file(path, inputs=()) -> Path:
    """Refuse an output file headfit may not write or replace; returns its absolute path.

    An existing file is replaced only when headfit wrote it: it carries :data:`MARK`, or the
    marker of the output folder it is in lists it.
    """
    out = _check_common(path, inputs, "output file")
    raw = os.fspath(path)
    if out.is_dir():
        raise HeadfitError("is a folder: give a file name", path=raw)
    rec = read_marker(out.parent)
    listed = bool(rec) and out.name in rec.get("files", [])  # in an output folder headfit wrote
    if out.exists() and not listed and not is_headfit_file(out):
        raise HeadfitError("exists and was not written by headfit: choose another name or move it away",
                           path=raw)
    return out


@contextlib.contextmanager
def os_errors_as_user_errors(path):
    """Turn a full disk, a read-only or unwritable folder while writing ``path`` into one line."""
    try:
        yield
    except OSError as e:
        if isinstance(e, HeadfitError) or e.errno not in _USER_ERRNOS:
            raise
        where = e.filename or path
        raise HeadfitError(f"cannot write: {e.strerror or e} ({where})", path=path) from None


# ---------------------------------------------------------------------------------------------
# Atomic writes
# ---------------------------------------------------------------------------------------------
def write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary sibling + rename)."""
    path = Path(path)
    with os_errors_as_user_errors(path):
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
def output_file(path, inputs=None):
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``.

    For writers that insist on a file name (cv2.imwrite, trimesh.export, OpenImageIO).
    The temporary name keeps the real suffix so format detection by extension works.
    With ``inputs`` given (a command's own output file), the output rule is checked first
    (:func:`check_output_file`); without, ``path`` is a file inside an output being written.
    """
    path = Path(path)
    if inputs is not None:
        check_output_file(path, inputs)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        with os_errors_as_user_errors(path):
            yield tmp
            os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def output_dir(path, inputs=(), kind: str = "output"):
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` whole.

    The output rule (:func:`check_output_dir`) is checked before anything is written; missing
    parent folders are made; the folder gets its :data:`MARKER` (``kind`` and the files
    written) before it is swapped in. A crash or error leaves ``path`` as it was (absent or the
    previous complete result).
    """
    path = Path(path)
    out = check_output_dir(path, inputs, kind, parents=True)
    with os_errors_as_user_errors(path):
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    os.chmod(tmp, _DIR_MODE)
    try:
        with os_errors_as_user_errors(path):
            yield tmp
            write_marker(tmp, kind)
            # checked again at the swap: another process may have written there meanwhile
            check_output_dir(path, inputs, kind, parents=True)
            if out.exists():
                old = out.with_name(f".{out.name}.old.{os.getpid()}")
                os.replace(out, old)
                os.replace(tmp, out)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
