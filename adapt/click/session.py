"""The clicking session: a local web page for placing landmarks on many scans quickly.

``headfit click SCAN_DIR ...`` starts :class:`ClickSession`, a small ``ThreadingHTTPServer`` on
127.0.0.1 that serves the page in ``landmarks/static/`` (plain JS/CSS, no network assets), the
listed scans' reflectance images (as PNG) and a JSON API:

====================  ======  =============================================================
``/``                 GET     the page (``?token=...``; the token is then kept in a cookie)
``/static/<file>``    GET     the page's own files (a fixed list read at start-up)
``/api/state``        GET     scans, progress, landmark names and descriptions
``/api/scan/<i>``     GET     one scan: image size, saved points, suggestions
``/api/image/<i>``    GET     its reflectance as PNG
``/api/reference``    GET     the guide picture of the prototype (PNG) + landmark positions
``/api/lift/<i>``     POST    lift points to 3D now (depth validity: a landmark on a hole shows)
``/api/save/<i>``     POST    write ``landmarks.json`` atomically (unknown keys kept)
``/api/summary``      GET     per-scan times; ``/api/quit`` (POST) ends the session
====================  ======  =============================================================

Security: the server binds 127.0.0.1 only; every request must carry the per-session token
(query ``token``, header ``X-Headfit-Token`` or the ``headfit_token`` cookie; state-changing
POSTs need the header, so a cookie alone cannot forge them); the ``Host`` header must name
this loopback server (DNS rebinding); paths with ``..``, backslashes or encoded separators are
refused; nothing outside the static list and the listed scans' images is served.
"""

from __future__ import annotations

import json
import secrets
import sys
import threading
import time
import urllib.parse
import webbrowser
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

import prototype
from adapt.scan import views
from adapt.scan.discovery import reflectance_path
from adapt.scan.folder import load_scan
from adapt.scan.rangeio import read_image
from headfit import localhttp
from headfit.errors import HeadfitError
from headfit.memo import LRU
from landmarks import auto
from landmarks.checks import check_left_right
from landmarks.io import Landmarks, read_landmarks, write_landmarks
from landmarks.lift import Lifter
from landmarks.names import DESCRIPTIONS, PAPER_SIX
from prototype.render import orbit_camera, render

STATIC = Path(__file__).with_name("static")
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml", ".json": "application/json"}
_REFERENCES = LRU(2)  # guide pictures, rendered once per process (names -> reference)
_CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
        "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


@dataclass
class ScanItem:
    """One scan of the session."""

    folder: Path
    image: Path | None  # None: a mesh scan, clicked on its rendered front view (adapt.scan.views)
    landmarks_file: Path
    done: bool = False
    seconds: float | None = None  # time spent on it in this session
    saves: int = 0
    warnings: list = field(default_factory=list)


def is_finished(lm_file: Path, names=PAPER_SIX) -> bool:
    """A scan is finished when its landmarks.json has all ``names`` (the paper's six)."""
    if not lm_file.is_file():
        return False
    try:
        lm = read_landmarks(lm_file)
    except HeadfitError:
        return False
    return all(n in lm.points for n in names)


class ClickSession:
    """State and server of one clicking session.

    Parameters
    ----------
    scan_dirs : list of path
        Scan folders (see :func:`adapt.scan.discovery.expand_scan_dirs`).
    redo : bool
        Revisit scans whose landmarks.json already has the six landmarks.
    suggest : bool
        Pre-place automatic suggestions when the ``auto`` extra is installed.
    port : int
        0 picks a free port.
    """

    def __init__(self, scan_dirs, redo: bool = False, suggest: bool = True, port: int = 0, token: str | None = None,
                 names=PAPER_SIX):
        self.items = []
        for d in scan_dirs:
            d = Path(d)
            img = None if views.clicked_on_view(d) else reflectance_path(d)
            lm = d / "landmarks.json"
            self.items.append(ScanItem(folder=d, image=img, landmarks_file=lm, done=is_finished(lm, names)))
        if not self.items:
            raise HeadfitError("no scans to click")
        self.redo = redo
        # the scans to visit, fixed at the start: all with --redo, else the unfinished ones
        self.todo = [i for i, it in enumerate(self.items) if redo or not it.done]
        self.names = tuple(names)
        self.token = token or secrets.token_urlsafe(24)
        self.want_suggest = suggest
        self.lock = threading.Lock()
        self._png = {}
        self._lifters = {}
        self._views = {}
        self._suggest = {}
        self._reference = None
        self._ref_lock = threading.Lock()
        self._sug_lock = threading.Lock()
        self._ref_started = False
        if suggest and self.todo:  # load the detector and suggest for the first scan meanwhile
            threading.Thread(target=self._warm, daemon=True).start()
        self.started = time.time()
        self.static = {p.name: p for p in STATIC.iterdir() if p.is_file() and p.suffix in _TYPES}
        self.server = ThreadingHTTPServer(("127.0.0.1", port), _handler(self))
        self.server.daemon_threads = True
        self.port = self.server.server_address[1]
        self.thread = None
        self.finished = threading.Event()

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/?token={self.token}"

    def start(self):
        """Serve in a background thread (tests); returns self."""
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        return self

    def close(self):
        if self.thread is not None:  # shutdown() waits for serve_forever, which must be running
            self.server.shutdown()
            self.thread = None
        self.server.server_close()
        if self._suggest:
            auto.close()

    def serve(self, open_browser: bool = True, out=None):
        """Serve until the page says the session is over or Ctrl-C; returns the summary."""
        out = out or sys.stdout
        if self.thread is None:
            self.start()
        print(f"headfit click: {len(self.items)} scan(s), {self.todo_count()} to do", file=out)
        print(f"open {self.url}", file=out, flush=True)
        if open_browser:
            webbrowser.open(self.url)
        try:
            while not self.finished.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.close()
        return self.summary()

    # ------------------------------------------------------------------ state
    def todo_count(self):
        return len(self.todo)

    def next_index(self, after: int = -1):
        """The next scan to visit after ``after``: in order, not yet saved in this session."""
        for i in self.todo:
            if i > after and not self.items[i].saves:
                return i
        return None

    def state(self):
        return {
            "scans": [{"index": i, "name": it.folder.name, "done": it.done, "seconds": it.seconds}
                      for i, it in enumerate(self.items)],
            "todo": list(self.todo),
            "next": self.next_index(),
            "names": list(self.names),
            "descriptions": {n: DESCRIPTIONS.get(n, n) for n in self.names},
            "auto": bool(self.want_suggest and auto.available()),
            "auto_hint": auto.unavailable_message(),  # None when available; else why + the pinned command
            "redo": self.redo,
        }

    def _view(self, i):
        """The rendered front view of a mesh scan, its mesh and units (the scan read once)."""
        if i not in self._views:
            scan = load_scan(self.items[i].folder)
            self._views[i] = (views.mesh_view(scan.mesh, scan.meta, where=scan.files.get("range")), scan.mesh,
                              scan.units)
        return self._views[i]

    def _image(self, i):
        it = self.items[i]
        if i not in self._png:
            if it.image is None:
                img = self._view(i)[0].image.astype(np.float32) / 255.0
            else:
                img = read_image(it.image)  # float32 RGB [0, 1], whatever the file format
            import cv2  # lazy: cv2 is heavy; the session serves its page before any image

            u8 = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(u8[..., ::-1]))
            if not ok:
                raise HeadfitError("cannot encode the reflectance as PNG", path=it.image)
            self._png[i] = (buf.tobytes(), img)
        return self._png[i]

    def scan(self, i):
        it = self.items[i]
        _, img = self._image(i)
        h, w = img.shape[:2]
        saved = {}
        extra_names = []
        if it.landmarks_file.is_file():
            try:
                lm = read_landmarks(it.landmarks_file)
                saved = {k: list(v) for k, v in lm.points.items()}
                extra_names = [k for k in lm.points if k not in self.names]
            except HeadfitError as e:
                it.warnings.append(str(e))
        sug = self.suggestions(i)
        nxt = self.next_index(i)
        if sug is not None and nxt is not None and nxt not in self._suggest:
            # detect on the next scan now, so Enter shows it with its suggestions at once
            threading.Thread(target=self._prefetch, args=(nxt,), daemon=True).start()
        pos = self.todo.index(i) + 1 if i in self.todo else None
        return {"index": i, "name": it.folder.name, "folder": str(it.folder), "image": f"/api/image/{i}",
                "width": w, "height": h, "saved": saved, "other_saved": extra_names,
                "suggestions": sug, "position": pos, "of": len(self.todo), "done": it.done,
                "warnings": list(it.warnings)}

    def _warm(self):
        self._prefetch(self.todo[0])

    def _prefetch(self, i):
        try:
            self.suggestions(i)
        except Exception:  # noqa: BLE001 - the request for that scan will report it
            pass

    def suggestions(self, i):
        if not self.want_suggest:
            return None
        if not auto.available():
            return None
        with self._sug_lock:
            return self._suggestions(i)

    def _suggestions(self, i):
        if i not in self._suggest:
            _, img = self._image(i)
            try:
                s = auto.suggest(img)
                self._suggest[i] = {"points": {n: list(s.points[n]) for n in self.names if n in s.points},
                                    "confidence": {n: s.confidence[n] for n in self.names if n in s.confidence},
                                    "seconds": s.seconds}
            except HeadfitError as e:
                self._suggest[i] = {"points": {}, "confidence": {}, "error": e.message}
        return self._suggest[i]

    def lifter(self, i):
        """The scan's Lifter (meshes the scan on first use); None when meshing is unavailable."""
        if i not in self._lifters:
            try:
                # lazy: meshing loads SciPy; the session starts without it, the first lift needs it
                from adapt.scan.meshing import build_target

                target = build_target(load_scan(self.items[i].folder))
                self._lifters[i] = Lifter(target, where=str(self.items[i].landmarks_file))
            except HeadfitError as e:
                self._lifters[i] = e
            except ImportError as e:  # meshing stage missing: lifting is shown as unavailable
                self._lifters[i] = HeadfitError(f"cannot mesh the scan here ({e})")
        return self._lifters[i]

    def _lift_on_view(self, i, points):
        view, mesh, units = self._view(i)
        res = {}
        for name, xy in points.items():
            try:
                P, warns = views.lift_on_view(mesh, view, {name: (float(xy[0]), float(xy[1]))}, required=(name,))
                res[name] = {"ok": True, "point": [round(float(c), 3) for c in P[name]],
                             "warning": "; ".join(warns) or None}
            except HeadfitError as e:
                res[name] = {"ok": False, "error": e.message}
        return {"available": True, "units": units, "points": res}

    def lift(self, i, points):
        if self.items[i].image is None:
            return self._lift_on_view(i, points)
        lf = self.lifter(i)
        if isinstance(lf, HeadfitError):
            return {"available": False, "error": str(lf), "points": {}}
        res = {}
        for name, xy in points.items():
            x, y = float(xy[0]), float(xy[1])
            if not (0 <= x <= lf.width and 0 <= y <= lf.height):
                res[name] = {"ok": False, "error": "outside the image"}
                continue
            try:
                P, warn = lf.lift(name, (x, y), "texture")
                res[name] = {"ok": True, "point": [round(float(c), 3) for c in P], "warning": warn}
            except HeadfitError as e:
                res[name] = {"ok": False, "error": e.message}
        return {"available": True, "units": lf.units, "points": res}

    def save(self, i, points, seconds=None):
        it = self.items[i]
        clean = {}
        for name, xy in points.items():
            if not isinstance(name, str) or not isinstance(xy, (list, tuple)) or len(xy) != 2:
                raise HeadfitError(f"bad point {name!r}")
            clean[name] = (float(xy[0]), float(xy[1]))
        old = None
        if it.landmarks_file.is_file():
            try:
                old = read_landmarks(it.landmarks_file)
            except HeadfitError:
                old = None
        merged = dict(old.points) if old else {}
        merged.update(clean)  # points this page does not edit (iBUG, prototype extras) are kept
        extra = dict(old.extra) if old else {}
        if it.image is None:  # the pixels are the front view's: say which view
            view = self._view(i)[0]
            extra["view"] = {"yaw": view.yaw, "size": list(view.size)}
        lm = Landmarks(image=views.VIEW_IMAGE if it.image is None else it.image.name, points=merged,
                       extra=extra, path=it.landmarks_file)
        with self.lock:
            write_landmarks(it.landmarks_file, lm)
            it.saves += 1
            it.done = all(n in merged for n in self.names)
            if seconds is not None:
                it.seconds = round(float(seconds), 2)
        return {"saved": str(it.landmarks_file), "done": it.done, "warnings": check_left_right(lm),
                "next": self.next_index(i)}

    def start_reference(self):
        """Render the guide picture in the background (once the page is opened)."""
        if not self._ref_started:
            self._ref_started = True
            threading.Thread(target=self.reference, daemon=True).start()

    def reference(self, wait: bool = True):
        """Guide picture: the prototype rendered from the front with its landmarks projected.

        Rendered in a background thread started when the page is opened (rendering is slow); with
        ``wait=False`` returns ``{"pending": True}`` until it is ready.
        """
        if self._reference is None and not wait:
            return {"pending": True, "png": None}
        with self._ref_lock:
            return self._make_reference()

    def _make_reference(self):
        if self._reference is None:
            self._reference = _REFERENCES.get(tuple(self.names), lambda: _render_reference(self.names))
        return self._reference

    def summary(self):
        rows = [{"scan": it.folder.name, "done": it.done, "seconds": it.seconds} for it in self.items]
        times = [r["seconds"] for r in rows if r["seconds"] is not None]
        return {"scans": rows, "done": sum(r["done"] for r in rows), "total": len(rows),
                "clicked": len(times), "mean_seconds": round(sum(times) / len(times), 2) if times else None,
                "session_seconds": round(time.time() - self.started, 1)}


def _render_reference(names) -> dict:
    """The guide picture: the default prototype from the front, ``names`` projected onto it.

    ``{"png", "width", "height", "points"}``; ``{"png": None}`` when it cannot be made (the
    page then draws a schematic).
    """
    try:
        import cv2  # lazy: cv2 is heavy; the session serves its page before the guide

        proto = prototype.load_default()
        size = (360, 420)
        # flat skin + the eyes and teeth: a shaded guide reads better than the atlas
        meshes = [{"vertices": proto.vertices, "faces": proto.faces, "color": (0.86, 0.72, 0.62)}]
        for part in proto.parts.values():
            meshes.append({"vertices": part.vertices, "faces": part.faces,
                           "color": tuple(part.color) if part.color is not None else (0.9, 0.9, 0.9)})
        face = proto.masks.get("face") if proto.masks else None
        frame = proto.vertices[face] if face is not None and face.any() else proto.vertices
        lms = proto.landmarks()
        frame = np.vstack([frame] + [np.asarray(lms[n])[None] for n in names if n in lms])
        cam = orbit_camera(frame, view="front", margin=0.92)
        img = render(meshes, size=size, camera=cam)
        lms = proto.landmarks()
        shown = [n for n in names if n in lms]
        xy, _ = cam.project(np.array([lms[n] for n in shown]), *size)
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
        return {"png": buf.tobytes(), "width": size[0], "height": size[1],
                "points": {n: [float(a), float(b)] for n, (a, b) in zip(shown, xy)}}
    except Exception:  # noqa: BLE001 - no prototype yet: the page draws a schematic
        return {"png": None}


def format_summary(s) -> str:
    lines = [f"{'scan':30s} {'done':>5s} {'seconds':>8s}"]
    for r in s["scans"]:
        sec = "" if r["seconds"] is None else f"{r['seconds']:.1f}"
        lines.append(f"{r['scan'][:30]:30s} {'yes' if r['done'] else 'no':>5s} {sec:>8s}")
    ms = "-" if s["mean_seconds"] is None else f"{s['mean_seconds']:.1f} s"
    lines.append(f"{s['done']} of {s['total']} scans have the six landmarks; clicked {s['clicked']} "
                 f"(mean {ms} per scan) in {s['session_seconds']:.0f} s")
    return "\n".join(lines)


def _bad_path(raw: str) -> bool:
    low = raw.lower()
    return (".." in raw or "\\" in raw or "\x00" in raw or "%2f" in low or "%5c" in low or "%2e" in low
            or "//" in raw)


class _Handler(BaseHTTPRequestHandler):
    """The session's HTTP API (the module docstring's table); :func:`_handler` binds a session.

    Every request passes :meth:`_guard` (Host, path, token, and for POSTs the header and
    origin) before a route handler (``_get_*``, ``_post_*``) answers it.
    """

    server_version = "headfit-click"
    sys_version = ""
    sess: ClickSession  # set on the subclass :func:`_handler` makes

    #: GET paths answered as a whole, and their handlers.
    GET_ROUTES = {
        "/": "_get_page",
        "/index.html": "_get_page",
        "/api/state": "_get_state",
        "/api/summary": "_get_summary",
        "/api/reference": "_get_reference",
        "/api/reference.png": "_get_reference_png",
    }

    def log_message(self, fmt, *args):  # quiet: the terminal shows the URL and the summary
        pass

    # ---------------------------------------------------------- plumbing
    def _send(self, code, body: bytes, ctype="application/json", headers=()):
        localhttp.send(self, code, body, ctype, _CSP, headers)

    def _json(self, obj, code=200):
        self._send(code, json.dumps(obj).encode())

    def _error(self, code, msg):
        self._json({"error": msg}, code)

    def _host_ok(self):
        return localhttp.loopback_host_ok(self.headers, self.sess.port)

    def _token(self, query):
        t = self.headers.get("X-Headfit-Token")
        src = "header"
        if not t and "token" in query:
            t, src = query["token"][0], "query"
        if not t:
            for part in (self.headers.get("Cookie") or "").split(";"):
                k, _, v = part.strip().partition("=")
                if k == "headfit_token":
                    t, src = v, "cookie"
        return localhttp.token_ok(t, self.sess.token), src

    def _guard(self, post=False):
        """``(path, query)`` of an allowed request; None once a refusal has been sent."""
        raw = self.path
        if not self._host_ok():
            self._error(403, "refused: wrong Host header")
            return None
        if _bad_path(raw.split("?", 1)[0]):
            self._error(403, "refused: path traversal")
            return None
        parsed = urllib.parse.urlsplit(raw)
        query = urllib.parse.parse_qs(parsed.query)
        ok, src = self._token(query)
        if not ok:
            self._error(403, "forbidden: missing or wrong session token")
            return None
        if post and not self._post_allowed(src):
            return None
        return urllib.parse.unquote(parsed.path), query

    def _post_allowed(self, token_source: str) -> bool:
        # State changes need the header (a cookie alone cannot forge them) and our own origin.
        if token_source != "header":
            self._error(403, "forbidden: POST needs the X-Headfit-Token header")
            return False
        port = self.sess.port
        origin = self.headers.get("Origin")
        if origin and origin.lower() not in (f"http://127.0.0.1:{port}", f"http://localhost:{port}"):
            self._error(403, "refused: cross-origin request")
            return False
        return True

    def _index(self, path, n):
        try:
            i = int(path.rsplit("/", 1)[1])
        except ValueError:
            return None
        return i if 0 <= i < n else None

    # ---------------------------------------------------------- GET
    def do_HEAD(self):
        self.do_GET()

    def do_GET(self):
        if self._host_ok() and urllib.parse.urlsplit(self.path).path == "/favicon.ico":
            return localhttp.send_icon(self, _CSP)  # the browser asks without the token
        g = self._guard()
        if g is None:
            return None
        path, _ = g
        try:
            route = self.GET_ROUTES.get(path)
            if route is not None:
                return getattr(self, route)()
            if path.startswith("/static/"):
                return self._get_static(path[len("/static/"):])
            if path.startswith("/api/scan/") or path.startswith("/api/image/"):
                return self._get_scan(path)
            return self._error(404, "not found")
        except HeadfitError as e:
            return self._error(400, str(e))

    def _get_page(self):
        self.sess.start_reference()
        body = (STATIC / "session.html").read_bytes()
        cookie = f"headfit_token={self.sess.token}; HttpOnly; SameSite=Strict; Path=/"
        return self._send(200, body, _TYPES[".html"], headers=[("Set-Cookie", cookie)])

    def _get_static(self, name):
        f = self.sess.static.get(name)
        if f is None:
            return self._error(404, "not found")
        return self._send(200, f.read_bytes(), _TYPES[f.suffix])

    def _get_state(self):
        return self._json(self.sess.state())

    def _get_summary(self):
        return self._json(self.sess.summary())

    def _get_reference(self):
        ref = self.sess.reference(wait=False)
        return self._json({k: v for k, v in ref.items() if k != "png"} | {"image": bool(ref["png"])})

    def _get_reference_png(self):
        ref = self.sess.reference()
        if not ref["png"]:
            return self._error(404, "no reference picture")
        return self._send(200, ref["png"], "image/png")

    def _get_scan(self, path):
        # /api/scan/<i>: the scan's JSON; /api/image/<i>: its reflectance as PNG
        i = self._index(path, len(self.sess.items))
        if i is None:
            return self._error(404, "no such scan")
        if path.startswith("/api/image/"):
            return self._send(200, self.sess._image(i)[0], "image/png")
        return self._json(self.sess.scan(i))

    # ---------------------------------------------------------- POST
    def do_POST(self):
        g = self._guard(post=True)
        if g is None:
            return None
        path, _ = g
        body = self._json_body()
        if body is None:
            return None
        try:
            if path == "/api/quit":
                return self._post_quit()
            return self._post_points(path, body)
        except HeadfitError as e:
            return self._error(400, str(e))
        except (TypeError, ValueError) as e:
            return self._error(400, f"bad request: {e}")

    def _json_body(self):
        """The request's JSON object; None once an error has been sent."""
        try:
            n = int(self.headers.get("Content-Length") or 0)
            if n > 1_000_000:
                self._error(413, "request too large")
                return None
            body = json.loads(self.rfile.read(n) or b"{}")
            if not isinstance(body, dict):
                raise ValueError
        except ValueError:
            self._error(400, "expected a JSON object")
            return None
        return body

    def _post_quit(self):
        # answer first: once `finished` is set the process may exit mid-response
        self._json(self.sess.summary())
        self.wfile.flush()
        self.sess.finished.set()

    def _post_points(self, path, body):
        # /api/lift/<i> and /api/save/<i>: both take {"points": {name: [x, y]}}
        i = self._index(path, len(self.sess.items))
        if i is None:
            return self._error(404, "no such scan")
        pts = body.get("points") or {}
        if not isinstance(pts, dict):
            return self._error(400, "'points' must be an object")
        if path.startswith("/api/lift/"):
            return self._json(self.sess.lift(i, pts))
        if path.startswith("/api/save/"):
            return self._json(self.sess.save(i, pts, body.get("seconds")))
        return self._error(404, "not found")


def _handler(sess: ClickSession):
    """The request handler class of ``sess``'s server (the server makes one per request)."""
    return type("Handler", (_Handler,), {"sess": sess})
