"""The local web server of ``topotraj click``: the page, the vendored Leaflet, the scene, the mosaic, Save.

Python's standard ``http.server`` (``ThreadingHTTPServer``): one user, a handful of requests, no new
dependency; an ASGI stack would add a server and a framework for nothing this needs.

Safety, for a server on a shared machine:
- it binds 127.0.0.1 only, on a random free port unless one is asked for;
- every data request (scene, mosaic, save) must carry the per-run token, a random 128-bit URL-safe string
  that is only in the URL printed (and opened) for the user; a request without it gets 403;
- the ``Host`` header must name 127.0.0.1 or localhost (a page from elsewhere cannot reach the server by
  DNS rebinding); a save must be a JSON POST (no cross-site form can send it);
- static files are served only from the package's ``static/`` folder, by exact name.
"""

from __future__ import annotations

import json
import secrets
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from ..errors import TopotrajError
from .session import ClickSession

LEAFLET_VERSION = "1.9.4"
STATIC = Path(__file__).with_name("static")
_TYPES = {".js": "text/javascript", ".css": "text/css", ".png": "image/png", ".html": "text/html", ".txt": "text/plain"}
MAX_BODY = 8 * 1024 * 1024


def static_files() -> dict[str, Path]:
    """URL path → file for everything under ``static/`` (only these are ever served)."""
    return {"/static/" + p.relative_to(STATIC).as_posix(): p for p in STATIC.rglob("*") if p.is_file()}


class ClickServer(ThreadingHTTPServer):
    """The HTTP server of one click session."""

    daemon_threads = True

    def __init__(self, session: ClickSession, port: int = 0, token: str | None = None):
        self.session = session
        self.token = token or secrets.token_urlsafe(16)
        self.files = static_files()
        self.mosaic_png = session.mosaic.png() if session.mosaic is not None else None
        self.saved = threading.Event()
        super().__init__(("127.0.0.1", port), Handler)

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/?token={self.token}"


class Handler(BaseHTTPRequestHandler):
    server: ClickServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - the base class's name
        pass  # the terminal shows the URL and the saves, not every request

    # -- helpers --------------------------------------------------------------------------------
    def _send(self, status: int, body: bytes, ctype: str, cache: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj: object) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _allowed(self) -> tuple[str, bool]:
        """(path, token ok); a foreign Host is refused outright."""
        host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
        if host not in ("127.0.0.1", "localhost"):
            self._send(HTTPStatus.FORBIDDEN, b"forbidden host", "text/plain")
            return "", False
        url = urlsplit(self.path)
        token = parse_qs(url.query).get("token", [""])[0]
        return url.path, secrets.compare_digest(token, self.server.token)

    # -- routes ---------------------------------------------------------------------------------------
    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        path, ok = self._allowed()
        if not path:
            return
        if path in self.server.files:  # the library and the page's code: no data in them
            f = self.server.files[path]
            self._send(HTTPStatus.OK, f.read_bytes(), _TYPES.get(f.suffix, "application/octet-stream"), cache=True)
            return
        if not ok:
            self._send(HTTPStatus.FORBIDDEN, b"this page needs the token of the URL topotraj click printed", "text/plain")
            return
        if path in ("/", "/index.html"):
            self._send(HTTPStatus.OK, (STATIC / "index.html").read_bytes(), "text/html; charset=utf-8")
        elif path == "/api/scene":
            self._json(HTTPStatus.OK, self.server.session.scene("/api/mosaic.png" if self.server.mosaic_png else None))
        elif path == "/api/mosaic.png" and self.server.mosaic_png is not None:
            self._send(HTTPStatus.OK, self.server.mosaic_png, "image/png")
        else:
            self._send(HTTPStatus.NOT_FOUND, b"not found", "text/plain")

    def do_POST(self) -> None:  # noqa: N802
        path, ok = self._allowed()
        if not path:
            return
        if not ok:
            self._send(HTTPStatus.FORBIDDEN, b"token missing or wrong", "text/plain")
            return
        if path != "/api/save":
            self._send(HTTPStatus.NOT_FOUND, b"not found", "text/plain")
            return
        if not (self.headers.get("Content-Type") or "").startswith("application/json"):
            self._json(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, {"error": "Save sends JSON; reload the page"})
            return
        length = int(self.headers.get("Content-Length") or 0)
        if length > MAX_BODY:
            self._json(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, {"error": "the route is too large to save"})
            return
        try:
            body = json.loads(self.rfile.read(length) or b"{}")
            summary = self.server.session.save(body.get("waypoints", []))
        except json.JSONDecodeError:
            self._json(HTTPStatus.BAD_REQUEST, {"error": "the page sent unreadable JSON; reload it"})
            return
        except TopotrajError as e:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(e)})
            return
        except OSError as e:
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"could not write {self.server.session.output}: {e}"})
            return
        self.server.saved.set()
        self._json(HTTPStatus.OK, summary)


def start_server(session: ClickSession, port: int = 0) -> tuple[ClickServer, threading.Thread]:
    """Start serving ``session`` in a background thread; returns the server (``.url``) and the thread.

    Stop with ``server.shutdown(); server.server_close()``.
    """
    server = ClickServer(session, port)
    thread = threading.Thread(target=server.serve_forever, name="topotraj-click", daemon=True)
    thread.start()
    return server, thread
