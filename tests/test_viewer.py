"""``headfit view``: the server's security rules and a headless-Chromium end-to-end run."""

from __future__ import annotations

import http.client
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from standin_head import standin_head  # noqa: E402
from test_gltf import EXPR, assert_valid, prototype_head  # noqa: E402

from adapt.export import gltf, rotations, viewer  # noqa: E402
from adapt.export.arkit import ARKIT_NAMES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("view") / "scan01"   # the head's name, in the page's title
    d.mkdir()
    h = prototype_head()
    if h is None:
        gltf.write_glb(standin_head(), d / "head.glb", expressions=EXPR)
    else:
        gltf.write_glb(h, d / "head.glb")
    assert_valid(d / "head.glb")
    return d


@pytest.fixture()
def server(out_dir):
    with viewer.ViewerServer(viewer.find_glb(out_dir)) as srv:
        yield srv


def get(srv, path, host=None, method="GET"):
    c = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=10)
    c.putrequest(method, path, skip_host=True)
    c.putheader("Host", host or f"127.0.0.1:{srv.port}")
    c.endheaders()
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, dict(r.getheaders()), body


def test_security_rules(server):
    t = server.token
    status, headers, body = get(server, f"/{t}/")
    assert status == 200 and b"viewer.js" in body
    assert "default-src 'none'" in headers["Content-Security-Policy"]
    status, _, body = get(server, f"/{t}/head.glb")
    assert status == 200 and body[:4] == b"glTF"
    assert get(server, f"/{t}/static/vendor/three.module.min.js")[0] == 200
    assert get(server, "/head.glb")[0] == 403                      # no token
    wrong = t[:-1] + ("y" if t[-1] == "x" else "x")               # differs in its last character
    assert get(server, f"/{wrong}/head.glb")[0] == 403             # wrong token
    assert get(server, f"/{t}/head.glb", host="evil.example:80")[0] == 403   # DNS rebinding
    assert get(server, f"/{t}/static/../../gltf.py")[0] in (400, 404)
    assert get(server, f"/{t}/static/%2e%2e/%2e%2e/gltf.py")[0] in (400, 404)
    assert get(server, f"/{t}/static/vendor/../../viewer.py")[0] in (400, 404)
    assert get(server, f"/{t}/etc/passwd")[0] == 404
    assert get(server, f"/{t}/head.glb", method="POST")[0] == 405
    assert server.httpd.server_address[0] == "127.0.0.1"


def test_page_names_the_head_and_favicon_answers(server, out_dir):
    t = server.token
    _, _, body = get(server, f"/{t}/")
    assert b"<title>scan01 \xe2\x80\x94 headfit view</title>" in body     # "scan01 — headfit view"
    assert b'<span id="title">scan01</span>' in body and b"{{head}}" not in body
    # browsers ask for /favicon.ico without the token: an icon, not a 403
    for path in ("/favicon.ico", f"/{t}/favicon.svg", f"/{t}/favicon.ico"):
        status, headers, icon = get(server, path)
        assert (status, headers["Content-Type"]) == (200, "image/svg+xml") and icon.startswith(b"<svg"), path
    assert get(server, "/favicon.ico", host="evil.example:80")[0] == 403   # still behind the Host check
    assert get(server, "/favicon.ico", method="POST")[0] == 405
    assert get(server, "/favicon.png")[0] == 403                            # nothing else without a token


def test_head_name(tmp_path, monkeypatch):
    assert viewer.head_name(tmp_path / "scan07" / "head.glb") == "scan07"
    assert viewer.head_name(tmp_path / "alice.glb") == "alice"
    monkeypatch.chdir(tmp_path)
    assert viewer.head_name("head.glb") == tmp_path.name                   # `headfit view .` inside OUT
    with viewer.ViewerServer(tmp_path / "x.glb", name='<b>&"') as srv:
        page = srv.page()
    assert b"<title>&lt;b&gt;&amp;&quot; " in page and b"<b>" not in page


@pytest.mark.browser
def test_viewer_loads_cleanly(browser, server):
    """The page under its real CSP: titled with the head's name, no console error, no failed
    request, no response >= 400, and the head drawn (screenshot checked)."""
    ctx = browser.new_context(viewport={"width": 1000, "height": 640})
    page = ctx.new_page()
    problems, responses = [], []
    page.on("console", lambda m: m.type == "error" and problems.append(f"console: {m.text}"))
    page.on("pageerror", lambda e: problems.append(f"pageerror: {e}"))
    page.on("requestfailed", lambda r: problems.append(f"failed: {r.url} {r.failure}"))
    page.on("response", lambda r: responses.append((r.status, r.url)))
    page.goto(server.url)
    # polled with evaluate: wait_for_function's string form is eval, which the CSP forbids
    state = None
    for _ in range(600):
        state = page.evaluate("window.headfitViewer && {ready: window.headfitViewer.ready,"
                              " error: window.headfitViewer.error}")
        if state and (state["ready"] or state["error"]):
            break
        page.wait_for_timeout(100)
    assert state and state["ready"] and state["error"] is None, state
    assert page.title() == "scan01 — headfit view"
    assert page.inner_text("h1") == "headfit scan01"
    page.wait_for_timeout(500)  # a few frames drawn; a late favicon request has its answer
    shot = Path(os.environ.get("HEADFIT_VIEWER_SHOT") or server.glb.parent.parent / "viewer.png")
    page.screenshot(path=str(shot))
    bad = [(s, u) for s, u in responses if s >= 400]
    assert not problems and not bad, (problems, bad)
    assert any(u.endswith("/head.glb") and s == 200 for s, u in responses)
    import cv2

    img = cv2.imread(str(shot))[:, :600]  # the 3D stage (the panel is on the right)
    bg = np.array([0xf0, 0xee, 0xec])  # BGR of the stage's background
    fg = np.abs(img.astype(int) - bg).sum(2) > 40
    assert 0.1 < fg.mean() < 0.9, "the head does not show on the stage"
    ctx.close()


def test_addon_imports_rewritten(server):
    _, _, body = get(server, f"/{server.token}/static/vendor/addons/loaders/GLTFLoader.js")
    assert b"from 'three'" not in body and b"from '../../three.module.min.js'" in body


def test_find_glb_errors(tmp_path):
    from headfit.errors import HeadfitError

    with pytest.raises(HeadfitError, match="no head.glb"):
        viewer.find_glb(tmp_path)
    with pytest.raises(HeadfitError, match="no such"):
        viewer.find_glb(tmp_path / "missing")


@pytest.mark.browser
def test_viewer_end_to_end(browser, server):
    # bypass_csp: Playwright's wait_for_function evaluates strings, which our CSP forbids
    ctx = browser.new_context(viewport={"width": 1000, "height": 640}, bypass_csp=True)
    page = ctx.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url)
    page.wait_for_function("window.headfitViewer && (window.headfitViewer.ready || window.headfitViewer.error)",
                           timeout=30000)
    api = "window.headfitViewer"
    assert page.evaluate(f"{api}.error") is None, page.evaluate(f"{api}.error")
    names = page.evaluate(f"{api}.targetNames")
    assert set(ARKIT_NAMES) <= set(names)
    clips = page.evaluate(f"{api}.clips")
    assert "demo" in clips and "happiness" in clips

    # ARKit and AU sliders play the file as a morph-only client does: jawOpen sets the skin's,
    # the lower teeth's and the mouth socket's jawOpen targets, and turns no joint
    page.evaluate(f"{api}.setArkit('jawOpen', 1.0)")
    assert page.evaluate(f"{api}.influences()")[names.index("jawOpen")] == 1.0
    assert page.evaluate(f"{api}.partInfluences('teeth_lower')")["jawOpen"] == 1.0
    assert page.evaluate(f"{api}.partInfluences('mouth_socket')")["jawOpen"] == 1.0
    assert abs(page.evaluate(f"{api}.jawQuaternion()")[3]) == 1.0
    page.evaluate(f"{api}.setArkit('jawOpen', 0.0)")
    assert page.evaluate(f"{api}.partInfluences('teeth_lower')")["jawOpen"] == 0.0
    page.evaluate(f"{api}.setArkit('mouthPressLeft', 0.5)")
    infl = page.evaluate(f"{api}.influences()")
    assert abs(infl[names.index("mouthPressLeft")] - 0.5) < 1e-6
    page.evaluate(f"{api}.setArkit('mouthPressLeft', 0.0)")
    page.evaluate(f"{api}.setAU('AU27', 1.0)")
    assert page.evaluate(f"{api}.influences()")[names.index("AU27")] == 1.0
    assert page.evaluate(f"{api}.partInfluences('teeth_lower')")["AU27"] == 1.0
    page.evaluate(f"{api}.setAU('AU27', 0.0)")
    # a rig control turns the jaw joint and drives the socket's jaw-control target with it
    page.evaluate(f"{api}.setControl('jaw_open', 1.0)")
    assert abs(page.evaluate(f"{api}.jawQuaternion()")[3]) < 0.999
    assert page.evaluate(f"{api}.partInfluences('mouth_socket')")["jaw_open"] == 1.0
    page.evaluate(f"{api}.setControl('jaw_open', 0.0)")
    # a synthetic shape sets its own target
    page.evaluate(f"{api}.setArkit('cheekPuff', 0.7)")
    infl = page.evaluate(f"{api}.influences()")
    assert abs(infl[names.index("cheekPuff")] - 0.7) < 1e-6
    page.evaluate(f"{api}.setArkit('cheekPuff', 0.0)")

    # gaze: eyeLookUpLeft sets the left eyeball's own target (the eye nodes stay), the right
    # eyeball has no such target; the gaze control turns the eye nodes
    page.evaluate(f"{api}.setArkit('eyeLookUpLeft', 1.0)")
    assert page.evaluate(f"{api}.partInfluences('eye_L')")["eyeLookUpLeft"] == 1.0
    assert "eyeLookUpLeft" not in page.evaluate(f"{api}.partInfluences('eye_R')")
    assert abs(page.evaluate(f"{api}.eyeQuaternion('eye_L')")[3]) == 1.0
    page.evaluate(f"{api}.setArkit('eyeLookUpLeft', 0.0)")
    page.evaluate(f"{api}.setControl('gaze_pitch', 1.0)")
    fwd_l = rotations.quat_to_matrix(page.evaluate(f"{api}.eyeQuaternion('eye_L')")) @ [0, 0, 1.0]
    assert fwd_l[1] > 0.2
    page.evaluate(f"{api}.setControl('gaze_pitch', 0.0)")

    # a clip plays: the mixer advances and the morph weights move
    page.evaluate(f"{api}.playClip('happiness')")
    t0 = page.evaluate(f"{api}.frames")
    time.sleep(1.0)
    assert page.evaluate(f"{api}.mixerTime()") > 0.2
    assert page.evaluate(f"{api}.frames") > t0
    infl = np.array(page.evaluate(f"{api}.influences()"))
    assert infl.max() > 0.05
    page.evaluate(f"{api}.stopClip()")
    # turntable: the head turns while it is on, and stays when it is off
    page.evaluate(f"{api}.setTurntable(true)")
    a0 = page.evaluate(f"{api}.turntableAngle()")
    time.sleep(0.6)
    assert page.evaluate(f"{api}.turntableAngle()") > a0
    page.evaluate(f"{api}.setTurntable(false)")
    a1 = page.evaluate(f"{api}.turntableAngle()")
    time.sleep(0.3)
    assert page.evaluate(f"{api}.turntableAngle()") == a1
    page.evaluate(f"{api}.setExpression('happiness')")
    time.sleep(0.8)
    shot = ROOT / "scratch" / "viewer_e2e.png"
    shot.parent.mkdir(exist_ok=True)
    page.screenshot(path=str(shot))
    assert not errors, errors
    import cv2

    img = cv2.imread(str(shot))[:, :600]  # the 3D stage (the panel is on the right)
    bg = np.array([0xf0, 0xee, 0xec])  # BGR of the page background
    fg = np.abs(img.astype(int) - bg).sum(2) > 40
    assert fg.mean() > 0.1, "the head does not cover the stage"
    ctx.close()


def test_view_cli_prints_url_and_serves(out_dir):
    """``headfit view OUT --no-browser`` prints a tokenised loopback URL that serves the page."""
    import subprocess
    import urllib.request

    p = subprocess.Popen([sys.executable, "-m", "adapt.cli", "view", str(out_dir), "--no-browser"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        line = p.stdout.readline()
        assert line.startswith("headfit view: http://127.0.0.1:"), line + p.stderr.read()
        url = line.split()[2]
        with urllib.request.urlopen(url + "head.glb", timeout=10) as r:
            assert r.read(4) == b"glTF"
        bad = url.rsplit("/", 2)[0] + "/nottoken/head.glb"
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(bad, timeout=10)
        assert e.value.code == 403
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_view_cli_bad_folder(tmp_path, capsys):
    from adapt.cli import main

    assert main(["view", str(tmp_path), "--no-browser"]) == 2
    assert "no head.glb" in capsys.readouterr().err


def test_every_view_option_has_help():
    import argparse

    from test_animate import command_parser

    p = command_parser("view")
    undocumented = [a.option_strings or a.dest for a in p._actions
                    if not isinstance(a, argparse._HelpAction) and not (a.help or "").strip()]
    assert not undocumented and len(p._actions) >= 4
