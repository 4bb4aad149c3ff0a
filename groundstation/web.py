"""The dashboard's web server (aiohttp, 127.0.0.1 by default), run in its own thread.

Routes: ``/`` the page, ``/static/*`` its JS and CSS (shipped in the package, no CDN),
``/api/state`` one snapshot, ``/api/field`` the ground truth (when known) as a small grid,
``/ws`` a WebSocket pushing the coalesced snapshot at ``rate_hz``, and ``POST /api/command``
``{"action": "hold|land|rtl", "sysid": 0|N}`` (the page asks for confirmation before it posts).
"""
from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from aiohttp import WSMsgType, web

from .errors import CommandError
from .state import SwarmState

__all__ = ["WebConfig", "WebServer", "field_payload"]

log = logging.getLogger(__name__)
STATIC_DIR = Path(__file__).with_name("static")


@dataclass(frozen=True)
class WebConfig:
    """Where the dashboard is served and how often it is pushed."""

    host: str = "127.0.0.1"
    """Bind address (keep loopback unless the laptop must serve others)."""
    port: int = 8080
    """HTTP port (0 = any free port; see ``WebServer.port`` after start)."""
    rate_hz: float = 4.0
    """Snapshots per second pushed to each browser."""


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

    # ---------------------------------------------------------------- app
    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/field", self._field)
        app.router.add_post("/api/command", self._command)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static/", STATIC_DIR)
        return app

    async def _index(self, request) -> web.Response:
        html = (STATIC_DIR / "index.html").read_text().replace("{{TITLE}}", self.title)
        return web.Response(text=html, content_type="text/html")

    def _snapshot_json(self) -> str:
        snap = self.state.snapshot(self.clock())
        snap["commands_enabled"] = self.commander is not None
        snap["title"] = self.title
        return json.dumps(snap, allow_nan=False, default=_json_default)

    async def _state(self, request) -> web.Response:
        return web.Response(text=self._snapshot_json(), content_type="application/json")

    async def _field(self, request) -> web.Response:
        return web.Response(text=self.field_json, content_type="application/json")

    async def _command(self, request) -> web.Response:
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

    async def _ws(self, request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self.clients.add(ws)
        try:
            await ws.send_str(self._snapshot_json())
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
                text = self._snapshot_json()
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
        log.info("dashboard on http://%s:%d/", self.cfg.host, self.port)
        return self

    @property
    def url(self) -> str:
        return f"http://{self.cfg.host}:{self.port}/"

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
