"""Run a SimServer in a background thread (for tests and in-process harnesses)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
from typing import Any, Callable

from .server import ServerConfig, SimServer


class ServerThread:
    """``with ServerThread(cfg, field) as st: st.call(lambda srv: srv.drop_link(1, 'api', 3.0))``.

    The server runs in its own event loop thread; ``call`` runs a function on the loop (thread
    safe) and returns its result. Leaving the block stops the server and joins the thread.
    """

    def __init__(self, cfg: ServerConfig, field, start_timeout_s: float = 10.0):
        self.cfg = cfg
        self.field = field
        self.start_timeout_s = start_timeout_s
        self.server: SimServer | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._run())
        except BaseException as exc:  # reported to the starting thread
            self._error = exc
            self._ready.set()
        finally:
            loop.close()

    async def _run(self) -> None:
        self.server = SimServer(self.cfg, self.field)
        await self.server.start()
        self._ready.set()
        try:
            await self.server.wait()
        finally:
            await self.server.close()

    def start(self) -> "ServerThread":
        self._thread = threading.Thread(target=self._main, name="sim_vehicle", daemon=True)
        self._thread.start()
        if not self._ready.wait(self.start_timeout_s):
            raise TimeoutError("sim_vehicle server did not start")
        if self._error is not None:
            raise self._error
        return self

    def call(self, fn: Callable[[SimServer], Any], timeout_s: float = 5.0) -> Any:
        fut: concurrent.futures.Future = concurrent.futures.Future()

        def run():
            try:
                fut.set_result(fn(self.server))
            except BaseException as exc:
                fut.set_exception(exc)
        self._loop.call_soon_threadsafe(run)
        return fut.result(timeout_s)

    def stop(self, timeout_s: float = 10.0) -> None:
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self.server.stop)
            self._thread.join(timeout_s)

    def __enter__(self) -> "ServerThread":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
