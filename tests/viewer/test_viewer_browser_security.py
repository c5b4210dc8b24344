"""The page's security in a real browser (headless Debian chromium through Playwright): a
hostile recording runs no script in the viewer's origin, and a page of another origin cannot
open the viewer's socket (so cannot fly or pause the vehicle), on loopback and with
``--host 0.0.0.0``.

Skipped like ``test_viewer_browser.py`` when chromium or playwright is missing. Every wait is
for a condition in the page or on the server, bounded only by the hang guard.
"""

from __future__ import annotations

import functools
import gzip
import http.server
import json
import threading
import urllib.parse

import pytest
from test_viewer_browser import CHROMIUM, FLAGS, open_page, sync_api
from viewer_helpers import HANG_GUARD_S, ServerThread, wait_in_page

from uavrl.viewer.recording import Recorder, load_recording
from uavrl.viewer.session import PlaySession, ReplaySession

HOSTILE = '<img src=x onerror="window.pwned=(window.pwned||0)+1;alert(1)">'


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=FLAGS, timeout=HANG_GUARD_S * 1000
        )
        yield b
        b.close()


@pytest.fixture(scope="module")
def hostile_replay(tmp_path_factory):
    """A real recording whose header (policy) and frames (outcome, control) hold HTML."""
    folder = tmp_path_factory.mktemp("hostile")
    session = PlaySession(None, seed=31, options={"density": 20.0})
    recorder = Recorder(session, folder / "clean.uavrl.gz")
    for _ in range(30):
        session.tick()
    session.recorder = None
    clean = load_recording(recorder.close())
    path = folder / "hostile.uavrl.gz"
    with gzip.open(path, "wt", encoding="utf-8") as f:
        f.write(json.dumps({**clean.header, "policy": HOSTILE}) + "\n")
        for episode, scene in clean.scenes.items():
            f.write(json.dumps({"kind": "scene", "episode": episode, "scene": scene}) + "\n")
        for frame in clean.frames:
            hostile = {**frame, "outcome": HOSTILE, "control": f'"><b>{HOSTILE}</b>'}
            f.write(json.dumps({"kind": "frame", **hostile}) + "\n")
    server = ServerThread(ReplaySession(load_recording(path)))
    yield server
    server.stop()


BLOCKED = """([trigger, guardMs]) => new Promise((resolve, reject) => {
  const guard = setTimeout(() => reject(new Error("hung: no CSP violation")), guardMs);
  document.addEventListener("securitypolicyviolation", (e) => {
    clearTimeout(guard);
    resolve(e.violatedDirective);
  }, { once: true });
  if (trigger.html) document.body.insertAdjacentHTML("beforeend", trigger.html);
  if (trigger.script) {
    const s = document.createElement("script");
    s.textContent = trigger.script;
    document.body.append(s);
  }
})"""
"""Insert HTML (what ``innerHTML`` did) or a script element into the page and resolve with the
CSP directive that blocked its script: the second line of defence, should server text ever
be parsed as HTML (hang-guarded)."""


def blocked_by(page, **trigger) -> str:
    return page.evaluate(BLOCKED, [trigger, HANG_GUARD_S * 1000])


def test_a_hostile_recording_runs_no_script(browser, hostile_replay):
    page, errors = open_page(browser, hostile_replay.handle.url)
    dialogs = []
    page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
    try:
        wait_in_page(page, "window.uavrl.frames > 10")
        wait_in_page(page, "document.getElementById('hud').textContent.includes('onerror')")
        hud = page.inner_text("#hud")
        assert HOSTILE in hud  # shown as text, literally
        assert page.locator("img").count() == 0 and page.locator("#hud b").count() == 0
        assert page.evaluate("window.pwned === undefined")
        assert errors == []  # and no CSP violation: nothing even tried to run
        # Were the text ever parsed as HTML, the CSP would still refuse its handler and a
        # script element (the page allows only its own script files).
        handler = blocked_by(page, html=HOSTILE.replace("src=x", 'src="data:,"'))
        assert handler.startswith("script-src"), handler
        element = blocked_by(page, script="window.pwned = 8")
        assert element.startswith("script-src"), element
        assert page.evaluate("window.pwned === undefined") and dialogs == []
    finally:
        page.close()


# ---------------------------------------------------------------- another origin
ATTACK_HTML = b"""<!doctype html><html><head><title>attack</title></head>
<body><script src="attack.js"></script></body></html>
"""
ATTACK_JS = b"""// Opens the socket named in the URL fragment and, if it opens, pauses and steers.
window.result = { opened: false, closed: false, messages: 0 };
const ws = new WebSocket(decodeURIComponent(location.hash.slice(1)));
ws.onopen = () => {
  window.result.opened = true;
  ws.send(JSON.stringify({ type: "pause", paused: true }));
  ws.send(JSON.stringify({ type: "input", held: ["up"], seq: 1 }));
};
ws.onmessage = () => { window.result.messages += 1; };
ws.onclose = (e) => { window.result.closed = true; window.result.code = e.code; };
"""


@pytest.fixture(scope="module")
def attacker(tmp_path_factory):
    """A second local web server, on another port: the origin of a site the user visits."""
    folder = tmp_path_factory.mktemp("attacker")
    (folder / "attack.html").write_bytes(ATTACK_HTML)
    (folder / "attack.js").write_bytes(ATTACK_JS)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(folder))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/attack.html"
    httpd.shutdown()
    thread.join(HANG_GUARD_S)


@pytest.fixture(scope="module", params=["127.0.0.1", "0.0.0.0"])
def victim(request):
    server = ServerThread(PlaySession(None, seed=32, options={"density": 20.0}), host=request.param)
    yield server
    server.stop()


def attack(browser, attacker, ws_url: str) -> dict:
    page = browser.new_page()
    page.set_default_timeout(HANG_GUARD_S * 1000)
    try:
        page.goto(f"{attacker}#{urllib.parse.quote(ws_url, safe='')}")
        wait_in_page(page, "window.result && window.result.closed")
        return page.evaluate("window.result")
    finally:
        page.close()


def test_a_page_of_another_origin_cannot_drive_the_vehicle(browser, attacker, victim):
    handle = victim.handle
    session = handle.session
    local = f"ws://127.0.0.1:{handle.port}/ws"
    targets = [local]
    if handle.token:  # off loopback: even a page that knows the token is refused
        targets.append(f"{local}?token={handle.token}")
    for target in targets:
        refused = victim.call(lambda: handle.refused)
        result = attack(browser, attacker, target)
        assert result["opened"] is False and result["messages"] == 0, (target, result)
        assert victim.call(lambda: handle.refused) > refused  # the handshake was refused
    assert victim.call(lambda: (session.paused, session.input.seq)) == (False, -1)
    # The viewer's own page still works (with its token, off loopback).
    page_url = handle.url.replace("0.0.0.0", "127.0.0.1")
    page, errors = open_page(browser, page_url)
    try:
        assert page.evaluate("window.uavrl.connected") and errors == []
    finally:
        page.close()
    if handle.token:  # and without the token the page itself is refused
        page = browser.new_page()
        try:
            response = page.goto(f"http://127.0.0.1:{handle.port}/")
            assert response.status == 403
        finally:
            page.close()
