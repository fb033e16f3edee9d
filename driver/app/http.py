"""The endpoint's HTTP side: who may connect, and the dashboard's static files.

``websockets`` calls :meth:`Gate.process_request` for every HTTP request before any handshake:

* ``/ws`` (the WebSocket) passes when the token matches (``?token=T`` — a browser's WebSocket
  cannot set headers — or ``Authorization: Bearer T``; compared in constant time), the ``Host``
  header names this endpoint (a loopback endpoint refuses other host names: DNS rebinding), and an
  ``Origin`` header, which browsers always send, is this endpoint's own (another web site open in
  the same browser must not drive the device); a wrong token gets 401, a bad host or origin 403;
* ``/``, ``/app.js``, ``/style.css`` are the dashboard (``driver/app/static``, shipped in the
  package, nothing from a CDN); anything else is 404.
"""

from __future__ import annotations

import hmac
import ipaddress
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from websockets.datastructures import Headers
from websockets.http11 import Request, Response

WS_PATH = "/ws"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8"}
STATIC = {"/": "index.html", "/index.html": "index.html", "/app.js": "app.js", "/style.css": "style.css"}


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def load_static() -> dict[str, tuple[bytes, str]]:
    """path -> (body, content type) of the dashboard's files, read once at start."""
    base = resources.files("driver.app") / "static"
    out = {}
    for path, name in STATIC.items():
        out[path] = (base.joinpath(name).read_bytes(), _TYPES["." + name.rsplit(".", 1)[1]])
    return out


def _response(status: int, reason: str, body: bytes, ctype: str = "text/plain; charset=utf-8") -> Response:
    headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))),
                       ("Cache-Control", "no-cache"), ("X-Content-Type-Options", "nosniff"),
                       ("Connection", "close")])
    return Response(status, reason, headers, body)


class Gate:
    """Access rules and static files of one endpoint bound to ``host`` (token optional)."""

    def __init__(self, host: str, token: str | None) -> None:
        self.host = host
        self.token = token
        self.port = 0  # set once bound
        self.static = load_static()
        self.full = lambda: False  # set by the server: no room for another client

    def allowed_hosts(self) -> set[str]:
        names = {self.host, "127.0.0.1", "localhost", "[::1]"} if is_loopback(self.host) else {self.host}
        return {f"{h}:{self.port}" for h in names}

    def _token_ok(self, request: Request, query: dict) -> bool:
        if self.token is None:
            return True
        given = query.get("token", [""])[0]
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given = auth[7:]
        return hmac.compare_digest(given.encode(), self.token.encode())

    def process_request(self, connection, request: Request) -> Response | None:
        url = urlsplit(request.path)
        host = request.headers.get("Host", "")
        if self.token is None and host not in self.allowed_hosts():
            return _response(403, "Forbidden", f"host {host!r} is not this endpoint\n".encode())
        if url.path == WS_PATH:
            if not self._token_ok(request, parse_qs(url.query)):
                return _response(401, "Unauthorized", b"missing or wrong token (?token=T or "
                                 b"Authorization: Bearer T)\n")
            origin = request.headers.get("Origin")
            if origin is not None and origin != f"http://{host}":
                return _response(403, "Forbidden", f"origin {origin!r} may not use this endpoint\n".encode())
            if self.full():
                return _response(503, "Service Unavailable", b"too many clients\n")
            return None  # the WebSocket handshake proceeds
        if url.path in self.static:
            body, ctype = self.static[url.path]
            return _response(200, "OK", body, ctype)
        if url.path == "/favicon.ico":
            return _response(204, "No Content", b"")
        return _response(404, "Not Found", b"not found: the dashboard is at /, the WebSocket at /ws\n")


__all__ = ["Gate", "STATIC", "WS_PATH", "is_loopback", "load_static"]
