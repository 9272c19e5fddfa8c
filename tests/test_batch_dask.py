"""The same batch on a dask.distributed LocalCluster (2 worker processes, loopback only)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")
import dask  # noqa: E402
from distributed import Client  # noqa: E402

import adapt.batch.runner  # noqa: E402
from adapt.batch.runner import run_batch  # noqa: E402
from batch_jobs import make_fake_scan  # noqa: E402
from headfit.errors import HeadfitError  # noqa: E402

FAKE = "batch_jobs:fake_job"
TESTS = str(Path(__file__).resolve().parent)


@pytest.fixture(scope="module")
def cluster():
    # Workers import the fake job by name; a worker that dies on a scan is not retried.
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = TESTS + (os.pathsep + old if old else "")
    try:
        with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
            with distributed.LocalCluster(
                n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None,
                host="127.0.0.1", silence_logs=40,
            ) as c:
                yield c
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


def test_dask_batch_isolates_failures_and_resumes(cluster, tmp_path):
    root, out = tmp_path / "scans", tmp_path / "out"
    for i in range(6):
        make_fake_scan(root, f"good{i}", {"sleep": 0.3})
    make_fake_scan(root, "bad_input", {"raise": "headfit"})
    make_fake_scan(root, "bug", {"raise": "value"})
    res = run_batch(root, out, scheduler=cluster.scheduler_address, job_fn=FAKE, warm=False)
    st = {r["name"]: r for r in res.rows}
    assert all(st[f"good{i}"]["status"] == "ok" for i in range(6))
    assert st["bad_input"]["error"].endswith("range.abs: truncated: expected 40000 values, found 12")
    assert st["bug"]["error"] == "ValueError: something unexpected"
    assert res.exit_code == 1
    # both worker processes took part; results land on the shared filesystem (tmp_path)
    reports = {i: json.loads((out / f"good{i}" / "report.json").read_text()) for i in range(6)}
    assert len({r["pid"] for r in reports.values()}) == 2
    assert os.getpid() not in {r["pid"] for r in reports.values()}
    mtimes = {i: (out / f"good{i}" / "report.json").stat().st_mtime_ns for i in range(6)}
    # resume on the cluster: nothing finished is redone, the failures are retried
    res2 = run_batch(root, out, scheduler=cluster.scheduler_address, job_fn=FAKE, warm=False)
    assert {r["name"] for r in res2.rows if not r["reused"]} == {"bad_input", "bug"}
    assert mtimes == {i: (out / f"good{i}" / "report.json").stat().st_mtime_ns for i in range(6)}


def test_dask_worker_killed_by_a_scan_is_recorded_and_batch_goes_on(cluster, tmp_path):
    root, out = tmp_path / "scans", tmp_path / "out"
    make_fake_scan(root, "a_good", {})
    make_fake_scan(root, "b_segfault", {"crash": "segv"})
    make_fake_scan(root, "c_good", {"sleep": 0.2})

    with Client(cluster.scheduler_address) as client:  # a Client works as well as an address
        res = run_batch(root, out, scheduler=client, job_fn=FAKE, warm=False)
        client.wait_for_workers(2, timeout=30)  # the nanny restarted the dead worker
    st = {r["name"]: r["status"] for r in res.rows}
    assert st == {"a_good": "ok", "b_segfault": "crashed", "c_good": "ok"}
    assert "worker process died" in res.rows[1]["error"]


def test_unreachable_scheduler_is_a_usage_error(tmp_path, monkeypatch):
    monkeypatch.setattr(adapt.batch.runner, "SCHEDULER_TIMEOUT", 1)
    make_fake_scan(tmp_path / "scans", "a")
    with pytest.raises(HeadfitError, match="cannot connect to the Dask scheduler"):
        run_batch(tmp_path / "scans", tmp_path / "out", scheduler="tcp://127.0.0.1:9", job_fn=FAKE, warm=False)
