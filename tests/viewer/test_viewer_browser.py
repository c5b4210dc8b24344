"""The page in a real browser: headless Debian chromium driven by Playwright.

Skipped (with the reason) only when chromium or the ``playwright`` package is missing; install
them with ``apt-get install -y chromium`` and ``pip install playwright`` (no ``playwright
install``: the system chromium is used through ``executable_path``).

Nothing here waits on the wall clock: each wait is for a condition in the page
(:func:`viewer_helpers.wait_in_page`: Playwright's ``wait_for_function`` needs ``eval``, which
the page's Content-Security-Policy forbids) or on the server (a tick it counted, a state it
reached), bounded only by the hang guard (:data:`viewer_helpers.HANG_GUARD_S`), so a busy
machine makes the tests slower, never wrong.
"""

from __future__ import annotations

import io
import os
import shutil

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
from viewer_helpers import HANG_GUARD_S, ServerThread, wait_in_page  # noqa: E402

from uavrl.viewer.recording import Recorder, load_recording  # noqa: E402
from uavrl.viewer.session import PlaySession, ReplaySession  # noqa: E402


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=FLAGS, timeout=HANG_GUARD_S * 1000
        )
        yield b
        b.close()


@pytest.fixture(scope="module")
def play_server():
    server = ServerThread(PlaySession("baseline", seed=21, options={"density": 80.0}))
    yield server
    server.stop()


REPORT_CSP_VIOLATIONS = """
document.addEventListener("securitypolicyviolation", (e) => {
  setTimeout(() => { throw new Error(`CSP violation: ${e.violatedDirective} ${e.blockedURI}`); });
});
"""
"""Init script: anything the page's Content-Security-Policy blocks becomes a page error (so
each test's ``errors == []`` also says the page works under its CSP)."""


def open_page(browser, url):
    page = browser.new_page(viewport={"width": 800, "height": 500})
    page.set_default_timeout(HANG_GUARD_S * 1000)  # every wait below: a hang guard only
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.add_init_script(REPORT_CSP_VIOLATIONS)
    page.goto(url)
    wait_in_page(page, "window.uavrl && window.uavrl.frames > 5 && window.uavrl.scenes > 0")
    return page, errors


def wait_for_renders(page, count: int = 10) -> None:
    """Until the page has drawn ``count`` more times (the camera has settled on the scene)."""
    renders = page.evaluate("window.uavrl.renders")
    wait_in_page(page, f"window.uavrl.renders >= {renders + count}")


def test_page_loads_and_canvas_is_not_blank(browser, play_server):
    page, errors = open_page(browser, play_server.handle.url)
    try:
        assert page.title() == "uavrl viewer"
        assert page.evaluate("window.uavrl.mode") == "play"
        wait_for_renders(page)
        shot = Image.open(io.BytesIO(page.locator("#view").screenshot())).convert("L")
        pixels = np.asarray(shot, dtype=np.float64)
        # A blank canvas has one colour; the city has sky, ground, buildings, drone and rays.
        assert pixels.std() > 10.0, pixels.std()
        assert len(np.unique(pixels)) > 20
        assert "control" in page.inner_text("#hud")
        assert errors == []
    finally:
        page.close()


RECORD_HUMAN_FRAMES = """() => {
  const s = window.uavrl;
  let last = s.lastFrame;
  s.humanFrames = [];
  Object.defineProperty(s, "lastFrame", {
    configurable: true,
    get: () => last,
    set: (f) => {
      last = f;
      if (f && f.control === "human") s.humanFrames.push([f.episode, f.step]);
    },
  });
}"""
"""Page instrumentation: ``window.uavrl.humanFrames`` lists ``[episode, step]`` of every frame
received under human control from now on (a record: polling ``lastFrame`` could miss one)."""


def wait_for_page_frame(page, frame) -> None:
    """Until the page has received ``frame`` (a server frame under human control)."""
    e, k = frame["episode"], frame["step"]
    wait_in_page(page, f"window.uavrl.humanFrames.some(([e, k]) => e === {e} && k === {k})")


def press_until_applied(page, server, key: str, attempts: int = 5):
    """Hold ``key`` in the page until a server step applies it; return that step's input-log
    entry and frame (read right after that tick). An attempt whose step ended the episode
    (the new episode starts under agent control, so that frame cannot show the takeover) is
    released and pressed again: at most ``attempts`` presses, whatever the machine's speed."""
    session = server.handle.session
    for _ in range(attempts):
        server.call(session.release)
        before = server.call(lambda: len(session.input.log))
        page.evaluate(RECORD_HUMAN_FRAMES)
        watching = server.watch(
            lambda before=before: (
                (session.input.log[before], session.last_frame)
                if len(session.input.log) > before
                else None
            ),
            f"{key} reaching the server",
        )
        page.keyboard.down(key)
        entry, frame = watching.result()
        if frame["step"] > 0:  # the applying step did not end the episode
            return entry, frame
        release_key(page, server, key, entry)
    raise AssertionError(f"every one of {attempts} presses of {key} coincided with an episode end")


def release_key(page, server, key: str, entry: dict) -> None:
    """Key up, and wait until a server step has applied it (the page's next input message
    after the key-down of ``entry``), so that nothing of this press is left in flight."""
    t = server.handle.session.input
    page.keyboard.up(key)
    server.wait_until(lambda: t.applied_seq > entry["seq"], "the key-up reaching the server")


@pytest.mark.parametrize(
    ("key", "axis", "sign"), [("KeyD", 1, 1), ("KeyW", 0, 1), ("ArrowUp", 2, -1)]
)
def test_key_press_changes_commanded_velocity_within_one_step(
    browser, play_server, key, axis, sign
):
    page, errors = open_page(browser, play_server.handle.url)
    try:
        entry, frame = press_until_applied(page, play_server, key)
        assert entry["steps"] == 1  # applied by the first agent step after it arrived
        assert frame["control"] == "human"
        assert sign * frame["command_velocity"][axis] > 0
        wait_in_page(page, "window.uavrl.latencies.length > 0")
        wait_for_page_frame(page, frame)  # the page got that very frame
        release_key(page, play_server, key, entry)
    finally:
        page.keyboard.up(key)
        page.close()
    assert errors == []


@pytest.fixture(scope="module")
def replay_server(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "r.gz"
    session = PlaySession("baseline", seed=22, options={"density": 50.0})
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
    session = server.handle.session
    page, errors = open_page(browser, server.handle.url)
    try:
        assert page.evaluate("window.uavrl.mode") == "replay"
        assert page.locator("#replay").is_visible()
        page.keyboard.press("KeyP")  # pause
        wait_in_page(page, "window.uavrl.replay && !window.uavrl.replay.playing")
        page.locator("#seek").fill("57")
        wait_in_page(page, "window.uavrl.lastFrame.replay.index === 57")
        position = page.evaluate("window.uavrl.lastFrame.drone_position")
        assert position == rec.frames[57]["drone_position"]
        assert page.inner_text("#position") == f"58 / {len(rec.frames)}"
        # Paused: it stays there over the next 10 server ticks, on the server and in the page
        # (each paused tick resends the frame: the page gets at least 10 more).
        frames = page.evaluate("window.uavrl.frames")
        server.wait_ticks(10)
        assert server.call(lambda: (session.index, session.playing)) == (57, False)
        wait_in_page(page, f"window.uavrl.frames >= {frames + 10}")
        assert page.evaluate("window.uavrl.lastFrame.replay.index") == 57
        page.locator("#playpause").click()
        wait_in_page(page, "window.uavrl.lastFrame.replay.index > 57")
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
        wait_for_renders(page)
        pixels = canvas_pixels(page)
        # Not blank: sky, ground grid, the vehicle, trails, devices.
        assert pixels.std() > 10.0, pixels.std()
        assert len(np.unique(pixels)) > 20
        assert word in page.inner_text("#hud")
        entry, frame = press_until_applied(page, server, key)
        assert entry["steps"] == 1
        assert frame["control"] == "human" and sign * frame["command"][axis] > 0
        wait_for_page_frame(page, frame)  # the page got that very frame
        release_key(page, server, key, entry)
        assert errors == []
    finally:
        page.keyboard.up(key)
        server.call(session.release)
        page.close()


# ---------------------------------------------------------------- runway landing
@pytest.fixture(scope="module")
def runway_server():
    # 2 RK4 steps per agent step instead of 10: the page is under test, not the flight
    options = {"case": 1, "physics_hz": 20.0}
    server = ServerThread(PlaySession("autoland", seed=24, task="runway-landing", options=options))
    yield server
    server.stop()


INSET = """() => {
  const c = document.getElementById("camera");
  const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  const grey = [];
  for (let i = 0; i < d.length; i += 4) grey.push(d[i]);
  return { camera: window.uavrl.lastFrame.camera, width: c.width, height: c.height, grey };
}"""
"""The inset canvas's pixels and the frame they were drawn from (one turn of the page: the
inset is redrawn as each frame arrives)."""


def test_runway_page_draws_the_landing_and_its_camera_inset(browser, runway_server):
    from uavrl.viewer.tasks import RunwayLandingTask

    server = runway_server
    session = server.handle.session
    page, errors = open_page(browser, server.handle.url)
    try:
        assert page.evaluate("window.uavrl.view") == "uavrl/RunwayLanding-v0"
        wait_in_page(page, "window.uavrl.inset && window.uavrl.inset.draws > 2")
        wait_for_renders(page)
        pixels = canvas_pixels(page)
        # Not blank: sky, grass grid, the runway and its markings, the aircraft, the trail.
        assert pixels.std() > 10.0, pixels.std()
        assert len(np.unique(pixels)) > 20
        assert "sink rate" in page.inner_text("#hud")
        # The inset: shown, scaled up (nearest-neighbour), not blank ...
        inset = page.locator("#camera")
        assert inset.is_visible()
        box = inset.bounding_box()
        assert box["width"] >= 2 * 64 and box["height"] >= 2 * 64
        shot = Image.open(io.BytesIO(inset.screenshot())).convert("L")
        inset_pixels = np.asarray(shot, dtype=np.float64)
        assert inset_pixels.std() > 10.0 and len(np.unique(inset_pixels)) > 10
        # ... and pixel for pixel the frame's camera image, row 0 at the top.
        drawn = page.evaluate(INSET)
        assert (drawn["height"], drawn["width"]) == (64, 64)
        expected = RunwayLandingTask.decode_frame(drawn["camera"], 64, 64)
        np.testing.assert_array_equal(np.array(drawn["grey"]).reshape(64, 64), expected)
        # A key: pitch up is a negative elevator, applied by the first step after it arrived.
        entry, frame = press_until_applied(page, server, "ArrowUp")
        assert entry["steps"] == 1
        assert frame["control"] == "human" and frame["command"][0] < 0
        assert frame["command"][3] == frame["agent_action"][3]  # the throttle: the agent's
        wait_for_page_frame(page, frame)  # the page got that very frame
        release_key(page, server, "ArrowUp", entry)
        assert errors == []
    finally:
        page.keyboard.up("ArrowUp")
        server.call(session.release)
        page.close()
