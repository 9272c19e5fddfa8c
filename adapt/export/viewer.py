"""``headfit view``: a local page that shows a head's glb animating (three.js, bundled).

Security, as for the landmark clicking session: the server binds 127.0.0.1 only; every URL
carries the per-session token as its first path segment (``/<token>/index.html``, so the
page's relative imports carry it too) and a request without it is refused; the ``Host`` header
must name the loopback address and our port (stops DNS rebinding); paths are resolved inside
the static folder and anything else (``..``, absolute, encoded tricks) is refused; only GET
and HEAD are served; no CDN — three.js is vendored in ``adapt/static/viewer/vendor``
(regenerate with ``tools/vendor_three.sh``).

Routes (after ``/<token>``): ``/`` and ``/index.html`` the page (titled with the head's name),
``/head.glb`` the head, ``/static/<file>`` the page's scripts and the vendored three.js,
``/favicon.svg`` the icon. ``/favicon.ico`` (browsers ask for it without the token) answers the
same constant icon, after the Host check.
"""

from __future__ import annotations

import html
import mimetypes
import secrets
import sys
import threading
import webbrowser
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

from headfit import localhttp
from headfit.errors import HeadfitError

STATIC = Path(__file__).parent / "static" / "viewer"
# three's addons import the bare specifier 'three'; rewriting it to a relative path at serve
# time avoids an inline import map (which a strict Content-Security-Policy would block).
_BARE_THREE = (b"from 'three'", b"from \"three\"")
CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
       "connect-src 'self' blob: data:; worker-src 'self' blob:")


def find_glb(out) -> Path:
    """The glb to show: ``OUT/head.glb``, or ``OUT`` itself when it is a ``.glb`` file."""
    p = Path(out)
    if p.is_file() and p.suffix.lower() == ".glb":
        return p
    if p.is_dir():
        if (p / "head.glb").is_file():
            return p / "head.glb"
        raise HeadfitError("no head.glb in this folder (run `headfit adapt` or `headfit export`)", path=p)
    raise HeadfitError("no such folder or .glb file", path=p)


def head_name(glb) -> str:
    """The head's name for the page: the output folder's for ``OUT/head.glb``, else the file's stem."""
    p = Path(glb).resolve()  # "head.glb" given inside OUT still names OUT
    return p.parent.name if p.name.lower() == "head.glb" and p.parent.name else p.stem


class ViewerServer:
    """A loopback HTTP server for one glb. Use :meth:`start`/:meth:`close` or ``with``.

    ``name``: the head's name in the page's title (default :func:`head_name` of ``glb``).
    """

    def __init__(self, glb, port: int = 0, token: str | None = None, name: str | None = None):
        self.glb = Path(glb)
        self.name = name or head_name(self.glb)
        self.token = token or secrets.token_urlsafe(24)
        self.httpd = ThreadingHTTPServer(("127.0.0.1", port), _handler(self))
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self._thread = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/{self.token}/"

    def start(self):
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()
        return self

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def page(self) -> bytes:
        """``index.html`` with the head's name (HTML-escaped) in its title and heading."""
        text = (STATIC / "index.html").read_text(encoding="utf-8")
        return text.replace("{{head}}", html.escape(self.name)).encode("utf-8")

    # which file a (token-stripped) path maps to; None = refuse
    def resolve(self, rel: str):
        if rel in ("", "index.html"):
            return STATIC / "index.html"
        if rel == "head.glb":
            return self.glb
        if not rel.startswith("static/"):
            return None
        sub = rel[len("static/"):]
        parts = sub.split("/")
        if any(p in ("", ".", "..") or "\\" in p or ":" in p for p in parts):
            return None
        p = (STATIC / sub).resolve()
        root = STATIC.resolve()
        if root not in p.parents or not p.is_file():
            return None
        return p


def _handler(srv: ViewerServer):
    class Handler(BaseHTTPRequestHandler):
        server_version = "headfit-view"
        sys_version = ""

        def log_message(self, fmt, *args):  # quiet terminal: only the URL is printed
            pass

        def _refuse(self, code, why):
            body = f"{code} {why}\n".encode()
            self.send_response(code)
            self.send_header("Content-Type", "text/plain; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        def _route(self):
            if not localhttp.loopback_host_ok(self.headers, srv.port):
                return self._refuse(403, "bad Host header")
            raw = urlsplit(self.path).path
            if raw == "/favicon.ico":
                return localhttp.send_icon(self, CSP)
            if "%2e" in raw.lower() or "%2f" in raw.lower() or "%5c" in raw.lower():
                return self._refuse(400, "encoded path separators")
            path = unquote(raw)
            segs = path.split("/", 2)  # "", token, rest
            if len(segs) < 2 or not localhttp.token_ok(segs[1], srv.token):
                return self._refuse(403, "missing or wrong token")
            if len(segs) == 2:  # /<token> → /<token>/ so relative URLs resolve under the token
                self.send_response(301)
                self.send_header("Location", f"/{srv.token}/")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return None
            if segs[2] in ("favicon.svg", "favicon.ico"):
                return localhttp.send_icon(self, CSP)
            f = srv.resolve(segs[2])
            if f is None:
                return self._refuse(404, "not found")
            try:
                data = srv.page() if f == STATIC / "index.html" else f.read_bytes()
            except OSError:
                return self._refuse(404, "not found")
            if f.suffix == ".js":
                for bare in _BARE_THREE:
                    depth = segs[2].count("/") - 2  # static/vendor/<...>/x.js → up to vendor/
                    rel = "../" * depth + "three.module.min.js" if depth > 0 else "./three.module.min.js"
                    data = data.replace(bare, b"from '" + rel.encode() + b"'")
            ctype = {".js": "text/javascript", ".mjs": "text/javascript", ".glb": "model/gltf-binary",
                     ".html": "text/html; charset=utf-8", ".css": "text/css"}.get(
                f.suffix, mimetypes.guess_type(f.name)[0] or "application/octet-stream")
            localhttp.send(self, 200, data, ctype, CSP)
            return None

        def do_GET(self):
            self._route()

        def do_HEAD(self):
            self._route()

        def _no(self):
            self._refuse(405, "method not allowed")

        do_POST = do_PUT = do_DELETE = do_PATCH = _no

    return Handler


def serve(out, port: int = 0, open_browser: bool = True, out_stream=None) -> None:
    """Serve ``out`` (folder with head.glb, or a .glb) until Ctrl-C, printing the URL."""
    glb = find_glb(out)
    srv = ViewerServer(glb, port=port).start()
    stream = out_stream or sys.stdout
    print(f"headfit view: {srv.url}  (Ctrl-C to stop)", file=stream, flush=True)
    if open_browser:
        webbrowser.open(srv.url)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        srv.close()
