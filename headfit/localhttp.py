"""Plumbing shared by headfit's two local pages: the clicking session and the head viewer.

Both serve on 127.0.0.1 only, to requests carrying a per-session token, with the same
hardening headers; keeping those rules in one place keeps the two pages equally strict.
"""

from __future__ import annotations

import hmac

#: The pages' icon: a head on headfit's slate, inline so no package-data file can go missing.
#: Browsers ask for ``/favicon.ico`` without the session token; answering it (rather than
#: refusing) keeps the console free of a 403 on every load, and reveals nothing.
ICON_SVG = (b'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 32 32">'
            b'<rect width="32" height="32" rx="6" fill="#34495e"/>'
            b'<path d="M13 22h6v7h-6z" fill="#d9a184"/>'
            b'<ellipse cx="16" cy="14" rx="8" ry="10" fill="#e8b497"/>'
            b'<path d="M8 12c0-6 4-8 8-8s8 2 8 8c-2-3-5-4-8-4s-6 1-8 4z" fill="#5b3a29"/>'
            b'<circle cx="12.7" cy="14" r="1.2" fill="#3b2a20"/><circle cx="19.3" cy="14" r="1.2" fill="#3b2a20"/>'
            b'<path d="M12.5 19q3.5 2.6 7 0" stroke="#a0524a" stroke-width="1.2" fill="none" stroke-linecap="round"/>'
            b'</svg>')
ICON_TYPE = "image/svg+xml"


def loopback_host_ok(headers, port: int) -> bool:
    """The ``Host`` header names this server on loopback (refuses DNS-rebinding hosts)."""
    host = (headers.get("Host") or "").strip().lower()
    return host in (f"127.0.0.1:{port}", f"localhost:{port}")


def token_ok(given, token: str) -> bool:
    """Constant-time comparison of a request's token with the session's."""
    return bool(given) and hmac.compare_digest(str(given).encode(), token.encode())


def send(handler, code: int, body: bytes, ctype: str, csp: str, headers=()) -> None:
    """Send a complete response with the hardening headers every page response carries."""
    handler.send_response(code)
    handler.send_header("Content-Type", ctype)
    handler.send_header("Content-Length", str(len(body)))
    handler.send_header("Cache-Control", "no-store")
    handler.send_header("X-Content-Type-Options", "nosniff")
    handler.send_header("Referrer-Policy", "no-referrer")
    handler.send_header("Content-Security-Policy", csp)
    for k, v in headers:
        handler.send_header(k, v)
    handler.end_headers()
    if handler.command != "HEAD":
        handler.wfile.write(body)


def send_icon(handler, csp: str) -> None:
    """Answer a favicon request with :data:`ICON_SVG` (after the caller's Host check)."""
    send(handler, 200, ICON_SVG, ICON_TYPE, csp)
