"""The dashboard's command endpoint against cross-site request forgery, in real headless Chromium.

The operator has the dashboard open (with the token URL printed in the log, so the page holds the
token and the HttpOnly SameSite=Strict cookie is set). A page from another origin (another port
on 127.0.0.1: same *site*, so even a SameSite=Strict cookie goes along) then tries a "simple"
text/plain fetch, a JSON fetch, a form POST with a JSON-shaped text/plain body and a WebSocket.
Nothing reaches the vehicles: the ground station's command log stays empty. The operator's own
page still commands. Without the token (or with a foreign Host / Origin) the endpoint answers 403.
"""
from __future__ import annotations

import http.server
import json
import threading
import time
import urllib.error
import urllib.request

import pytest

from gs_helpers import GCS_IN, GCS_OUT, start_sim, stop_proc, wait_for
from testdeps import require_chromium

CHROMIUM = require_chromium()
pytestmark = [pytest.mark.timeout(120)]
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
OFF, HTTP_PORT, EVIL_PORT = 20, 18085, 18086

EVIL_PAGE = """<!doctype html><html><body>
<iframe name="sink"></iframe>
<form id="f" method="POST" action="TARGET/api/command" enctype="text/plain" target="sink">
  <input name='{"action": "land", "sysid": 0, "pad": "' value='"}'>
</form>
<script>
window.results = {};
const body = JSON.stringify({action: "land", sysid: 0});
async function attack() {
  try {        // a "simple" request: no preflight, the browser sends it and hides the answer
    await fetch("TARGET/api/command", {method: "POST", mode: "no-cors", credentials: "include",
                                       headers: {"Content-Type": "text/plain"}, body: body});
    results.simple = "sent";
  } catch (e) { results.simple = "error: " + e; }
  try {        // JSON with a guessed token header: needs a CORS preflight the server never grants
    const r = await fetch("TARGET/api/command", {method: "POST", credentials: "include",
        headers: {"Content-Type": "application/json", "X-D2OC-Token": "guess-guess-guess-guess"}, body: body});
    results.json = r.status;
  } catch (e) { results.json = "blocked"; }
  results.ws = await new Promise((resolve) => {   // WebSockets are not bound by the same-origin policy
    const ws = new WebSocket("ws://" + "TARGET".slice(7) + "/ws");
    ws.onmessage = (ev) => { resolve("leaked: " + ev.data.slice(0, 40)); ws.close(); };
    ws.onerror = () => resolve("refused");
    ws.onclose = () => resolve("closed");
    setTimeout(() => resolve("timeout"), 4000);
  });
  document.getElementById("f").submit();      // the classic form CSRF (cookie goes along)
  await new Promise((r) => setTimeout(r, 1500));
  results.done = true;
}
attack();
</script></body></html>"""


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    """2 simulated vehicles, the monitor (MAVLink only) with its dashboard, and an attacker's web
    server on another port."""
    from groundstation.gcs_link import GcsLinkConfig
    from groundstation.monitor import Monitor, MonitorConfig
    from groundstation.web import WebConfig

    out = tmp_path_factory.mktemp("csrf")
    sim = start_sim(2, 4.0, offset=OFF)
    mon = evil = None
    try:
        mon = Monitor(MonitorConfig(out_dir=out / "run", gcs=GcsLinkConfig(port=GCS_OUT + OFF, gcs_in_base=GCS_IN + OFF),
                                    web=WebConfig(port=HTTP_PORT), zenoh_enabled=False)).start()
        assert wait_for(lambda: len(mon.state.vehicles) == 2, 20), "vehicles not heard"
        site = out / "evil"
        site.mkdir()
        (site / "index.html").write_text(EVIL_PAGE.replace("TARGET", f"http://127.0.0.1:{HTTP_PORT}"))
        handler = lambda *a, **k: http.server.SimpleHTTPRequestHandler(*a, directory=str(site), **k)  # noqa: E731
        http.server.SimpleHTTPRequestHandler.log_message = lambda *a: None
        evil = http.server.ThreadingHTTPServer(("127.0.0.1", EVIL_PORT), handler)
        threading.Thread(target=evil.serve_forever, daemon=True).start()
        yield mon
    finally:
        if evil is not None:
            evil.shutdown()
            evil.server_close()
        if mon is not None:
            mon.close_links()
        stop_proc(sim)


def _browser(pw, tmp_path):
    return pw.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=CHROMIUM,
                                                 headless=True, args=ARGS)


def _post(path: str, body: bytes, headers: dict) -> tuple[int, str]:
    req = urllib.request.Request(f"http://127.0.0.1:{HTTP_PORT}{path}", data=body, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


def test_page_from_another_origin_sends_no_command(dash, tmp_path):
    from playwright.sync_api import sync_playwright
    n0 = len(dash.state.commands)
    with sync_playwright() as pw:
        ctx = _browser(pw, tmp_path)
        try:
            own = ctx.new_page()
            own.goto(dash.url)                   # the operator's tab: token in the page, cookie set
            own.wait_for_function("window.__gs.last && window.__gs.last.vehicles.length === 2", timeout=20_000)
            own_has_token = own.evaluate("window.__gs.hasToken")
            cookies = [c["name"] for c in ctx.cookies()]
            evil = ctx.new_page()
            evil.goto(f"http://127.0.0.1:{EVIL_PORT}/index.html")
            evil.wait_for_function("window.results && window.results.done === true", timeout=20_000)
            results = evil.evaluate("window.results")
            time.sleep(1.0)
        finally:
            ctx.close()
    assert dash.state.commands[n0:] == [], f"a cross-origin page commanded the vehicles: {dash.state.commands[n0:]}"
    assert not str(results["ws"]).startswith("leaked"), results
    assert results["json"] == "blocked", results
    # the operator's tab held the token and the cookie went along with the form: not enough
    assert own_has_token is True and dash.p.web.cookie_name in cookies, (own_has_token, cookies)
    refused = dash.p.web.refused
    assert refused.get("cross-origin command", 0) >= 2, refused      # the simple fetch and the form did arrive
    assert refused.get("cross-origin WebSocket", 0) >= 1, refused


def test_dashboard_page_with_token_commands(dash, tmp_path):
    from playwright.sync_api import sync_playwright
    n0 = len(dash.state.commands)
    assert "?token=" in dash.url, "no command token in the dashboard URL"
    assert f"?token={dash.p.web.token}" in dash.url
    with sync_playwright() as pw:
        ctx = _browser(pw, tmp_path)
        try:
            page = ctx.new_page()
            page.goto(dash.url)
            page.wait_for_function("window.__gs.last && window.__gs.last.vehicles.length === 2", timeout=20_000)
            assert "token" not in page.url, "the token stays in the address bar"
            page.wait_for_selector("#btn-hold-all:not([disabled])", timeout=5_000)
            page.click("#btn-hold-all")
            page.wait_for_selector("#confirm:not(.hidden)", timeout=5_000)
            page.click("#confirm-yes")
            page.wait_for_function("window.__gs.commandsSent.length === 1", timeout=10_000)
            sent = page.evaluate("window.__gs.commandsSent[0]")
            # a reload without ?token= still works: the HttpOnly cookie of the first load
            page.goto(dash.p.web.base_url)
            page.wait_for_function("window.__gs.last !== null", timeout=10_000)
            assert page.evaluate("window.__gs.hasToken") is True
        finally:
            ctx.close()
    assert sent["res"]["ok"] is True, sent
    new = dash.state.commands[n0:]
    assert sorted((c["action"], c["sysid"]) for c in new) == [("hold", 1), ("hold", 2)], new


def test_command_without_token_is_refused(dash, tmp_path):
    from playwright.sync_api import sync_playwright
    web = dash.p.web
    n0 = len(dash.state.commands)
    body = json.dumps({"action": "land", "sysid": 0}).encode()
    js = {"Content-Type": "application/json"}
    origin = f"http://127.0.0.1:{HTTP_PORT}"
    assert _post("/api/command", body, js)[0] == 403
    assert _post("/api/command", body, {**js, "X-D2OC-Token": "x" * 43})[0] == 403
    assert _post("/api/command", body, {**js, "X-D2OC-Token": web.token, "Origin": "http://evil.example"})[0] == 403
    assert _post("/api/command", body, {**js, "X-D2OC-Token": web.token, "Origin": "null"})[0] == 403
    # DNS rebinding: a foreign name that resolves to 127.0.0.1 -> the Host header gives it away
    assert _post("/api/command", body, {**js, "X-D2OC-Token": web.token, "Host": f"evil.example:{HTTP_PORT}"})[0] == 403
    with pytest.raises(urllib.error.HTTPError) as exc:
        urllib.request.urlopen(urllib.request.Request(f"{origin}/api/state", headers={"Host": f"evil.example:{HTTP_PORT}"}),
                               timeout=5)
    assert exc.value.code == 403
    # the page without the token is read-only and does not carry it; a wrong ?token= is refused
    with urllib.request.urlopen(f"{origin}/", timeout=5) as r:
        page = r.read().decode()
        assert r.headers["X-Frame-Options"] == "DENY"
    assert web.token not in page and 'name="d2oc-token" content=""' in page
    with pytest.raises(urllib.error.HTTPError) as exc:
        urllib.request.urlopen(f"{origin}/?token=wrong", timeout=5)
    assert exc.value.code == 403
    # the browser without the token: buttons disabled, a direct POST gets 403
    with sync_playwright() as pw:
        ctx = _browser(pw, tmp_path)
        try:
            page = ctx.new_page()
            page.goto(web.base_url)
            page.wait_for_function("window.__gs.last && window.__gs.last.vehicles.length === 2", timeout=20_000)
            assert page.is_disabled("#btn-land-all") and page.is_visible("#readonly")
            status = page.evaluate("""fetch('/api/command', {method: 'POST', headers: {'Content-Type': 'application/json'},
                                      body: JSON.stringify({action: 'land', sysid: 0})}).then(r => r.status)""")
        finally:
            ctx.close()
    assert status == 403
    time.sleep(0.5)
    assert dash.state.commands[n0:] == [], dash.state.commands[n0:]
