"""The clicking session in real headless Chromium (Playwright + /usr/bin/chromium), and its security."""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request

import pytest

import landmarks.auto as auto
from adapt.cli import main
from adapt.click.session import ClickSession
from adapt.scan.discovery import expand_scan_dirs
from adapt.scan.simulate import simulate_scan
from adapt.testdata import face_mesh
from landmarks.io import Landmarks, read_landmarks, write_landmarks
from landmarks.names import PAPER_SIX

# pixel positions on the simulated head's reflectance where the six are clicked (any pixels on
# the face work; these are near the real features)
TARGETS = {"right_eye_outer": (149.25, 171.5), "right_eye_inner": (178.5, 171.75), "left_eye_inner": (221.75, 172.0),
           "left_eye_outer": (251.0, 172.25), "upper_lip_top": (200.25, 258.5), "hairline": (200.0, 95.75)}


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """Three simulated scans without landmark files (the simulator's are removed)."""
    root = tmp_path_factory.mktemp("scans")
    fm = face_mesh()
    out = []
    for k in range(3):
        d = simulate_scan(fm.vertices, fm.faces, root / f"scan{k}", uv=fm.uv, texture=fm.texture,
                          landmarks=fm.landmarks, seed=k, pose=(6 * k - 6, 0, 0))
        (d / "landmarks.json").unlink()
        out.append(d)
    return out


@pytest.fixture()
def fresh(scans, tmp_path):
    """Copies of the scans (tests write landmark files)."""
    out = []
    for d in scans:
        shutil.copytree(d, tmp_path / d.name)
        out.append(tmp_path / d.name)
    return out


def open_page(browser, sess):
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(sess.url)
    page.wait_for_function("() => window.headfit && window.headfit.ready && window.headfit.scan", timeout=20000)
    page.errors = errors
    return page


def client_xy(page, x, y):
    return page.evaluate("([x, y]) => headfit.toClient(x, y)", [x, y])


def wait_scan(page, index):
    page.wait_for_function("(i) => headfit.scan && headfit.scan.index === i", arg=index, timeout=20000)


def wait_saved(path, n=6, timeout=10.0):
    t = time.time()
    while time.time() - t < timeout:
        if path.exists():
            try:
                if len(read_landmarks(path).points) >= n:
                    return read_landmarks(path)
            except Exception:  # noqa: BLE001 - being replaced right now
                pass
        time.sleep(0.05)
    raise AssertionError(f"{path} not written")


@pytest.mark.browser
def test_click_six_points_and_save(browser, fresh):
    sess = ClickSession(fresh[:1], suggest=False).start()
    try:
        page = open_page(browser, sess)
        assert page.evaluate("() => headfit.current") == "right_eye_outer"
        for name in PAPER_SIX:
            # clicking places the highlighted landmark and moves on to the next one
            assert page.evaluate("() => headfit.current") == name
            page.mouse.click(*client_xy(page, *TARGETS[name]))
        page.keyboard.press("s")
        lm = wait_saved(fresh[0] / "landmarks.json")
        assert lm.image == "reflectance.png"
        for name in PAPER_SIX:
            dx = abs(lm.points[name][0] - TARGETS[name][0])
            dy = abs(lm.points[name][1] - TARGETS[name][1])
            assert dx < 0.5 and dy < 0.5, (name, lm.points[name])
        raw = json.loads((fresh[0] / "landmarks.json").read_text())
        assert list(raw) == ["image", "points"]
        # live lifting: every landmark got a 3D verdict (the hairline may sit on a hole)
        page.wait_for_function("() => Object.keys(headfit.lift).length === 6", timeout=10000)
        lift = page.evaluate("() => headfit.lift")
        assert lift["upper_lip_top"]["ok"] and len(lift["upper_lip_top"]["point"]) == 3
        # the guide shows the prototype's render once the server has it (else a schematic face)
        if sess.reference()["png"]:
            page.wait_for_function("() => headfit.guide === 'prototype'", timeout=20000)
            assert set(sess.reference()["points"]) == set(PAPER_SIX)
        assert page.errors == []
    finally:
        sess.close()


@pytest.mark.browser
def test_keyboard_flow(browser, fresh):
    sess = ClickSession(fresh[:2], suggest=False).start()
    try:
        page = open_page(browser, sess)
        for name in PAPER_SIX:
            page.mouse.click(*client_xy(page, *TARGETS[name]))
        # 3 picks right_eye_inner (index 3 -> left_eye_inner); Tab moves on; Shift+Tab back
        page.keyboard.press("3")
        assert page.evaluate("() => headfit.current") == "left_eye_inner"
        page.keyboard.press("Tab")
        assert page.evaluate("() => headfit.current") == "left_eye_outer"
        page.keyboard.press("Shift+Tab")
        page.keyboard.press("Shift+Tab")
        assert page.evaluate("() => headfit.current") == "right_eye_inner"
        before = page.evaluate("() => headfit.points")["right_eye_inner"]
        for key in ("ArrowRight", "ArrowRight", "ArrowDown", "ArrowLeft", "ArrowDown", "ArrowDown"):
            page.keyboard.press(key)
        after = page.evaluate("() => headfit.points")["right_eye_inner"]
        assert after[0] == pytest.approx(before[0] + 0.25) and after[1] == pytest.approx(before[1] + 0.75)
        page.keyboard.press("z")  # undo the last nudge
        undone = page.evaluate("() => headfit.points")["right_eye_inner"]
        assert undone[1] == pytest.approx(before[1] + 0.5)
        page.keyboard.press("1")
        page.keyboard.press("ArrowUp")
        page.keyboard.press("Enter")  # save and go to the next scan
        wait_scan(page, 1)
        lm = read_landmarks(fresh[0] / "landmarks.json")
        assert lm.points["right_eye_inner"][0] == pytest.approx(before[0] + 0.25, abs=1e-6)
        assert lm.points["right_eye_inner"][1] == pytest.approx(before[1] + 0.5, abs=1e-6)
        assert lm.points["right_eye_outer"][1] == pytest.approx(TARGETS["right_eye_outer"][1] - 0.25, abs=0.5)
        assert page.evaluate("() => headfit.scan.position") == 2
        assert page.inner_text("#progress") == "scan 2 of 2"
        # drag a marker: press on it, move, release
        page.mouse.click(*client_xy(page, *TARGETS["right_eye_outer"]))
        x, y = client_xy(page, *TARGETS["right_eye_outer"])
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 20, y + 10, steps=4)
        page.mouse.up()
        p = page.evaluate("() => headfit.points")["right_eye_outer"]
        scale = page.evaluate("() => headfit.scale")
        assert p[0] == pytest.approx(TARGETS["right_eye_outer"][0] + 20 / scale, abs=0.5)
        assert page.errors == []
    finally:
        sess.close()


@pytest.mark.browser
def test_accept_suggestions_in_few_actions(browser, fresh):
    """Suggestions pre-placed: open + Enter saves all six (2 actions; the goal is <= 7)."""
    sess = ClickSession(fresh[:2], suggest=False)  # no warm-up thread: the fake below stays
    # deterministic suggestions (the real detector is tested in test_auto_landmarks.py)
    fake = {n: [TARGETS[n][0] + 1.0, TARGETS[n][1] - 1.0] for n in PAPER_SIX}
    sess.want_suggest = True
    sess._suggest = {0: {"points": fake, "confidence": {n: 0.9 for n in PAPER_SIX}}, 1: {"points": {}, "confidence": {}}}

    real = auto.available
    auto.available = lambda: True
    sess.start()
    try:
        page = open_page(browser, sess)
        assert page.evaluate("() => headfit.status") == {n: "suggested" for n in PAPER_SIX}
        # correct one suggestion by dragging it, then accept
        x, y = client_xy(page, *fake["upper_lip_top"])
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(*client_xy(page, *TARGETS["upper_lip_top"]), steps=3)
        page.mouse.up()
        page.keyboard.press("Enter")
        wait_scan(page, 1)
        actions = page.evaluate("() => headfit.actions")
        assert actions + 1 <= 7  # + opening the page
        lm = read_landmarks(fresh[0] / "landmarks.json")
        for n in PAPER_SIX:
            want = TARGETS[n] if n == "upper_lip_top" else fake[n]
            assert abs(lm.points[n][0] - want[0]) < 0.5 and abs(lm.points[n][1] - want[1]) < 0.5, n
    finally:
        auto.available = real
        sess.close()


@pytest.mark.browser
def test_multi_scan_progression_skip_and_summary(browser, fresh):
    # scan1 is finished already: skipped without --redo
    write_landmarks(fresh[1] / "landmarks.json", Landmarks(points={n: TARGETS[n] for n in PAPER_SIX}))
    sess = ClickSession(expand_scan_dirs([fresh[0].parent]), suggest=False).start()
    try:
        assert [sess.items[i].folder.name for i in sess.todo] == ["scan0", "scan2"]
        page = open_page(browser, sess)
        assert page.inner_text("#progress") == "scan 1 of 2"
        for name in PAPER_SIX:
            page.mouse.click(*client_xy(page, *TARGETS[name]))
        page.keyboard.press("Enter")
        wait_scan(page, 2)
        assert page.inner_text("#progress") == "scan 2 of 2"
        page.keyboard.press("Enter")  # nothing placed: refuses to move on, says what is missing
        page.wait_for_function("() => document.getElementById('message').textContent.includes('first')")
        for name in PAPER_SIX:
            page.mouse.click(*client_xy(page, *TARGETS[name]))
        page.keyboard.press("Enter")
        page.wait_for_selector("#summary:not([hidden])", timeout=10000)
        assert "3 of 3 scans have the six landmarks" in page.inner_text("#sumline")
        s = sess.summary()
        assert [r["seconds"] is not None for r in s["scans"]] == [True, False, True]
        page.click("#quit")
        assert sess.finished.wait(5)
    finally:
        sess.close()
    redo = ClickSession(expand_scan_dirs([fresh[0].parent]), redo=True, suggest=False)
    assert redo.todo == [0, 1, 2]
    redo.close()


# ------------------------------------------------------------------ security (no browser needed)


def request(sess, path, method="GET", headers=None, body=None, host=None):
    c = http.client.HTTPConnection("127.0.0.1", sess.port, timeout=10)
    h = {"Host": host or f"127.0.0.1:{sess.port}"}
    h.update(headers or {})
    c.request(method, path, body=body, headers=h)
    r = c.getresponse()
    data = r.read()
    c.close()
    return r.status, data


def test_security(scans):
    sess = ClickSession(scans[:1], suggest=False).start()
    try:
        t = sess.token
        assert sess.server.server_address[0] == "127.0.0.1"
        assert request(sess, "/")[0] == 403
        assert request(sess, "/?token=wrong")[0] == 403
        assert request(sess, "/api/state")[0] == 403
        assert request(sess, "/api/image/0")[0] == 403
        st, body = request(sess, f"/?token={t}")
        assert st == 200 and b"session.js" in body
        assert request(sess, "/api/state", headers={"X-Headfit-Token": t})[0] == 200
        assert request(sess, "/api/image/0", headers={"Cookie": f"headfit_token={t}"})[0] == 200
        # another Host (DNS rebinding) is refused even with the token
        assert request(sess, f"/?token={t}", host=f"evil.example:{sess.port}")[0] == 403
        # traversal in every spelling, and files outside the static list
        for p in ("/static/../session.py", "/static/%2e%2e/session.py", "/static/..%2fsession.py",
                  "/api/image/..%2F..%2Fetc%2Fpasswd", "/static//etc/passwd", "/static/..\\session.py"):
            assert request(sess, p, headers={"X-Headfit-Token": t})[0] == 403, p
        assert request(sess, "/static/session.py", headers={"X-Headfit-Token": t})[0] == 404
        assert request(sess, "/static/session.js", headers={"X-Headfit-Token": t})[0] == 200
        assert request(sess, "/api/image/7", headers={"X-Headfit-Token": t})[0] == 404
        assert request(sess, "/api/scan/-1", headers={"X-Headfit-Token": t})[0] == 404
        # state-changing requests need the header token (a cookie alone could be forged cross-site)
        body = json.dumps({"points": {"hairline": [1, 2]}})
        assert request(sess, "/api/save/0", "POST", {"Cookie": f"headfit_token={t}"}, body)[0] == 403
        assert request(sess, "/api/save/0", "POST", {"X-Headfit-Token": t, "Origin": "http://evil.example"}, body)[0] == 403
        assert not (scans[0] / "landmarks.json").exists()
        st, _ = request(sess, "/api/lift/0", "POST", {"X-Headfit-Token": t}, "not json")
        assert st == 400
        # CSP forbids anything but our own origin
        c = http.client.HTTPConnection("127.0.0.1", sess.port, timeout=10)
        c.request("GET", f"/?token={t}")
        r = c.getresponse()
        assert "default-src 'none'" in r.getheader("Content-Security-Policy")
        assert "HttpOnly" in r.getheader("Set-Cookie")
        c.close()
    finally:
        sess.close()


def test_lift_endpoint_flags_holes(scans):
    sess = ClickSession(scans[:1], suggest=False).start()
    try:
        t = sess.token
        body = json.dumps({"points": {"upper_lip_top": list(TARGETS["upper_lip_top"]), "hairline": [5.0, 5.0],
                                      "left_eye_outer": [900.0, 10.0]}})
        st, data = request(sess, "/api/lift/0", "POST", {"X-Headfit-Token": t, "Content-Type": "application/json"}, body)
        r = json.loads(data)
        assert st == 200 and r["available"]
        assert r["points"]["upper_lip_top"]["ok"]
        assert not r["points"]["hairline"]["ok"] and "hole" in r["points"]["hairline"]["error"]
        assert r["points"]["left_eye_outer"]["error"] == "outside the image"
    finally:
        sess.close()


def test_cli_errors(tmp_path, capsys):
    assert main(["click", str(tmp_path / "missing"), "--no-browser"]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["click", str(tmp_path / "empty"), "--no-browser"]) == 2


@pytest.mark.browser
@pytest.mark.skipif(not auto.available(), reason="the 'auto' extra is not installed")
def test_real_suggestions_accepted_with_enter(browser, fresh):
    """With the extra, MediaPipe's suggestions are pre-placed; opening the page + Enter saves them."""
    sess = ClickSession(fresh[:1], suggest=True).start()
    try:
        page = open_page(browser, sess)
        st = page.evaluate("() => headfit.status")
        assert st == {n: "suggested" for n in PAPER_SIX}
        page.keyboard.press("Enter")
        page.wait_for_selector("#summary:not([hidden])", timeout=10000)
        assert page.evaluate("() => headfit.actions") + 1 <= 7
        lm = read_landmarks(fresh[0] / "landmarks.json")
        sug = sess._suggest[0]["points"]
        for n in PAPER_SIX:
            assert lm.points[n] == pytest.approx(tuple(sug[n]), abs=1e-6)
        # the simulator's exact projections: the suggested eye corners are near them
        gt = json.loads((fresh[0] / "gt.json").read_text())["pixels"]
        io = abs(gt["left_eye_outer"][0] - gt["right_eye_outer"][0])
        assert abs(lm.points["right_eye_outer"][0] - gt["right_eye_outer"][0]) < 0.15 * io
    finally:
        sess.close()


def test_command_no_browser_prints_url_and_summary(fresh):
    """`headfit click --no-browser` as a user runs it: URL on stdout, summary after the page quits."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the installed headfit
    p = subprocess.Popen([sys.executable, "-m", "adapt", "click", str(fresh[0]), "--no-browser", "--no-suggest"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=fresh[0].parent)
    try:
        url, lines = None, []
        for _ in range(20):
            line = p.stdout.readline()
            lines.append(line)
            m = re.search(r"(http://127\.0\.0\.1:\d+/\?token=[\w-]+)", line)
            if m:
                url = m.group(1)
                break
        assert url, f"no URL printed: {lines!r} {p.stderr.read() if p.poll() is not None else ''}"
        base, token = url.split("/?token=")
        req = urllib.request.Request(base + "/api/quit", data=b"{}", method="POST",
                                     headers={"X-Headfit-Token": token, "Content-Type": "application/json"})
        assert json.loads(urllib.request.urlopen(req, timeout=10).read())["total"] == 1
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        assert "0 of 1 scans have the six landmarks" in out
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.browser
def test_zoom_pan_and_subpixel_click(browser, fresh):
    sess = ClickSession(fresh[:1], suggest=False).start()
    try:
        page = open_page(browser, sess)
        target = (176.3, 171.6)
        x, y = client_xy(page, *target)
        s0 = page.evaluate("() => headfit.scale")
        page.mouse.move(x, y)
        for _ in range(6):
            page.mouse.wheel(0, -300)  # zoom in around the cursor
        # every wheel event applied (each zooms by exp(300 * 0.0015))
        page.wait_for_function("(s) => Math.abs(headfit.scale / s - Math.exp(6 * 0.45)) < 1e-6", arg=s0)
        # the image point under the cursor stays under it (Chromium reports wheel positions in
        # whole CSS pixels: half a CSS pixel at the first zoom level)
        ix, iy = page.evaluate("([x, y]) => headfit.toImage(x, y)", [x, y])
        tol = 0.5 / s0 + 0.01
        assert abs(ix - target[0]) < tol and abs(iy - target[1]) < tol
        # pan with the right button: the image moves with the mouse
        bx, by = client_xy(page, *target)
        page.mouse.down(button="right")
        page.mouse.move(x - 100, y - 50, steps=4)
        page.mouse.up(button="right")
        nx, ny = client_xy(page, *target)
        assert abs(nx - (bx - 100)) < 1 and abs(ny - (by - 50)) < 1
        page.mouse.click(nx, ny)  # at this zoom a click is good to a small fraction of a pixel
        p = page.evaluate("() => headfit.points")["right_eye_outer"]
        assert abs(p[0] - target[0]) < 0.15 and abs(p[1] - target[1]) < 0.15
        page.keyboard.press("0")  # fit again
        assert page.evaluate("() => headfit.scale") == pytest.approx(s0)
        assert page.errors == []
    finally:
        sess.close()


def test_favicon_is_served_without_the_token(scans):
    """The browser asks for /favicon.ico without the session's token: an icon, not 403 or 404."""
    sess = ClickSession(scans, suggest=False)
    try:
        sess.start()
        with urllib.request.urlopen(f"http://127.0.0.1:{sess.port}/favicon.ico", timeout=10) as r:
            assert r.status == 200 and b"<svg" in r.read()
    finally:
        sess.close()
