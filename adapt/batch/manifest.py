"""The output root's bookkeeping: the manifest of finished jobs, the lock, the claim, clean-up.

* :class:`Manifest` — ``OUT_ROOT/manifest.json`` (atomic snapshots) plus a journal line fsynced
  after every job, so a ``kill -9`` loses nothing finished; a rerun skips jobs whose key is
  unchanged.
* :func:`claim_out_root` — the output rule for a whole output root (it is added to, never
  replaced); :func:`lock_out_root` — one batch per output root at a time.
* :func:`clean_leftovers` — what a killed run (or a worker stopped mid-write) left half-written.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import time
from pathlib import Path

from adapt.batch.qc import OK
from headfit import __version__
from headfit.atomic import check_output_dir, os_errors_as_user_errors, write_json, write_marker
from headfit.errors import HeadfitError

MANIFEST_NAME = "manifest.json"
MANIFEST_VERSION = 1
#: The lock file older versions left in an output root (now the folder itself is locked).
LOCK_NAME = ".headfit-batch.lock"
#: The kind of output folder an output root is (see :func:`headfit.atomic.check_output_dir`).
KIND = "batch"


class Manifest:
    """``OUT_ROOT/manifest.json``: what finished, keyed by scan name, kill-safe.

    Entry: ``{"key", "status", "error", "seconds", "finished", "row"}``.

    Each finished job is appended as one JSON line to ``manifest.journal.jsonl`` and fsynced
    (O(1) per job however large the batch); ``manifest.json`` is a snapshot written atomically
    (temporary file + rename) when a run starts, every :attr:`snapshot_every` seconds and when it
    ends, after which the journal is emptied. Loading reads the snapshot and replays the journal;
    a line torn by a kill is ignored (that one job is redone).
    """

    snapshot_every = 30.0

    def __init__(self, path, entries=None):
        self.path = Path(path)
        self.entries: dict = dict(entries or {})
        self._last_snapshot = time.monotonic()

    @property
    def journal(self) -> Path:
        return self.path.with_name("manifest.journal.jsonl")

    @classmethod
    def load(cls, path) -> "Manifest":
        path = Path(path)
        m = cls(path)
        if path.exists():
            try:
                data = json.loads(path.read_text())
                if data.get("version") != MANIFEST_VERSION or not isinstance(data.get("jobs"), dict):
                    raise ValueError("unknown manifest version")
                m.entries = dict(data["jobs"])
            except (ValueError, OSError, AttributeError):
                # A manifest we cannot read only costs recomputation: start afresh, keep a copy.
                with contextlib.suppress(OSError):
                    shutil.copy2(path, path.with_name(path.name + ".unreadable"))
        with contextlib.suppress(OSError):
            with open(m.journal, encoding="utf-8") as f:
                for line in f:
                    try:
                        rec = json.loads(line)
                        m.entries[rec["name"]] = rec["entry"]
                    except (ValueError, KeyError, TypeError):
                        break  # torn last line of a killed run
        return m

    def is_done(self, name: str, key: str, out_dir: Path) -> bool:
        e = self.entries.get(name)
        return bool(e) and e.get("status") == OK and e.get("key") == key and Path(out_dir).is_dir()

    def record(self, name: str, key: str, row: dict) -> None:
        entry = {
            "key": key,
            "status": row["status"],
            "error": row.get("error", ""),
            "seconds": row.get("seconds"),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "row": row,
        }
        self.entries[name] = entry
        line = json.dumps({"name": name, "entry": entry}, default=str) + "\n"
        with open(self.journal, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
        if time.monotonic() - self._last_snapshot > self.snapshot_every:
            self.save()

    def save(self) -> None:
        """Atomic snapshot of every entry, then the journal is emptied."""
        write_json(self.path, {"version": MANIFEST_VERSION, "headfit": __version__, "jobs": self.entries})
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.journal)
        self._last_snapshot = time.monotonic()


_TMP_DIR = re.compile(r"^\.(?P<name>.+)\.[^.]+\.tmp$")  # headfit.atomic.output_dir temp folders
_OLD_DIR = re.compile(r"^\.(?P<name>.+)\.old\.\d+$")  # output_dir's previous result, mid-swap
_TMP_FILE = re.compile(r"^\..+\.tmp(\.[A-Za-z0-9]+)?$")  # write_bytes/output_file temporaries


def clean_leftovers(out_root) -> list[str]:
    """Remove what a killed run left half-written in ``out_root``; returns the names removed.

    A previous result caught mid-swap (``.NAME.old.PID`` with ``NAME`` missing) is put back.
    Only names of the patterns :mod:`headfit.atomic` creates are touched.
    """
    out_root = Path(out_root)
    removed = []
    for p in sorted(out_root.iterdir()):
        n = p.name
        if not n.startswith("."):
            continue
        if n == LOCK_NAME and p.is_file():  # an older version's lock file: headfit's own
            with contextlib.suppress(OSError):
                p.unlink()
            continue
        m_old = _OLD_DIR.match(n)
        if p.is_dir() and m_old:
            target = out_root / m_old["name"]
            if not target.exists():
                os.replace(p, target)
                removed.append(f"{n} -> {target.name}")
                continue
            shutil.rmtree(p, ignore_errors=True)
            removed.append(n)
        elif p.is_dir() and _TMP_DIR.match(n):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(n)
        elif p.is_file() and _TMP_FILE.match(n):
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(n)
    return removed


@contextlib.contextmanager
def lock_out_root(out_root: Path):
    """Hold ``out_root`` for this batch; HeadfitError when another batch holds it.

    One batch per output root: a second one would clean the first one's temporaries. The
    folder itself is locked (flock on its descriptor), so no lock file outlives any exit.
    """
    fd = os.open(out_root, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise HeadfitError("another headfit batch is running in this folder", path=out_root) from None
        yield
    finally:
        os.close(fd)


def claim_out_root(out_root: Path, scans: list[Path]) -> None:
    """Make ``out_root`` an output root: missing (created), empty, or an earlier batch's root.

    It is added to, never replaced whole, so what else it holds is not listed; each scan's
    folder in it is checked by the output rule when that scan is written.
    """
    check_output_dir(out_root, inputs=scans, kind=KIND, deep=False, parents=True)
    with os_errors_as_user_errors(out_root):
        out_root.mkdir(parents=True, exist_ok=True)
        probe = out_root / f".write-test.{os.getpid()}.tmp"
        probe.write_bytes(b"")
        probe.unlink()
    write_marker(out_root, KIND, files=[])

