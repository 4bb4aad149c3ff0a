"""The launcher's process supervisor with tiny stand-in children (python -c ...): logs, poll, a
kill on purpose, and the bounded stop (SIGTERM, then SIGKILL for a child that ignores it)."""
from __future__ import annotations

import signal
import sys

import pytest

from groundstation.errors import LaunchError
from groundstation.launch import Supervisor
from polling import wait_or_fail

pytestmark = pytest.mark.timeout(60)

POLITE = "import time; print('ready', flush=True); time.sleep(60)"
STUBBORN = ("import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "print('ready', flush=True); time.sleep(60)")


def _ready(sup: Supervisor, name: str) -> None:
    wait_or_fail(lambda: "ready" in sup.tail(name), 20, f"{name} to start")


def test_children_log_exit_and_are_stopped_within_the_bound(tmp_path):
    with Supervisor(tmp_path / "logs") as sup:
        sup.spawn("done", [sys.executable, "-c", "print('line1'); print('line2'); raise SystemExit(3)"])
        sup.spawn("polite", [sys.executable, "-c", POLITE])
        sup.spawn("stubborn", [sys.executable, "-c", STUBBORN])
        wait_or_fail(lambda: sup.poll("done") is not None, 20, "the short child to exit")
        assert sup.poll("done") == 3 and sup.tail("done") == "line1 | line2"
        assert (tmp_path / "logs" / "done.log").is_file()
        _ready(sup, "polite")
        _ready(sup, "stubborn")
        assert sup.poll("polite") is None and sup.poll("stubborn") is None
        sup.terminate(["done", "polite", "stubborn", "never-started"], timeout_s=1.0)
        assert sup.poll("polite") == -signal.SIGTERM
        assert sup.poll("stubborn") == -signal.SIGKILL          # ignored SIGTERM: killed after the bound
        assert not sup.killed_by_us("stubborn")


def test_kill_on_purpose_is_marked_and_only_once(tmp_path):
    with Supervisor(tmp_path / "logs") as sup:
        sup.spawn("agent1", [sys.executable, "-c", POLITE])
        _ready(sup, "agent1")
        assert sup.kill("agent1") is True and sup.killed_by_us("agent1")
        wait_or_fail(lambda: sup.poll("agent1") is not None, 20, "the killed child to exit")
        assert sup.poll("agent1") == -signal.SIGKILL
        assert sup.kill("agent1") is False                       # already gone: nothing to do


def test_first_signal_sets_stop_second_kills_everyone(tmp_path):
    before = signal.getsignal(signal.SIGINT)
    with Supervisor(tmp_path / "logs") as sup:
        sup.spawn("stubborn", [sys.executable, "-c", STUBBORN])
        _ready(sup, "stubborn")
        handler = signal.getsignal(signal.SIGINT)
        handler(signal.SIGINT, None)
        assert sup.stop.is_set() and sup.poll("stubborn") is None
        handler(signal.SIGINT, None)
        wait_or_fail(lambda: sup.poll("stubborn") is not None, 20, "the second Ctrl-C to kill")
        assert sup.poll("stubborn") == -signal.SIGKILL
    assert signal.getsignal(signal.SIGINT) is before              # handlers restored


def test_a_program_that_cannot_start_is_a_launch_error(tmp_path):
    with Supervisor(tmp_path / "logs") as sup, pytest.raises(LaunchError, match="cannot start ghost"):
        sup.spawn("ghost", [str(tmp_path / "no-such-program")])
