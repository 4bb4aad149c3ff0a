"""Latency alignment against the known truth: the vehicle flies a known circle, a fake UDP sensor
(a thread on a free loopback port) sends stamped readings of air it sampled L seconds earlier,
datagrams arriving 0-80 ms late. Placed by the agent's position history (20 Hz telemetry,
interpolated) with sensor_latency_s = L, the readings land where the air was sampled; without
the correction they are a chord of v·L away. Both stamp bases: vehicle time, and the sensor's
own clock (an unknown offset, recovered from the arrivals)."""
from __future__ import annotations

import random
import socket
import threading
import time

import numpy as np
import pytest

from onboard.sensors import LineSensorAdapter, SensorConfig, SensorFeed, UdpLineSource

pytestmark = pytest.mark.timeout(60)

L_S = 1.5            # the sensor's latency
SPEED_M_S = 4.0
R_M = 20.0
OMEGA = SPEED_M_S / R_M
T_BOOT = 100.0       # vehicle time when the test starts
SENSOR_CLOCK_OFFSET_S = 5000.0


def truth(t_s: float) -> np.ndarray:
    return np.array([50 + R_M * np.cos(OMEGA * t_s), 50 + R_M * np.sin(OMEGA * t_s), 10.0])


def _fly(latency_s: float, time_base: str, run_s: float = 4.5) -> tuple[np.ndarray, np.ndarray, SensorFeed]:
    src = UdpLineSource("127.0.0.1", 0)
    cfg = SensorConfig(url=f"udp://127.0.0.1:{src.port}", latency_s=latency_s, time_base=time_base)
    feed = SensorFeed(LineSensorAdapter(src, cfg, 1), cfg, 1)
    t0 = time.monotonic()
    vt = lambda: T_BOOT + time.monotonic() - t0  # noqa: E731 - the vehicle's clock
    stop = threading.Event()
    rng = random.Random(7)

    def sensor():
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        due: list[tuple[float, bytes]] = []
        next_meas = vt()
        while not stop.is_set():
            now = vt()
            if now >= next_meas:  # measure now; the reading is of the air at truth(now - L)
                stamp = now + (SENSOR_CLOCK_OFFSET_S if time_base == "sensor" else 0.0)
                due.append((now + rng.uniform(0.0, 0.08), f"{stamp:.4f},{now:.4f}\n".encode()))
                next_meas += 0.05
            for item in [d for d in due if d[0] <= now]:
                out.sendto(item[1], ("127.0.0.1", src.port))
                due.remove(item)
            time.sleep(0.002)
        out.close()
    th = threading.Thread(target=sensor, daemon=True)
    th.start()
    placed_pos, placed_val = [], []
    last_pos_t, next_take = -1.0, vt()
    try:
        while vt() < T_BOOT + run_s:
            t_pos = np.floor(vt() / 0.05) * 0.05  # LOCAL_POSITION_NED at 20 Hz
            if t_pos > last_pos_t:
                feed.observe_position(t_pos, truth(t_pos))
                last_pos_t = t_pos
            feed.poll(last_pos_t)  # the agent knows vehicle time from its newest telemetry
            if vt() >= next_take:
                r = feed.take(truth(last_pos_t))
                if r is not None:
                    placed_pos.append(r.positions_m)
                    placed_val.append(r.values)
                next_take += 0.2
            time.sleep(0.01)
    finally:
        stop.set()
        th.join(5)
        feed.close()
    return np.concatenate(placed_pos), np.concatenate(placed_val), feed


@pytest.mark.parametrize("time_base,tol_m", [("vehicle", 0.02), ("sensor", 0.4)])
def test_readings_are_placed_where_the_air_was_sampled(time_base, tol_m):
    pos, val, feed = _fly(L_S, time_base)
    truth_xy = np.array([truth(t - L_S)[:2] for t in val])  # value = vehicle time of the measurement
    err = np.linalg.norm(pos - truth_xy, axis=1)
    assert len(err) >= 40 and feed.counters["before_history"] >= 10  # the first L s cannot be placed
    assert err.max() <= tol_m, (err.max(), np.median(err))
    if time_base == "sensor":
        assert abs(feed.adapter.clock_offset_s + SENSOR_CLOCK_OFFSET_S) <= 0.1


def test_without_the_latency_correction_the_placement_is_wrong():
    pos, val, _ = _fly(0.0, "vehicle", run_s=3.0)
    truth_xy = np.array([truth(t - L_S)[:2] for t in val])
    err = np.linalg.norm(pos - truth_xy, axis=1)
    chord = 2 * R_M * np.sin(OMEGA * L_S / 2)  # 5.98 m: where the vehicle was vs where it is
    assert len(err) >= 30 and np.allclose(err, chord, atol=0.05)
