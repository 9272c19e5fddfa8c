"""report.html: opened offline in headless Chromium; worst first, thumbnails, heat-map, links."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from adapt.batch.runner import run_batch
from adapt.batch.report_page import render_report
from batch_jobs import make_fake_scan

FAKE = "batch_jobs:fake_job"
SCRATCH = Path(__file__).resolve().parents[1] / "scratch"


def _res(**kw):
    return {"residuals": {"landmarks": kw}}


@pytest.fixture()
def batch_out(tmp_path):
    root = tmp_path / "scans"
    make_fake_scan(root, "anna", {"preview": True, "report": _res(right_eye_outer=0.3, left_eye_outer=0.5, hairline=1.0)})
    make_fake_scan(root, "bert", {
        "preview": True,
        "report": {**_res(right_eye_outer=0.4, upper_lip_top=7.5, hairline=2.5), "coverage": {"fraction": 0.1},
                   "scan_to_head": [[1, 0, 0, 10], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
        "landmarks3d": {"right_eye_outer": [-55, 30, 60], "left_eye_outer": [25, 30, 60],
                        "upper_lip_top": [-10, -40, 80], "hairline": [-10, 80, 70]},
    })
    make_fake_scan(root, "carl", {"raise": "headfit"})
    make_fake_scan(root, "dora", {}, landmarks=False)
    make_fake_scan(root, "emil <&> \"x\"", {"preview": True})  # names are escaped, links still work
    out = tmp_path / "out"
    res = run_batch(root, out, workers=2, job_fn=FAKE, warm=False)
    assert res.report_html == out / "report.html"
    return out


def test_report_sorted_worst_first_and_self_contained(batch_out):
    html = (batch_out / "report.html").read_text()
    # no external resources: everything inline, links relative
    assert "http://" not in html and "https://" not in html and "<link" not in html
    assert html.index('data-name="carl"') < html.index('data-name="dora"') < html.index('data-name="bert"') < html.index('data-name="anna"')
    assert "&lt;&amp;&gt;" in html and "<&>" not in html.split("<body>")[1].split("<script")[0]
    rows = [{"name": "z", "status": "ok", "flags": [], "landmark_residuals": {"a": 1.0}}]
    assert 'data-heat="1"' in render_report(batch_out, rows)
    # 68 auto landmarks: the worst 12 as cells (the chart has them all)
    res = {f"ibug{i:02d}": i / 10 for i in range(1, 69)}
    page = render_report(batch_out, [{"name": "z", "status": "ok", "flags": [], "landmark_residuals": res,
                                      "landmark_xy": {k: [i, -i % 7] for i, k in enumerate(res)}}])
    assert page.count('title="ibug') == 12 and "+56 more" in page and 'title="ibug68' in page
    assert page.count("<circle") == 68


def test_report_in_headless_chromium(batch_out, browser):
    url = (batch_out / "report.html").as_uri()
    ctx = browser.new_context(offline=True, viewport={"width": 1000, "height": 900})
    page = ctx.new_page()
    requests = []
    page.on("request", lambda r: requests.append(r.url))
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_load_state("load")
    assert not errors
    assert all(r.startswith("file://") for r in requests), requests

    names = page.eval_on_selector_all(".card", "cs => cs.map(c => c.dataset.name)")
    assert names == ["carl", "dora", "bert", 'emil <&> "x"', "anna"]  # emil's max residual 1.1 > anna's 1.0
    # every thumbnail actually loaded from <scan>/preview.png
    sizes = page.eval_on_selector_all(".thumb img", "is => is.map(i => [i.naturalWidth, i.complete])")
    assert sizes == [[160, True]] * 3
    # heat-map: one cell per landmark, worst first; green at 0, red from twice the QC limit
    cells = page.eval_on_selector_all('.card[data-name="bert"] .heat div', "ds => ds.map(d => [d.title, getComputedStyle(d).backgroundColor])")
    assert [c[0].split(":")[0] for c in cells] == ["upper_lip_top", "hairline", "right_eye_outer"]
    r, g, _b = (int(x) for x in cells[0][1][4:-1].split(",")[:3])
    assert r > g + 30, cells[0]  # above the 6 mm QC limit: orange to red
    r, g, _b = (int(x) for x in cells[2][1][4:-1].split(",")[:3])
    assert g > r, cells[2]
    # ... and the same residuals on a frontal layout of the landmarks (head frame x right, y up)
    dots = page.eval_on_selector_all('.card[data-name="bert"] svg circle',
                                     "cs => cs.map(c => [c.querySelector('title').textContent, +c.getAttribute('cx'), +c.getAttribute('cy')])")
    pos = {t.split(":")[0]: (x, y) for t, x, y in dots}
    assert set(pos) == {"right_eye_outer", "upper_lip_top", "hairline"}  # only landmarks with a residual
    assert pos["hairline"][1] < pos["right_eye_outer"][1] < pos["upper_lip_top"][1]  # up is up
    assert pos["right_eye_outer"][0] < pos["hairline"][0]  # subject's right (-x) on the image's left
    assert page.eval_on_selector_all('.card[data-name="anna"] svg', "s => s.length") == 0  # no positions, no chart
    # flags shown in words
    assert "large residual at clicked landmarks" in page.inner_text('.card[data-name="bert"]')
    assert "low scan coverage" in page.inner_text('.card[data-name="bert"]')
    assert "truncated" in page.inner_text('.card[data-name="carl"]')
    # links point to files that exist
    hrefs = page.eval_on_selector_all(".files a", "as => as.map(a => a.href)")
    assert len(hrefs) >= 6
    for h in hrefs:
        assert Path(unquote(urlparse(h).path)).is_file(), h
    SCRATCH.mkdir(exist_ok=True)
    page.screenshot(path=str(SCRATCH / "batch_report.png"), full_page=True)
    # "only problems" hides the clean ones
    page.check("#only-problems")
    visible = page.eval_on_selector_all(".card", "cs => cs.filter(c => c.offsetParent !== null).map(c => c.dataset.name)")
    assert visible == ["carl", "dora", "bert"]
    ctx.close()
