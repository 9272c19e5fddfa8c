"""Resume after a really killed run: SIGKILL the batch process mid-run, twice, then finish.

Checks after each kill: the manifest is valid JSON, every scan it calls finished has a complete
result, no visible result folder is half-written, the workers went away; the rerun cleans the
leftover temporaries, redoes only what was not finished and ends with everything done.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from adapt.batch.runner import Manifest
from batch_jobs import make_fake_scan

TESTS = Path(__file__).resolve().parent
N = 12

CLI = (
    "import sys; sys.path.insert(0, {tests!r});"
    "import adapt.batch.runner as b; b.DEFAULT_JOB = 'batch_jobs:fake_job'; b.DEFAULT_WARM = False;"
    "from adapt.cli import main; sys.exit(main(sys.argv[1:]))"
)


def start(root, out, env):
    return subprocess.Popen(
        [sys.executable, "-c", CLI.format(tests=str(TESTS)), "batch", str(root), "-o", str(out), "-j", "2", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )


def manifest_ok(out) -> set[str]:
    p = out / "manifest.json"
    if p.exists():
        json.loads(p.read_text())  # the snapshot must always parse: it is written atomically
    return {k for k, v in Manifest.load(p).entries.items() if v["status"] == "ok"}


def worker_pids(log: Path) -> set[int]:
    return {int(line.split()[1]) for line in log.read_text().splitlines()} if log.exists() else set()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead for our purpose
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def kill_when(proc, out, n_done, timeout=30.0):
    t0 = time.monotonic()
    while len(manifest_ok(out)) < n_done:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL


def check_consistent(out):
    done = manifest_ok(out)
    for name in done:
        rep = json.loads((out / name / "report.json").read_text())
        assert rep["scan"].endswith(name)
        assert (out / name / "head.obj").read_text() == "v 0 0 0\n"
    # no visible folder is a half-written result
    for p in out.iterdir():
        if p.is_dir() and not p.name.startswith("."):
            assert (p / "report.json").is_file() and (p / "head.obj").is_file(), p
    return done


def test_sigkill_mid_run_loses_nothing_and_resumes(tmp_path):
    root, out = tmp_path / "scans", tmp_path / "out"
    for i in range(N):
        make_fake_scan(root, f"scan{i:02d}", {"sleep": 0.05, "sleep_inside": 1.0})
    log = tmp_path / "runlog.txt"
    env = {**os.environ, "HEADFIT_TEST_RUNLOG": str(log)}

    finished_before = set()
    leftovers_seen = 0
    for n_done in (2, 6):
        proc = start(root, out, env)
        kill_when(proc, out, n_done)
        # pool workers notice their parent died and exit by themselves
        t0 = time.monotonic()
        while any(alive(p) for p in worker_pids(log)) and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert not any(alive(p) for p in worker_pids(log))
        done = check_consistent(out)
        assert finished_before <= done  # nothing finished was lost
        assert len(done) >= n_done
        finished_before = done
        leftovers_seen += sum(1 for p in out.iterdir() if p.name.endswith(".tmp"))

    log.unlink()
    proc = start(root, out, env)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    events = [json.loads(x) for x in stdout.splitlines()]
    assert events[0]["reused"] == len(finished_before)
    ran = {line.split()[0] for line in log.read_text().splitlines()}
    assert ran == {f"scan{i:02d}" for i in range(N)} - finished_before  # only the unfinished
    assert manifest_ok(out) == {f"scan{i:02d}" for i in range(N)}
    check_consistent(out)
    # leftovers of the killed runs (temporary folders/files) are gone
    # nothing hidden but the output root's marker: no temporaries, no lock file
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [".headfit-output"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["ok"] == N
    # the kills did catch workers mid-write (each job spends ~95 % of its time inside output_dir)
    assert leftovers_seen >= 1
