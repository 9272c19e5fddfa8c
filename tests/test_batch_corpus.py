"""Robustness corpus: one simulated scan, copied and broken in every way issue 7 lists.

Each broken scan must become a clear row of the summary (status + the one-line error naming
the file) while the batch goes on, and leave no half-written result. The job is the real
pipeline (``adapt.pipeline.adapt_scan``) once it is importable; before that, the real front of
it (load_scan → build_target → read/lift landmarks, :func:`batch_jobs.ingest_job`).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from adapt.batch.jobs import duplicated_landmark_names
from adapt.batch.runner import run_batch
from adapt.scan.rangeio import format_abs, read_abs, write_abs
from adapt.scan.simulate import simulate_scan
from adapt.testdata import face_mesh
from batch_jobs import FaultyWrites, ReadOnlyOutput, real_job


@pytest.fixture(scope="module")
def good_scan(tmp_path_factory):
    fm = face_mesh()
    d = tmp_path_factory.mktemp("sim") / "good"
    simulate_scan(fm.vertices, fm.faces, d, uv=fm.uv, texture=fm.texture, landmarks=fm.landmarks, seed=1)
    return d


def _edit_landmarks(d: Path, fn):
    obj = json.loads((d / "landmarks.json").read_text())
    (d / "landmarks.json").write_text(json.dumps(fn(obj)))


def _truncate(d):
    data = (d / "range.abs").read_bytes()
    (d / "range.abs").write_bytes(data[: len(data) // 2])


def _nan_filled(d):
    p, v = read_abs(d / "range.abs")
    (d / "range.abs").write_bytes(format_abs(np.full_like(p, np.nan), np.ones_like(v)))


def _no_valid(d):
    p, v = read_abs(d / "range.abs")
    write_abs(d / "range.abs", p, np.zeros_like(v))


def _bad_reflectance(d):
    (d / "reflectance.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")


def _malformed_landmarks(d):
    (d / "landmarks.json").write_text('{"image": "reflectance.png", "points": {"hairline": [1, ')


def _incomplete_landmarks(d):
    _edit_landmarks(d, lambda o: {**o, "points": {k: o["points"][k] for k in ("right_eye_outer", "hairline")}})


def _outside_image(d):
    _edit_landmarks(d, lambda o: {**o, "points": {**o["points"], "right_eye_outer": [5000.0, -40.0]}})


def _duplicated_names(d):
    text = (d / "landmarks.json").read_text()
    obj = json.loads(text)
    hl = obj["points"]["hairline"]
    # JSON objects may repeat a key; the second "hairline" would silently win
    text = text.replace('"points": {', f'"points": {{\n    "hairline": [{hl[0] + 40}, {hl[1] + 90}],', 1)
    assert text.count('"hairline"') == 2
    (d / "landmarks.json").write_text(text)


def _huge_reflectance(d):
    img = cv2.imread(str(d / "reflectance.png"))
    big = cv2.resize(img, (8000, 8000), interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(d / "reflectance.png"), big, [cv2.IMWRITE_PNG_COMPRESSION, 1])


# name -> (breaker, expected status, substring the error must contain, file the error names)
CORPUS = {
    "a_good": (None, "ok", "", None),
    "truncated_abs": (_truncate, "failed", "", "range.abs"),
    "nan_filled": (_nan_filled, "failed", "", "range.abs"),
    "no_valid_samples": (_no_valid, "failed", "no valid samples", "range.abs"),
    "unreadable_reflectance": (_bad_reflectance, "failed", "", "reflectance.png"),
    "malformed_landmarks": (_malformed_landmarks, "failed", "invalid JSON", "landmarks.json"),
    "incomplete_landmarks": (_incomplete_landmarks, "failed", "", "landmarks.json"),
    "landmarks_outside_image": (_outside_image, "failed", "right_eye_outer", "landmarks.json"),
    "duplicated_names": (_duplicated_names, "failed", "hairline", "landmarks.json"),
    "huge_reflectance_8000": (_huge_reflectance, None, "", None),  # ok or a clear error; never a crash
    "read_only_output": (None, "failed", "Read-only file system", None),
    "disk_full_midway": (None, "failed", "No space left on device", None),
}


def test_every_broken_scan_is_a_clear_row_and_the_batch_goes_on(good_scan, tmp_path):
    root, out = tmp_path / "scans", tmp_path / "out"
    for name, (breaker, *_rest) in CORPUS.items():
        d = root / name
        shutil.copytree(good_scan, d)
        if breaker:
            breaker(d)
    job, warm = real_job()
    job = ReadOnlyOutput(FaultyWrites(job, ["disk_full_midway"], after=1), ["read_only_output"])
    res = run_batch(root, out, workers=2, job_fn=job, warm=warm)
    rows = {r["name"]: r for r in res.rows}
    assert list(rows) == sorted(CORPUS)
    problems = []
    for name, (_b, status, text, file) in CORPUS.items():
        r = rows[name]
        line = f"{name}: {r['status']} {r['error_type']} {r['error']!r}"
        if status is None:  # the 8000x8000 image: processed, or refused in one clear line
            ok = r["status"] == "ok" or (r["status"] == "failed" and r["error_type"] in ("HeadfitError", "MemoryError"))
        else:
            ok = r["status"] == status and text in r["error"]
            if file:
                ok = ok and r["error_type"] == "HeadfitError" and file in r["error"].split(": ", 1)[0]
        if status == "failed":
            ok = ok and "\n" not in r["error"] and not (out / name).exists()
        if not ok:
            problems.append(line)
    assert not problems, "\n".join(problems)
    rep = json.loads((out / "a_good" / "report.json").read_text())
    if warm:  # the real adapt_scan: a complete head, and the prototype came warm from the worker
        assert {"head.glb", "head.obj", "rig.json", "landmarks3d.json", "preview.png"} <= {p.name for p in (out / "a_good").iterdir()}
        assert rep["timings"]["prototype"] < 0.05
        assert rows["a_good"]["landmark_residual_max_mm"] is not None and rows["a_good"]["coverage"] > 0.2
        assert "low_coverage" not in rows["a_good"]["flags"]
    assert res.exit_code == 1
    # nothing hidden but the output root's marker: no temporaries, no lock file
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [".headfit-output"]
    # the summary says it all, one row each
    js = json.loads((out / "summary.json").read_text())
    assert len(js["scans"]) == len(CORPUS)


def test_duplicated_names_found_before_running(tmp_path):
    p = tmp_path / "landmarks.json"
    p.write_text('{"image": "r.png", "points": {"hairline": [1, 2], "ibug01": [3, 4], "hairline": [5, 6]}}')
    assert duplicated_landmark_names(p) == ["hairline"]
    p.write_text('{"image": "r.png", "points": {"hairline": [1, 2]}}')
    assert duplicated_landmark_names(p) == []
    p.write_text("{broken")
    assert duplicated_landmark_names(p) == []  # the reader reports that one
