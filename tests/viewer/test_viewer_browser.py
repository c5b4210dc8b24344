"""The page in a real browser: headless Debian chromium driven by Playwright.

Skipped (with the reason) only when chromium or the ``playwright`` package is missing; install
them with ``apt-get install -y chromium`` and ``pip install playwright`` (no ``playwright
install``: the system chromium is used through ``executable_path``).
"""

from __future__ import annotations

import io
import os
import shutil
import time

import numpy as np
import pytest

CHROMIUM = os.environ.get("UAVRL_CHROMIUM", "/usr/bin/chromium")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

if not (os.path.isfile(CHROMIUM) or shutil.which(CHROMIUM)):
    pytest.skip(
        f"chromium not found at {CHROMIUM} (apt-get install chromium)", allow_module_level=True
    )
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is missing (pip install playwright)"
)

from PIL import Image  # noqa: E402
from viewer_helpers import ServerThread  # noqa: E402

from uavrl.viewer.recording import Recorder, load_recording  # noqa: E402
from uavrl.viewer.session import PlaySession, ReplaySession  # noqa: E402


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def play_server():
    server = ServerThread(PlaySession("baseline", density=80.0, seed=21))
    yield server
    server.stop()


def open_page(browser, url):
    page = browser.new_page(viewport={"width": 800, "height": 500})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("window.uavrl && window.uavrl.frames > 5 && window.uavrl.scenes > 0")
    return page, errors


def test_page_loads_and_canvas_is_not_blank(browser, play_server):
    page, errors = open_page(browser, play_server.handle.url)
    try:
        assert page.title() == "uavrl viewer"
        assert page.evaluate("window.uavrl.mode") == "play"
        page.wait_for_function("window.uavrl.renderFps > 0 || window.uavrl.frames > 20")
        time.sleep(0.3)
        shot = Image.open(io.BytesIO(page.locator("#view").screenshot())).convert("L")
        pixels = np.asarray(shot, dtype=np.float64)
        # A blank canvas has one colour; the city has sky, ground, buildings, drone and rays.
        assert pixels.std() > 10.0, pixels.std()
        assert len(np.unique(pixels)) > 20
        assert "control" in page.inner_text("#hud")
        assert errors == []
    finally:
        page.close()


@pytest.mark.parametrize(
    ("key", "axis", "sign"), [("KeyD", 1, 1), ("KeyW", 0, 1), ("ArrowUp", 2, -1)]
)
def test_key_press_changes_commanded_velocity_within_one_step(
    browser, play_server, key, axis, sign
):
    page, errors = open_page(browser, play_server.handle.url)
    session = play_server.handle.session
    try:
        play_server.call(session.release)
        before = play_server.call(lambda: len(session.input.log))
        page.keyboard.down(key)
        deadline = time.monotonic() + 5
        while play_server.call(lambda: len(session.input.log)) == before:
            assert time.monotonic() < deadline, "the key never reached the server"
            time.sleep(0.01)
        entry, frame = play_server.call(lambda: (session.input.log[-1], session.last_frame))
        assert entry["steps"] == 1  # applied by the first agent step after it arrived
        assert frame["control"] == "human"
        assert sign * frame["command_velocity"][axis] > 0
        page.wait_for_function("window.uavrl.latencies.length > 0")
    finally:
        page.keyboard.up(key)
        page.close()
    assert errors == []


@pytest.fixture(scope="module")
def replay_server(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "r.gz"
    session = PlaySession("baseline", density=50.0, seed=22)
    recorder = Recorder(session, path)
    for _ in range(90):
        session.tick()
    session.recorder = None
    recorder.close()
    rec = load_recording(path)
    server = ServerThread(ReplaySession(rec))
    yield server, rec
    server.stop()


def test_replay_pause_and_seek(browser, replay_server):
    server, rec = replay_server
    page, errors = open_page(browser, server.handle.url)
    try:
        assert page.evaluate("window.uavrl.mode") == "replay"
        assert page.locator("#replay").is_visible()
        page.keyboard.press("KeyP")  # pause
        page.wait_for_function("window.uavrl.replay && !window.uavrl.replay.playing")
        page.locator("#seek").fill("57")
        page.wait_for_function("window.uavrl.lastFrame.replay.index === 57")
        position = page.evaluate("window.uavrl.lastFrame.drone_position")
        assert position == rec.frames[57]["drone_position"]
        assert page.inner_text("#position") == f"58 / {len(rec.frames)}"
        time.sleep(0.3)  # paused: stays there
        assert page.evaluate("window.uavrl.lastFrame.replay.index") == 57
        page.locator("#playpause").click()
        page.wait_for_function("window.uavrl.lastFrame.replay.index > 57")
    finally:
        page.close()
    assert errors == []


# ---------------------------------------------------------------- the other tasks
TASK_PAGES = {
    # task: (policy, HUD word, key, command axis, sign of the blended command there)
    "attitude-tracking": ("pid", "airspeed", "ArrowUp", 0, -1),  # pitch up: elevator < 0
    "iot-collection": ("planner", "data collected", "ArrowRight", 1, 1),  # turn right
}


@pytest.fixture(scope="module", params=sorted(TASK_PAGES))
def task_server(request):
    server = ServerThread(PlaySession(TASK_PAGES[request.param][0], seed=23, task=request.param))
    yield request.param, server
    server.stop()


def canvas_pixels(page) -> np.ndarray:
    shot = Image.open(io.BytesIO(page.locator("#view").screenshot())).convert("L")
    return np.asarray(shot, dtype=np.float64)


def test_task_page_draws_its_scene_and_takes_its_keys(browser, task_server):
    task, server = task_server
    _, word, key, axis, sign = TASK_PAGES[task]
    session = server.handle.session
    page, errors = open_page(browser, server.handle.url)
    try:
        assert page.evaluate("window.uavrl.view") == session.task.env_id
        time.sleep(0.3)
        pixels = canvas_pixels(page)
        # Not blank: sky, ground grid, the vehicle, trails, devices.
        assert pixels.std() > 10.0, pixels.std()
        assert len(np.unique(pixels)) > 20
        assert word in page.inner_text("#hud")
        before = server.call(lambda: len(session.input.log))
        page.keyboard.down(key)
        page.wait_for_function("window.uavrl.lastFrame.control === 'human'")
        frame = server.call(lambda: session.last_frame)
        assert frame["control"] == "human" and sign * frame["command"][axis] > 0
        assert server.call(lambda: len(session.input.log)) > before
        assert errors == []
    finally:
        page.keyboard.up(key)
        server.call(session.release)
        page.close()
