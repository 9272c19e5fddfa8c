"""Plumbing shared by headfit's two local pages: the clicking session and the head viewer.

Both serve on 127.0.0.1 only, to requests carrying a per-session token, with the same
hardening headers; keeping those rules in one place keeps the two pages equally strict.
"""

from __future__ import annotations

import hmac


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
