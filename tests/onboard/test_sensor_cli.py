"""The sensor and pause flags: parsed into the frozen config, bad values -> one line, exit 2."""
from __future__ import annotations

import pytest

from onboard.cli import build_parser, config_from_args, main


def test_flags_reach_the_config():
    args = build_parser().parse_args(["--sysid", "1", "--sensor", "udp://0.0.0.0:5600", "--sensor-latency-s", "1.5",
                                      "--sensor-time", "sensor", "--require-sensor", "--no-readings-warn-s", "4",
                                      "--pause-timeout-s", "60", "--sensor-background", "1.9"])
    cfg = config_from_args(args)
    s = cfg.sensor
    assert (s.url, s.latency_s, s.time_base, s.require, s.no_readings_warn_s, s.background) == \
        ("udp://0.0.0.0:5600", 1.5, "sensor", True, 4.0, 1.9)
    assert cfg.pause_timeout_s == 60.0
    assert s.parsed.kind == "udp" and s.parsed.port == 5600
    default = config_from_args(build_parser().parse_args(["--sysid", "1"]))
    assert default.sensor.url == "footprint" and not default.sensor.require


@pytest.mark.parametrize("argv,needle", [
    (["--sensor", "tcp://x:1"], "--sensor 'tcp://x:1': use footprint"),
    (["--sensor", "udp://host"], "udp needs udp://HOST:PORT"),
    (["--sensor", "serial://ttyUSB0"], "serial needs serial:///dev/ttyX"),
    (["--sensor", "replay:/nonexistent.csv"], "no such file"),
    (["--sensor-latency-s", "-1"], "--sensor-latency-s must be in 0..30 s"),
    (["--no-readings-warn-s", "0"], "--no-readings-warn-s must be > 0"),
    (["--pause-timeout-s", "0"], "--pause-timeout-s must be in 1..86400 s"),
])
def test_bad_sensor_flags_give_one_line_and_exit_2(argv, needle, capsys):
    assert main(["--sysid", "1", "--no-zenoh", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
