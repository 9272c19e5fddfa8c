"""Batch engine: discovery, keys, isolation of failures and crashes, manifest, summary, CLI.

Uses the fast fake job of tests/batch_jobs.py (spawned workers import it by name).
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import shutil
import time
from pathlib import Path

import pytest
from rich.console import Console

import adapt.batch.runner as batch
from adapt.batch.jobs import hash_inputs, job_key, prototype_identity
from adapt.batch.manifest import LOCK_NAME, Manifest, clean_leftovers
from adapt.batch.qc import SUMMARY_COLUMNS, QCThresholds, landmarks_look_swapped, qc_flags, report_metrics
from adapt.batch.runner import run_batch
from adapt.cli import main
from adapt.cli.batch import RichProgress
from adapt.scan.discovery import find_scans
from headfit.errors import HeadfitError
from batch_jobs import LANDMARKS, make_fake_scan

FAKE = "batch_jobs:fake_job"


def runs(log: Path) -> list[str]:
    return [line.split()[0] for line in log.read_text().splitlines()] if log.exists() else []


@pytest.fixture()
def runlog(tmp_path, monkeypatch):
    log = tmp_path / "runlog.txt"
    monkeypatch.setenv("HEADFIT_TEST_RUNLOG", str(log))
    return log


@pytest.fixture()
def mixed(tmp_path):
    """Scans: two good, a bad input, an unexpected exception, a segfault, one without landmarks."""
    root = tmp_path / "scans"
    make_fake_scan(root, "s01_good", {"sleep": 0.05})
    make_fake_scan(root, "s02_bad_input", {"raise": "headfit"})
    make_fake_scan(root, "s03_bug", {"raise": "value"})
    make_fake_scan(root, "s04_segfault", {"crash": "segv"})
    make_fake_scan(root, "s05_good", {"report": {"coverage": {"fraction": 0.1}}})
    make_fake_scan(root, "s06_no_landmarks", {}, landmarks=False)
    (root / "not_a_scan").mkdir()
    (root / "not_a_scan" / "photo.png").write_bytes(b"x")
    (root / ".hidden").mkdir()
    (root / ".hidden" / "range.abs").write_text("x")
    return root


def test_find_scans_only_folders_with_a_range_file(mixed, tmp_path):
    names = [p.name for p in find_scans(mixed)]
    assert names == ["s01_good", "s02_bad_input", "s03_bug", "s04_segfault", "s05_good", "s06_no_landmarks"]
    # an output root inside the scans root is not a scan, even once it holds .obj heads
    out = mixed / "out"
    make_fake_scan(out.parent, "out")
    assert "out" not in [p.name for p in find_scans(mixed, exclude=[out])]
    (mixed / "gz").mkdir()
    (mixed / "gz" / "face.ABS.GZ").write_bytes(b"")
    assert "gz" in [p.name for p in find_scans(mixed)]
    with pytest.raises(HeadfitError, match="not a folder"):
        find_scans(tmp_path / "missing")


def test_input_hash_and_key_follow_every_input(tmp_path):
    d = make_fake_scan(tmp_path, "a")
    h = hash_inputs(d)
    assert hash_inputs(d) == h
    (d / "landmarks.json").write_text(json.dumps({**LANDMARKS, "note": 1}))
    h2 = hash_inputs(d)
    assert h2 != h
    (d / "sub").mkdir()
    (d / "sub" / "extra.txt").write_text("x")
    assert hash_inputs(d) != h2
    (d / ".landmarks.json.123.tmp").write_text("temporary")  # atomic-write leftovers don't count
    proto = {"name": "default", "version": 1, "hash": "abc"}
    k = job_key(h, proto, {"auto_landmarks": False})
    assert k == job_key(h, proto, {"auto_landmarks": False})
    assert k != job_key(h, {**proto, "version": 2}, {"auto_landmarks": False})
    assert k != job_key(h, proto, {"auto_landmarks": True})
    assert k != job_key(h2, proto, {"auto_landmarks": False})


def test_prototype_identity_follows_its_files(tmp_path):
    d = tmp_path / "proto"
    d.mkdir()
    (d / "prototype.json").write_text(json.dumps({"name": "mine", "version": 3}))
    (d / "arrays.npz").write_bytes(b"1")
    a = prototype_identity(d)
    assert (a["name"], a["version"]) == ("mine", 3) and len(a["hash"]) == 64
    (d / "arrays.npz").write_bytes(b"2")
    assert prototype_identity(d)["hash"] != a["hash"]
    default = prototype_identity(None)
    assert default["name"] and default["hash"]  # the committed default asset folder
    with pytest.raises(HeadfitError, match="prototype not found"):
        prototype_identity(tmp_path / "missing")


def test_one_bad_scan_never_stops_the_batch(mixed, tmp_path, runlog):
    out = tmp_path / "out"
    res = run_batch(mixed, out, workers=2, job_fn=FAKE, warm=False)
    rows = {r["name"]: r for r in res.rows}
    assert [r["name"] for r in res.rows] == sorted(rows)
    assert rows["s01_good"]["status"] == "ok" and rows["s05_good"]["status"] == "ok"
    # the same one line `headfit adapt` would print: str(HeadfitError)
    assert rows["s02_bad_input"]["status"] == "failed"
    assert rows["s02_bad_input"]["error"] == f"{mixed / 's02_bad_input' / 'range.abs'}: truncated: expected 40000 values, found 12"
    assert rows["s03_bug"]["error"] == "ValueError: something unexpected"
    assert rows["s03_bug"]["error_type"] == "ValueError"
    assert "raise ValueError" in rows["s03_bug"]["traceback"] and "traceback" not in rows["s02_bad_input"]
    # a segfault takes down its worker only; the culprit alone is recorded as crashed
    assert rows["s04_segfault"]["status"] == "crashed"
    assert "worker process died" in rows["s04_segfault"]["error"]
    assert rows["s06_no_landmarks"]["status"] == "needs_landmarks"
    assert f"headfit click {mixed}" in rows["s06_no_landmarks"]["error"]
    assert res.needs_landmarks == ["s06_no_landmarks"]
    assert res.exit_code == 1
    assert res.counts == {"ok": 2, "failed": 2, "crashed": 1, "needs_landmarks": 1}
    # results exist for the good ones only; nothing half-written is visible
    assert sorted(p.name for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")) == ["s01_good", "s05_good"]
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    assert "s06_no_landmarks" not in runs(runlog)  # not even started
    assert rows["s05_good"]["flags"] == ["low_coverage"] and rows["s01_good"]["flags"] == []


def test_summary_files_have_one_row_per_scan_with_the_columns(mixed, tmp_path):
    out = tmp_path / "out"
    run_batch(mixed, out, workers=1, job_fn=FAKE, warm=False)
    with open(out / "summary.csv") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == SUMMARY_COLUMNS
        rows = list(reader)
    assert len(rows) == 6
    by = {r["name"]: r for r in rows}
    assert by["s01_good"]["landmark_residual_max_mm"] == "1.1"
    assert float(by["s01_good"]["landmark_residual_mean_mm"]) == pytest.approx((0.4 + 0.6 + 1.1) / 3, abs=1e-3)
    assert by["s05_good"]["coverage"] == "0.1" and by["s05_good"]["flags"] == "low_coverage"
    assert float(by["s01_good"]["seconds"]) >= 0.05
    js = json.loads((out / "summary.json").read_text())
    assert js["counts"]["ok"] == 2 and len(js["scans"]) == 6
    assert js["scans"][0]["landmark_residuals"]["upper_lip_top"] == 1.1


def test_manifest_resume_skips_finished_and_redoes_changed(mixed, tmp_path, runlog):
    out = tmp_path / "out"
    run_batch(mixed, out, workers=2, job_fn=FAKE, warm=False)
    first = runs(runlog)
    assert sorted(set(first)) == ["s01_good", "s02_bad_input", "s03_bug", "s04_segfault", "s05_good"]
    m = Manifest.load(out / "manifest.json")
    assert m.entries["s01_good"]["status"] == "ok" and len(m.entries["s01_good"]["key"]) == 64
    mtime = (out / "s01_good" / "report.json").stat().st_mtime_ns

    runlog.unlink()
    res = run_batch(mixed, out, workers=2, job_fn=FAKE, warm=False)
    # finished scans are skipped (and reported as reused); failures are retried
    assert sorted(set(runs(runlog))) == ["s02_bad_input", "s03_bug", "s04_segfault"]
    assert {r["name"]: r["reused"] for r in res.rows}["s01_good"] is True
    assert (out / "s01_good" / "report.json").stat().st_mtime_ns == mtime

    # a changed input (new landmarks) is redone, nothing else that succeeded
    runlog.unlink()
    (mixed / "s05_good" / "landmarks.json").write_text(json.dumps({**LANDMARKS, "edited": True}))
    run_batch(mixed, out, workers=2, job_fn=FAKE, warm=False)
    assert "s05_good" in runs(runlog) and "s01_good" not in runs(runlog)

    # --force redoes all
    runlog.unlink()
    run_batch(mixed, out, workers=2, job_fn=FAKE, warm=False, force=True)
    assert "s01_good" in runs(runlog) and "s05_good" in runs(runlog)

    # a result deleted by hand is redone
    runlog.unlink()

    shutil.rmtree(out / "s01_good")
    run_batch(mixed, out, workers=1, job_fn=FAKE, warm=False)
    assert "s01_good" in runs(runlog)


def test_adapt_options_reach_the_job_and_its_key(tmp_path, runlog):
    """--texture-size and --no-normal-map travel to every scan's job function, and results made
    with other options are not reused."""
    scans = tmp_path / "scans"
    make_fake_scan(scans, "a")
    out = tmp_path / "out"
    run_batch(scans, out, workers=1, job_fn=FAKE, warm=False, texture_size=512, normal_map=False)
    rep = json.loads((out / "a" / "report.json").read_text())
    assert rep["options"] == {"texture_size": 512, "normal_map": False}
    runlog.unlink()
    run_batch(scans, out, workers=1, job_fn=FAKE, warm=False, texture_size=512, normal_map=False)
    assert runs(runlog) == []  # same options: reused
    run_batch(scans, out, workers=1, job_fn=FAKE, warm=False)
    assert runs(runlog) == ["a"]  # the defaults: redone
    assert json.loads((out / "a" / "report.json").read_text())["options"] == {}


def test_manifest_journal_replays_and_ignores_a_torn_line(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    m = Manifest(out / "manifest.json")
    m.save()
    m.record("a", "k1", {"status": "ok", "name": "a"})
    m.record("b", "k2", {"status": "failed", "name": "b", "error": "x"})
    with open(m.journal, "a") as f:
        f.write('{"name": "c", "entry": {"key": "k3", "sta')  # killed mid-write
    m2 = Manifest.load(out / "manifest.json")
    assert set(m2.entries) == {"a", "b"} and m2.entries["a"]["key"] == "k1"
    m2.save()  # snapshot + empty journal
    assert not m2.journal.exists()
    assert set(json.loads((out / "manifest.json").read_text())["jobs"]) == {"a", "b"}


def test_manifest_unreadable_is_rebuilt(tmp_path, runlog):
    root = tmp_path / "scans"
    make_fake_scan(root, "a")
    out = tmp_path / "out"
    run_batch(root, out, workers=1, job_fn=FAKE, warm=False)  # an output root of headfit's
    (out / "manifest.json").write_text("{not json")
    res = run_batch(root, out, workers=1, job_fn=FAKE, warm=False)
    assert res.exit_code == 0
    assert (out / "manifest.json.unreadable").read_text() == "{not json"
    assert json.loads((out / "manifest.json").read_text())["jobs"]["a"]["status"] == "ok"


def test_workers_are_warm_one_load_per_worker(tmp_path, runlog):
    """The pool initializer warms each worker once: every job of a worker sees the same state."""
    root = tmp_path / "scans"
    for i in range(6):
        make_fake_scan(root, f"s{i}", {"sleep": 0.05})
    run_batch(root, tmp_path / "out", workers=2, job_fn=FAKE, warm=False)
    pids = [line.split()[1] for line in runlog.read_text().splitlines()]
    # 6 jobs ran in at most 2 long-lived processes (max_tasks_per_child=None), not one per scan
    assert len(pids) == 6 and 1 <= len(set(pids)) <= 2


def test_warm_workers_load_the_prototype_once_each(tmp_path, runlog):
    pytest.importorskip("prototype").load_default  # noqa: B018
    root = tmp_path / "scans"
    for i in range(6):
        make_fake_scan(root, f"s{i}", {"sleep": 0.05})
    res = run_batch(root, tmp_path / "out", workers=2, job_fn=FAKE, warm=True)
    assert res.exit_code == 0
    seen: dict[str, set] = {}
    for line in runlog.read_text().splitlines():
        _name, pid, proto_id = line.split()
        seen.setdefault(pid, set()).add(proto_id)
    # every job got a prototype object, the same one for all jobs of a worker (loaded in the initializer)
    assert all(len(ids) == 1 and "0" not in ids for ids in seen.values())
    assert sum(1 for _ in runlog.read_text().splitlines()) == 6 and len(seen) <= 2


def test_worker_crash_of_a_co_runner_is_not_blamed_on_others(tmp_path, runlog):
    root = tmp_path / "scans"
    make_fake_scan(root, "a_slow_good", {"sleep": 0.4})
    make_fake_scan(root, "b_exit", {"sleep": 0.1, "crash": "exit"})
    make_fake_scan(root, "c_good", {})
    res = run_batch(root, tmp_path / "out", workers=2, job_fn=FAKE, warm=False)
    st = {r["name"]: r["status"] for r in res.rows}
    assert st == {"a_slow_good": "ok", "b_exit": "crashed", "c_good": "ok"}


def test_a_hanging_scan_is_stopped_at_the_timeout_and_the_rest_finish(tmp_path, runlog):
    root = tmp_path / "scans"
    make_fake_scan(root, "a_good", {"sleep": 0.2})
    make_fake_scan(root, "b_hangs", {"sleep": 600})
    make_fake_scan(root, "c_good", {"sleep": 0.2})
    make_fake_scan(root, "d_good", {})
    t = time.perf_counter()
    res = run_batch(root, tmp_path / "out", workers=2, job_fn=FAKE, warm=False, timeout=4)
    assert time.perf_counter() - t < 60
    rows = {r["name"]: r for r in res.rows}
    assert {n: r["status"] for n, r in rows.items()} == {"a_good": "ok", "b_hangs": "failed", "c_good": "ok",
                                                         "d_good": "ok"}
    assert rows["b_hangs"]["error_type"] == "Timeout" and "timeout of 4 s" in rows["b_hangs"]["error"]
    assert not (tmp_path / "out" / "b_hangs").exists()  # nothing half-written
    assert res.exit_code == 1
    # a negative limit is a usage error, not a batch of timeouts
    with pytest.raises(HeadfitError, match="timeout must be 0"):
        run_batch(root, tmp_path / "out", workers=1, job_fn=FAKE, warm=False, timeout=-5)
    # a rerun retries the timed-out scan (only "ok" counts as finished)
    res2 = run_batch(root, tmp_path / "out", workers=1, job_fn=FAKE, warm=False, timeout=1)
    assert {r["name"]: r.get("reused", False) for r in res2.rows}["b_hangs"] is False


def test_clean_leftovers_removes_temporaries_and_restores_mid_swap(tmp_path):
    out = tmp_path / "out"
    (out / ".s1.abc123.tmp").mkdir(parents=True)
    (out / ".s1.abc123.tmp" / "head.obj").write_text("half")
    (out / ".manifest.json.x1y2.tmp").write_text("half")
    (out / ".s2.old.4242").mkdir()
    (out / ".s2.old.4242" / "report.json").write_text("{}")
    (out / "s3").mkdir()
    (out / ".s3.old.17").mkdir()
    (out / ".keep_me").mkdir()  # not a pattern headfit.atomic creates
    removed = clean_leftovers(out)
    assert sorted(p.name for p in out.iterdir()) == [".keep_me", "s2", "s3"]
    assert (out / "s2" / "report.json").exists() and len(removed) == 4


def test_qc_flags_from_report_fields():
    good = {"residuals": {"landmarks": {"a": 0.5}}, "coverage": {"fraction": 0.9}, "relaxed": {"count": 3, "fraction": 0.001}}
    assert qc_flags(report_metrics(good)) == []
    bad = {
        "residuals": {"landmarks": {"a": 0.5, "b": 7.0}},
        "coverage": {"fraction": 0.1},
        "relaxed": {"count": 400, "fraction": 0.3},
        "asymmetry": {"mm": 9.0},
        "landmarks": {"auto": True, "confidence": 0.2},
        "warnings": ["landmarks probably swapped left/right"],
    }
    assert qc_flags(report_metrics(bad)) == [
        "large_landmark_residual", "low_coverage", "many_relaxed", "asymmetric",
        "landmarks_swapped", "auto_landmarks", "auto_low_confidence",
    ]
    assert report_metrics(None)["landmark_residual_max_mm"] is None
    # the field names adapt.pipeline.adapt_scan writes
    pipe = {
        "counts": {"vertices": 5000, "interior": 200, "fitted": 1200, "relaxed": 1200},
        "landmark_residuals_mm": {"right_eye_outer": 2.0, "hairline": 9.0},
        "landmark_residual_mean_mm": 5.5,
        "fit_residual_mm": {"mean": 0.02, "p95": 0.08},
        "inputs": {"auto_landmarks": True},
        "warnings": ["low-confidence suggested landmarks: hairline"],
    }
    m = report_metrics(pipe)
    assert m["coverage"] == pytest.approx(1200 / 4800) and m["relaxed_fraction"] == pytest.approx(0.24)
    assert (m["landmark_residual_mean_mm"], m["landmark_residual_max_mm"]) == (5.5, 9.0)
    assert (m["fit_residual_mean_mm"], m["fit_residual_p95_mm"]) == (0.02, 0.08)
    assert qc_flags(m) == ["large_landmark_residual", "many_relaxed", "auto_landmarks", "auto_low_confidence"]
    assert report_metrics({"residuals": {"landmarks": {"a": float("nan")}}})["landmark_residuals"] == {}


def test_reused_rows_get_flags_of_the_current_thresholds(tmp_path, runlog):
    root = tmp_path / "scans"
    make_fake_scan(root, "a", {"report": {"coverage": {"fraction": 0.5}}})
    out = tmp_path / "out"
    assert run_batch(root, out, workers=1, job_fn=FAKE, warm=False).rows[0]["flags"] == []
    res = run_batch(root, out, workers=1, job_fn=FAKE, warm=False, thresholds=QCThresholds(coverage=0.6))
    assert res.rows[0]["reused"] and res.rows[0]["flags"] == ["low_coverage"]


def test_swapped_clicks_are_flagged(tmp_path, runlog):
    pts = dict(LANDMARKS["points"])
    assert not landmarks_look_swapped(pts)
    swapped = {**pts, "right_eye_outer": pts["left_eye_outer"], "left_eye_outer": pts["right_eye_outer"]}
    assert landmarks_look_swapped(swapped)
    assert landmarks_look_swapped({**pts, "upper_lip_top": pts["hairline"], "hairline": pts["upper_lip_top"]})
    root = tmp_path / "scans"
    make_fake_scan(root, "sw", landmarks={"image": "reflectance.png", "points": swapped})
    res = run_batch(root, tmp_path / "out", workers=1, job_fn=FAKE, warm=False)
    assert "landmarks_swapped" in res.rows[0]["flags"]


def test_auto_landmarks_runs_scans_without_clicks_and_flags_them(tmp_path, runlog):
    root = tmp_path / "scans"
    make_fake_scan(root, "clicked")
    make_fake_scan(root, "unclicked", {"report": {"landmarks": {"auto": True, "confidence": 0.3}}}, landmarks=False)
    res = run_batch(root, tmp_path / "out", workers=1, job_fn=FAKE, warm=False, auto_landmarks=True)
    rows = {r["name"]: r for r in res.rows}
    assert rows["unclicked"]["status"] == "ok" and rows["unclicked"]["landmarks"] == "auto"
    assert rows["unclicked"]["flags"] == ["auto_landmarks", "auto_low_confidence"]
    assert rows["clicked"]["landmarks"] == "clicked" and rows["clicked"]["flags"] == []
    rep = json.loads((tmp_path / "out" / "unclicked" / "report.json").read_text())
    assert rep["auto_landmarks"] is True  # the job was told to detect them
    assert json.loads((tmp_path / "out" / "clicked" / "report.json").read_text())["auto_landmarks"] is False


# --- CLI ------------------------------------------------------------------------------------
@pytest.fixture()
def fake_cli(monkeypatch, runlog):
    monkeypatch.setattr(batch, "DEFAULT_JOB", FAKE)
    monkeypatch.setattr(batch, "DEFAULT_WARM", False)


def test_cli_exit_codes_and_plain_progress(mixed, tmp_path, fake_cli, capsys):
    good = tmp_path / "good"
    make_fake_scan(good, "a")
    make_fake_scan(good, "b")
    assert main(["batch", str(good), "-o", str(tmp_path / "o1"), "-j", "2"]) == 0
    out = capsys.readouterr().out
    assert "[2/2] ok" in out and "2 scans: 2 ok" in out and "summary:" in out

    assert main(["batch", str(mixed), "-o", str(tmp_path / "o2"), "-j", "2"]) == 1
    out = capsys.readouterr().out
    assert "failed   s02_bad_input" in out and "crashed  s04_segfault" in out
    assert f"headfit click {mixed}" in out


def test_cli_usage_errors_exit_2(tmp_path, fake_cli, capsys):
    make_fake_scan(tmp_path / "scans", "a")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cases = [
        ([str(tmp_path / "missing"), "-o", str(tmp_path / "o")], "not a folder"),
        ([str(blocker), "-o", str(tmp_path / "o")], "not a folder"),
        ([str(tmp_path / "scans"), "-o", str(blocker / "sub")], "does not exist"),
        ([str(tmp_path / "scans"), "-o", str(blocker)], "is a file"),
        ([str(tmp_path / "scans"), "-o", str(tmp_path)], "did not write"),
        ([str(tmp_path / "scans"), "-o", str(tmp_path / "scans" / "a" / "out")], "lies inside the input"),
        ([str(tmp_path / "scans"), "-o", str(tmp_path / "scans")], "did not write"),
        ([str(tmp_path / "scans"), "-o", str(tmp_path / "o"), "-j", "0"], "workers must be at least 1, got 0 (--jobs)"),
        ([str(tmp_path / "o_empty_src"), "-o", str(tmp_path / "o")], "not a folder"),
    ]
    (tmp_path / "empty").mkdir()
    cases.append(([str(tmp_path / "empty"), "-o", str(tmp_path / "o")], "no scan folders"))
    cases.append(([str(tmp_path / "scans" / "a"), "-o", str(tmp_path / "o")], "is itself a scan folder"))
    cases.append(([str(tmp_path / "scans"), "-o", str(tmp_path / "o"), "--prototype", str(tmp_path / "nope")],
                  "prototype not found"))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    for argv, msg in cases:
        assert main(["batch", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and err.count("\n") == 1, err
        # a refused batch creates nothing: no output root, no lock file
        assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before, argv
    with pytest.raises(SystemExit) as e:  # argparse: missing -o
        main(["batch", str(tmp_path / "scans")])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        main(["batch", "--help"])
    assert "exit status" in capsys.readouterr().out


def test_cli_json_progress_lines(tmp_path, fake_cli, capsys):
    root = tmp_path / "scans"
    make_fake_scan(root, "a")
    make_fake_scan(root, "b", {"raise": "headfit"})
    assert main(["batch", str(root), "-o", str(tmp_path / "o"), "--json"]) == 1
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["event"] for x in lines] == ["start", "scan", "scan", "end"]
    assert lines[0]["total"] == 2 and lines[-1]["exit_code"] == 1
    assert {x["name"]: x["status"] for x in lines[1:3]} == {"a": "ok", "b": "failed"}
    assert lines[-1]["counts"]["failed"] == 1


def test_second_batch_on_same_output_is_refused(tmp_path):
    root = tmp_path / "scans"
    make_fake_scan(root, "a")
    out = tmp_path / "o"
    run_batch(root, out, workers=1, job_fn=FAKE, warm=False)
    fd = os.open(out, os.O_RDONLY)  # what a running batch holds: a lock on the folder itself
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        with pytest.raises(HeadfitError, match="another headfit batch"):
            run_batch(root, out, workers=1, job_fn=FAKE, warm=False, force=True)
    finally:
        os.close(fd)
    assert not (out / LOCK_NAME).exists()


def test_output_root_of_a_user_is_refused_untouched(tmp_path):
    root = tmp_path / "scans"
    make_fake_scan(root, "a")
    out = tmp_path / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    with pytest.raises(HeadfitError, match="did not write"):
        run_batch(root, out, workers=1, job_fn=FAKE, warm=False)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "sub"]


def test_rich_progress_bar_on_a_terminal(tmp_path, runlog):
    root = tmp_path / "scans"
    make_fake_scan(root, "a")
    make_fake_scan(root, "b [red]", {"raise": "headfit"})  # markup in names is shown, not interpreted
    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=100)
    res = run_batch(root, tmp_path / "out", workers=1, job_fn=FAKE, warm=False, progress=RichProgress(console))
    text = buf.getvalue()
    assert res.exit_code == 1
    assert "headfit batch" in text and "2/2" in text and "1 failed" in text
    assert "b [red]" in text and "truncated" in text


def test_click_command_for_missing_and_auto_landmarks(tmp_path, runlog):
    root = tmp_path / "my scans"
    make_fake_scan(root, "a", {}, landmarks=False)
    res = run_batch(root, tmp_path / "o1", workers=1, job_fn=FAKE, warm=False)
    assert res.click_command() == f"headfit click '{root}'"
    res = run_batch(root, tmp_path / "o2", workers=1, job_fn=FAKE, warm=False, auto_landmarks=True)
    assert res.auto_landmarks == ["a"] and res.click_command() == f"headfit click --redo '{root / 'a'}'"


def test_a_worker_sets_thread_counts_before_numpy_loads():
    """The pool initializer's module loads no NumPy, so the BLAS thread counts it sets count."""
    import subprocess
    import sys

    code = ("import sys, adapt.batch.worker_start as w; w.start_worker('m:f', None, False, 1, threads=1); "
            "import os; print('numpy' in sys.modules, os.environ['OPENBLAS_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items() if k not in batch.worker_start.THREAD_VARS}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert out.split() == ["False", "1"]
