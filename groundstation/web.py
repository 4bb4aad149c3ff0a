"""The dashboard's web server (aiohttp, 127.0.0.1 by default), run in its own thread.

Routes: ``/`` the page, ``/static/*`` its JS and CSS (shipped in the package, no CDN),
``/api/state`` one snapshot, ``/api/field`` the ground truth (when known) as a small grid,
``/ws`` a WebSocket pushing the coalesced snapshot at ``rate_hz``, and ``POST /api/command``
``{"action": "hold|land|rtl", "sysid": 0|N}`` (the page asks for confirmation before it posts).

Against cross-site request forgery and DNS rebinding (docs/SECURITY.md, "Dashboard"): every
request must carry a ``Host`` that names the bound address and port; ``/ws`` and the command
endpoint refuse a foreign ``Origin``; the command endpoint also needs the per-run token in the
``X-D2OC-Token`` header. The token is printed with the URL (``http://127.0.0.1:8080/?token=...``);
the page opened with it (or with the HttpOnly, SameSite=Strict cookie set on that first load)
gets the token in a ``<meta>`` tag, which the page's script sends with each command.
"""
from __future__ import annotations

import asyncio
import hmac
import html
import ipaddress
import json
import logging
import math
import secrets
import socket
import threading
import time
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from aiohttp import WSMsgType, web

from .errors import CommandError, ConfigError
from .state import SwarmState

__all__ = ["WebConfig", "WebServer", "field_payload", "TOKEN_HEADER"]

log = logging.getLogger(__name__)
STATIC_DIR = Path(__file__).with_name("static")
TOKEN_HEADER = "X-D2OC-Token"
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
_SECURITY_HEADERS = {"X-Frame-Options": "DENY", "Content-Security-Policy": "frame-ancestors 'none'",
                     "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer"}


@dataclass(frozen=True)
class WebConfig:
    """Where the dashboard is served and how often it is pushed."""

    host: str = "127.0.0.1"
    """Bind address (keep loopback unless the laptop must serve others)."""
    port: int = 8080
    """HTTP port (0 = any free port; see ``WebServer.port`` after start)."""
    rate_hz: float = 4.0
    """Snapshots per second pushed to each browser."""
    token: str = dataclasses.field(default="", repr=False)
    """Command token; "" = a fresh random one per run (``WebServer.token``)."""
    allowed_hosts: tuple[str, ...] = ()
    """Extra host names the browser may use (``Host`` header), e.g. the laptop's name when bound
    to 0.0.0.0; the bound address and, on loopback or a wildcard bind, 127.0.0.1/localhost/[::1]
    are always allowed."""

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise ConfigError(f"dashboard host must be a non-empty address, got {self.host!r}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ConfigError(f"dashboard port must be an integer in 0..65535, got {self.port!r}")
        if not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"dashboard rate_hz must be a positive number, got {self.rate_hz!r}")
        if self.token and len(self.token) < 16:
            raise ConfigError("dashboard token must be at least 16 characters")


def field_payload(field, max_cells: int = 100) -> dict:
    """The GT density downsampled to at most ``max_cells`` per side, scaled to 0..1."""
    if field is None:
        return {"known": False}
    d = np.asarray(field.density, float)
    ny, nx = d.shape
    fy, fx = max(1, -(-ny // max_cells)), max(1, -(-nx // max_cells))
    d = d[: ny - ny % fy, : nx - nx % fx].reshape(ny // fy, fy, nx // fx, fx).mean(axis=(1, 3))
    d = d / max(float(d.max()), 1e-300)
    return {"known": True, "extent_m": [float(v) for v in field.extent], "nx": d.shape[1],
            "ny": d.shape[0], "density": np.round(d, 3).ravel().tolist()}


class WebServer:
    def __init__(self, cfg: WebConfig, state: SwarmState, field=None,
                 commander: Callable[[str, int], dict] | None = None,
                 clock: Callable[[], float] = time.time, title: str = "D2OC swarm") -> None:
        self.cfg = cfg
        self.state = state
        self.field_json = json.dumps(field_payload(field))
        self.commander = commander
        self.clock = clock
        self.title = title
        self.port = cfg.port
        self.clients: set[web.WebSocketResponse] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.token = cfg.token or secrets.token_urlsafe(32)
        self.refused: dict[str, int] = {}
        """Requests refused by the Host / Origin / token checks, by reason (for logs and tests)."""

    # ---------------------------------------------------------------- access checks
    def allowed_hosts(self) -> set[str]:
        """``host:port`` values the ``Host`` header may take (DNS-rebinding guard)."""
        names = {self.cfg.host, *self.cfg.allowed_hosts}
        try:
            ip = ipaddress.ip_address(self.cfg.host)
        except ValueError:
            ip = None
        if ip is not None and ip.version == 6:
            names.add(f"[{self.cfg.host}]")
            names.discard(self.cfg.host)
        if ip is not None and (ip.is_loopback or ip.is_unspecified):
            names.update(LOOPBACK_NAMES)
        if ip is not None and ip.is_unspecified:
            names.update({socket.gethostname(), socket.getfqdn()})
        return {f"{n.lower()}:{self.port}" for n in names}

    def allowed_origins(self) -> set[str]:
        return {f"http://{h}" for h in self.allowed_hosts()}

    def _refuse(self, reason: str, request) -> web.Response:
        self.refused[reason] = self.refused.get(reason, 0) + 1
        log.warning("dashboard: refused %s %s: %s (Host %r, Origin %r)", request.method, request.path, reason,
                    request.headers.get("Host"), request.headers.get("Origin"))
        return web.json_response({"ok": False, "error": f"forbidden: {reason}"}, status=403,
                                 headers=_SECURITY_HEADERS)

    def _origin_ok(self, request) -> bool:
        """No Origin (not a browser, or a same-origin GET) or exactly our own origin."""
        origin = request.headers.get("Origin")
        return origin is None or origin.lower() in self.allowed_origins()

    def _token_ok(self, presented: str | None) -> bool:
        return bool(presented) and hmac.compare_digest(presented.encode(), self.token.encode())

    @property
    def cookie_name(self) -> str:
        return f"d2oc_token_{self.port}"     # cookies ignore ports: one name per dashboard

    @web.middleware
    async def _guard(self, request, handler):
        if request.headers.get("Host", "").lower() not in self.allowed_hosts():
            return self._refuse("unexpected Host header", request)
        response = await handler(request)
        if not response.prepared:            # a WebSocket has sent its headers already
            response.headers.update(_SECURITY_HEADERS)
        return response

    # ---------------------------------------------------------------- app
    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._guard])
        app.router.add_get("/", self._index)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/field", self._field)
        app.router.add_post("/api/command", self._command)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static/", STATIC_DIR)
        return app

    async def _index(self, request) -> web.Response:
        """The page; with ``?token=`` (or the cookie of that first load) it carries the token."""
        url_token = request.query.get("token")
        if url_token is not None and not self._token_ok(url_token):
            return self._refuse("wrong token in the URL", request)
        authed = url_token is not None or self._token_ok(request.cookies.get(self.cookie_name))
        page = (STATIC_DIR / "index.html").read_text()
        page = page.replace("{{TITLE}}", html.escape(self.title)).replace("{{TOKEN}}", self.token if authed else "")
        resp = web.Response(text=page, content_type="text/html", headers={"Cache-Control": "no-store"})
        if url_token is not None:
            resp.set_cookie(self.cookie_name, self.token, httponly=True, samesite="Strict", path="/")
        return resp

    async def _snapshot_json_off_loop(self) -> str:
        """``_snapshot_json`` with a due recomputation of a kernel mission's map (tens of ms) done
        first in a worker thread, so it never holds up the event loop (the snapshot then takes
        the map just computed)."""
        await asyncio.get_running_loop().run_in_executor(None, self.state.kernel_map)
        return self._snapshot_json()

    def _snapshot_json(self) -> str:
        snap = self.state.snapshot(self.clock())
        snap["commands_enabled"] = self.commander is not None
        snap["title"] = self.title
        return json.dumps(snap, allow_nan=False, default=_json_default)

    async def _state(self, request) -> web.Response:
        return web.Response(text=await self._snapshot_json_off_loop(), content_type="application/json")

    async def _field(self, request) -> web.Response:
        return web.Response(text=self.field_json, content_type="application/json")

    async def _command(self, request) -> web.Response:
        if not self._origin_ok(request):
            return self._refuse("cross-origin command", request)
        if not self._token_ok(request.headers.get(TOKEN_HEADER)):
            return self._refuse(f"missing or wrong {TOKEN_HEADER}", request)
        if request.content_type != "application/json":
            return web.json_response({"ok": False, "error": "commands are JSON (Content-Type: application/json)"},
                                     status=415)
        if self.commander is None:
            return web.json_response({"ok": False, "error": "commands are disabled (replay)"}, status=409)
        try:
            body = await request.json()
            action = str(body["action"])
            sysid = int(body.get("sysid", 0))
        except (ValueError, KeyError, TypeError) as exc:
            return web.json_response({"ok": False, "error": f"bad command request: {exc}"}, status=400)
        try:
            result = await asyncio.get_running_loop().run_in_executor(None, self.commander, action, sysid)
        except CommandError as exc:
            return web.json_response({"ok": False, "error": str(exc)}, status=400)
        return web.json_response({"ok": True, **result})

    async def _ws(self, request) -> web.StreamResponse:
        if not self._origin_ok(request):        # WebSockets are not bound by the same-origin policy
            return self._refuse("cross-origin WebSocket", request)
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self.clients.add(ws)
        try:
            await ws.send_str(await self._snapshot_json_off_loop())
            async for msg in ws:
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            self.clients.discard(ws)
        return ws

    async def _push(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        while True:
            await asyncio.sleep(period)
            try:
                self.state.tick(self.clock())      # stale checks run with or without a browser
            except Exception:
                log.exception("state tick failed")
            if not self.clients:
                continue
            try:
                text = await self._snapshot_json_off_loop()
            except Exception:
                log.exception("snapshot failed")
                continue
            for ws in list(self.clients):
                if ws.closed:
                    self.clients.discard(ws)
                    continue
                try:
                    await ws.send_str(text)
                except (ConnectionError, RuntimeError):
                    self.clients.discard(ws)

    # ---------------------------------------------------------------- thread
    async def _serve(self) -> None:
        runner = web.AppRunner(self.app(), access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.cfg.host, self.cfg.port)
        await site.start()
        self.port = site._server.sockets[0].getsockname()[1]
        self._stop = asyncio.Event()
        push = asyncio.create_task(self._push())
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            push.cancel()
            for ws in list(self.clients):
                await ws.close()
            await runner.cleanup()

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:
            self._error = exc
            self._ready.set()
        finally:
            loop.close()

    def start(self, timeout_s: float = 10.0) -> "WebServer":
        self._thread = threading.Thread(target=self._main, name="web", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError("dashboard server did not start")
        if self._error is not None:
            raise self._error
        log.info("dashboard on %s", self.url)
        return self

    @property
    def base_url(self) -> str:
        """The page without the token (read-only view)."""
        host = f"[{self.cfg.host}]" if ":" in self.cfg.host else self.cfg.host
        return f"http://{host}:{self.port}/"

    @property
    def url(self) -> str:
        """The page with the command token, as printed in the log (open this one)."""
        return f"{self.base_url}?token={self.token}"

    def close(self) -> None:
        if self._loop is not None and self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(5.0)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
