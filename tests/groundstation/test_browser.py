"""The dashboard in real headless Chromium (Debian's /usr/bin/chromium via Playwright) against a
live short simulated mission: rows appear, a stale vehicle is flagged, markers move, the W2 chart
updates, "land all" asks for confirmation and then every vehicle reports landing; no JS errors.
And a kernel mission's map layer, the state fed real encoded kernel payloads while the page is open."""
from __future__ import annotations

import os
import shutil

import pytest

from testdeps import require_chromium

CHROMIUM = require_chromium()    # a test dependency: missing = the run fails, not a skip
pytestmark = [pytest.mark.timeout(120)]
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]


def test_dashboard_live_mission(live_mission, tmp_path):
    from playwright.sync_api import sync_playwright
    from sim_vehicle.control import control_request

    mon = live_mission.monitor
    errors: list[str] = []
    profile = tmp_path / "chromium-profile"
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(str(profile), executable_path=CHROMIUM, headless=True,
                                                    args=ARGS, viewport={"width": 1500, "height": 1000})
        try:
            page = ctx.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            assert "?token=" in mon.url and mon.p.web.token in mon.url   # the URL printed in the log
            page.goto(mon.url)
            # vehicle rows appear
            for sysid in (1, 2, 3):
                page.wait_for_selector(f"#veh-row-{sysid}", timeout=20_000)
            page.wait_for_function("window.__gs.last && window.__gs.last.agents.filter(a => a.alive).length === 3",
                                   timeout=20_000)
            # markers move (the fake agents fly circles in OFFBOARD)
            page.wait_for_function("window.__gs.last.vehicles.every(v => v.mode === 'OFFBOARD')", timeout=40_000)
            m0 = page.evaluate("JSON.stringify(window.__gs.markers)")
            page.wait_for_timeout(1500)
            m1 = page.evaluate("JSON.stringify(window.__gs.markers)")
            assert m0 != m1, "vehicle markers did not move"
            # the header shows the clock and the held speedup (the sim paces at 4x real time here)
            assert page.inner_text("#clockmode") == "real time"
            page.wait_for_function("/^[0-9.]+\u00d7$/.test(document.querySelector('#speedup').textContent)",
                                   timeout=10_000)
            held = float(page.inner_text("#speedup").rstrip("\u00d7"))
            # a 5 s window: above 4x after a stall, while the clock catches up (it re-anchors only
            # beyond 1 s behind), below it while the machine is busy
            assert 2.0 <= held <= 5.0, held
            # the W2 chart updates
            n0 = page.evaluate("window.__gs.w2Points")
            page.wait_for_function(f"window.__gs.w2Points > {n0}", timeout=20_000)
            assert page.evaluate("window.__gs.w2Points") > n0
            # a stale vehicle is flagged (GCS link of vehicle 2 down for 40 s sim = 10 s wall)
            assert control_request(live_mission.control_port,
                                   {"op": "drop_link", "sysid": 2, "link": "gcs", "duration_s": 40.0})["ok"]
            page.wait_for_selector("#veh-row-2.stale", timeout=10_000)
            assert "STALE" in page.inner_text("#veh-row-2 td.hb")
            assert page.query_selector("#veh-row-1.stale") is None
            page.wait_for_selector("#veh-row-2:not(.stale)", timeout=20_000)
            page.screenshot(path=str(tmp_path / "dashboard.png"))
            # land all asks for confirmation first
            assert mon.state.commands == []
            page.click("#btn-land-all")
            page.wait_for_selector("#confirm:not(.hidden)", timeout=5_000)
            assert "LAND" in page.inner_text("#confirm-text") and "ALL" in page.inner_text("#confirm-text")
            page.wait_for_timeout(500)
            assert mon.state.commands == [], "a command went out before the operator confirmed"
            page.click("#confirm-yes")
            page.wait_for_selector("#confirm.hidden", state="attached", timeout=5_000)
            # every vehicle acknowledges and reports landing / landed
            page.wait_for_function(
                "[1,2,3].every(i => { const r = document.querySelector('#veh-row-' + i);"
                " return r && r.querySelector('td.ack').textContent.includes('LAND: ACCEPTED') &&"
                " ['LANDING','ON_GROUND'].includes(r.querySelector('td.landed').textContent); })",
                timeout=20_000)
            page.wait_for_function(
                "[1,2,3].every(i => document.querySelector('#veh-row-' + i + ' td.landed').textContent === 'ON_GROUND')",
                timeout=30_000)
            assert all(a.stopped.is_set() for a in live_mission.agents), "agents did not get the operator command"
            assert sorted(c["sysid"] for c in mon.state.commands) == [1, 2, 3]
            if os.environ.get("GS_SCREENSHOT_DIR"):
                shutil.copy(tmp_path / "dashboard.png", os.environ["GS_SCREENSHOT_DIR"])
            assert errors == [], f"JavaScript console errors: {errors}"
        finally:
            ctx.close()


_DARK_PIXELS_JS = """() => { const c = document.getElementById('map'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0; for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 128 && d[i] < 90 && d[i + 1] < 90 && d[i + 2] < 90) n++; return n; }"""


def test_dashboard_draws_the_kernel_map_layer(tmp_path):
    """A kernel mission's map layer: no sample set anywhere, real encoded kernel payloads into the
    ingest while the page is open; the page draws the fused map's 300 points (dark pixels on the
    map canvas, none before) and names the layer in the header."""
    from playwright.sync_api import sync_playwright

    from comms import DecodeLimits, Keys
    from groundstation.kernel_map import KernelTeamMap
    from groundstation.state import SwarmState
    from groundstation.web import WebConfig, WebServer
    from groundstation.zenoh_link import ZenohIngest
    from kernel_payloads import EXTENT, origin_blocks, payload, readings
    from sim_vehicle.world import load_scenario

    sc = load_scenario()
    state = SwarmState(kernel=KernelTeamMap(EXTENT, prior_points_m=sc.prior.points_m, prior_weights=sc.prior.weights))
    ing = ZenohIngest(state, Keys("sim"), DecodeLimits())
    web = WebServer(WebConfig(port=0, rate_hz=8.0), state, sc.field, commander=None, title="kernel map").start()
    errors: list[str] = []
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=CHROMIUM,
                                                        headless=True, args=ARGS, viewport={"width": 1500, "height": 1000})
            try:
                page = ctx.new_page()
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(web.base_url)
                page.wait_for_function("window.__gs.snapshots > 2 && window.__gs.fieldImg !== null", timeout=20_000)
                assert page.evaluate("window.__gs.kernelPoints") == 0 and page.inner_text("#maplayer") == "-"
                before = page.evaluate(_DARK_PIXELS_JS)
                # two exchanges 6 s of swarm time apart (the dashboard's map is recomputed at most
                # every 5 s of it: a push between the two may show origin 1's alone first)
                for origin, xr, t_s in ((1, (0.0, 100.0), 20.0), (2, (100.0, 200.0), 26.0)):
                    pos, val = readings(sc.field, xr, seed=origin, step=2)
                    ing.handle(Keys("sim").kernel(origin), payload(origin, 1, t_s,
                                                                  origin_blocks(origin, 1, t_s, pos, val, sc.prior)), 1.0)
                page.wait_for_function("window.__gs.kernelPoints === 300", timeout=20_000)
                page.wait_for_function("document.querySelector('#maplayer').textContent"
                                       ".startsWith('kernel fusion of agents 1, 2 at t=26')", timeout=20_000)
                after = page.evaluate(_DARK_PIXELS_JS)
                assert before < 10 and after > 300, (before, after)
                assert errors == [], f"JavaScript console errors: {errors}"
            finally:
                ctx.close()
    finally:
        web.close()
