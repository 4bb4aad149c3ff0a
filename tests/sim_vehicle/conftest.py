"""Fixtures: a real SimServer on loopback UDP (own event-loop thread), bounded and cleaned up."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mavclient import API_IN, API_OUT, GCS_IN, GCS_OUT  # noqa: E402

from sim_vehicle.cli import build_parser, config_from_args  # noqa: E402
from sim_vehicle.runner import ServerThread  # noqa: E402


def make_server(n: int, offset: int, *extra: str) -> ServerThread:
    if "--tcp-base" not in extra:
        extra = (*extra, "--tcp-base", "0")  # never bind ArduPilot's real 5760 in tests
    args = build_parser().parse_args([
        "--n", str(n), "--api-out-base", str(API_OUT + offset), "--api-in-base", str(API_IN + offset),
        "--gcs-out", str(GCS_OUT + offset), "--gcs-in-base", str(GCS_IN + offset), *extra])
    cfg, field = config_from_args(args)
    return ServerThread(cfg, field)


@pytest.fixture
def sim_factory():
    started: list[ServerThread] = []

    def factory(n: int, offset: int, *extra: str) -> ServerThread:
        st = make_server(n, offset, *extra).start()
        started.append(st)
        return st
    try:
        yield factory
    finally:
        for st in started:
            st.stop()
