"""Child processes of a launched mission: start each with its own log file, poll them, kill one
on purpose, and stop them all within a bounded time (SIGTERM, then SIGKILL).

``Supervisor`` is also where Ctrl-C goes while a mission runs: the first SIGINT/SIGTERM sets
``stop`` (the orchestrator then shuts down in order and still writes the report), a second one
SIGKILLs every child at once.
"""
from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from ..errors import LaunchError

__all__ = ["Child", "Supervisor", "wait_port"]

log = logging.getLogger(__name__)

KILL_WAIT_S = 5.0
"""Wall seconds to wait for a child to be reaped after SIGKILL."""


@dataclass
class Child:
    """One started process and what the launcher knows about it."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    killed_by_us: bool = False
    """Set when the launcher SIGKILLed it on purpose (a fault), so its exit is not news."""


class Supervisor:
    """Starts and stops the mission's processes; ``stop`` is set by the first Ctrl-C."""

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.env = dict(os.environ if env is None else env)
        self.children: dict[str, Child] = {}
        self.stop = threading.Event()
        self.interrupts = 0
        self._old_handlers: dict[int, object] = {}

    # -- signals ------------------------------------------------------------------------------------
    def _on_signal(self, signum, frame) -> None:
        self.interrupts += 1
        self.stop.set()
        if self.interrupts >= 2:
            for c in self.children.values():
                if c.popen.poll() is None:
                    c.popen.kill()

    def __enter__(self) -> "Supervisor":
        self._old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old_handlers.items():
            signal.signal(s, h)
        self._old_handlers = {}

    # -- children -----------------------------------------------------------------------------------
    def spawn(self, name: str, argv: list[str]) -> Child:
        """Start ``argv`` in its own session, stdout+stderr to ``<log_dir>/<name>.log``."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        lp = self.log_dir / f"{name}.log"
        fh = open(lp, "wb")
        try:
            p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env=self.env, start_new_session=True)
        except OSError as exc:
            raise LaunchError(f"cannot start {name}: {exc}") from exc
        finally:
            fh.close()
        c = Child(name, p, lp)
        self.children[name] = c
        return c

    def poll(self, name: str) -> int | None:
        """Exit code of ``name``, or None while it runs."""
        return self.children[name].popen.poll()

    def kill(self, name: str) -> bool:
        """SIGKILL ``name`` on purpose; False if it had already exited."""
        c = self.children[name]
        if c.popen.poll() is not None:
            return False
        c.killed_by_us = True
        c.popen.kill()
        return True

    def killed_by_us(self, name: str) -> bool:
        return self.children[name].killed_by_us

    def tail(self, name: str, n: int = 5) -> str:
        """The last ``n`` lines of ``name``'s log, joined on one line."""
        try:
            return " | ".join(self.children[name].log_path.read_text(errors="replace").strip().splitlines()[-n:])
        except OSError:
            return ""

    def terminate(self, names: Iterable[str], timeout_s: float = 10.0) -> None:
        """SIGTERM every running child in ``names`` at once, SIGKILL those still up after ``timeout_s``.

        Bounded: returns within ``timeout_s + KILL_WAIT_S`` whatever the children do.
        """
        group = [self.children[n] for n in names if n in self.children]
        running = [c for c in group if c.popen.poll() is None]
        for c in running:
            try:
                c.popen.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + timeout_s
        for c in running:
            try:
                c.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on SIGTERM within %.0f s; killing", c.name, timeout_s)
                c.popen.kill()
        for c in running:
            try:
                c.popen.wait(KILL_WAIT_S)
            except subprocess.TimeoutExpired:
                log.error("%s (pid %d) survived SIGKILL for %.0f s", c.name, c.popen.pid, KILL_WAIT_S)


def wait_port(port: int, timeout_s: float, host: str = "127.0.0.1") -> bool:
    """True once a TCP connect to ``host:port`` succeeds, False after ``timeout_s`` wall seconds."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.1)
    return False
