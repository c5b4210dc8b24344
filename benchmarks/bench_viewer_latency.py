"""Measure the browser viewer end to end: streaming frame rate and key-to-effect latency.

``.venv/bin/python benchmarks/bench_viewer_latency.py [--policy baseline] [--seconds 10]
[--presses 20] [--viewport 960x600]`` (from the repository root) starts ``serve_play`` in its
own process (as ``uavrl play`` runs), opens the page in headless chromium (Playwright,
``/usr/bin/chromium``), and prints as JSON (it writes nothing to RESULTS.md; docs/viewer.md,
"Measured latency and frame rate", records the numbers):

* ``frames_per_s``: frame messages the page received per second while the sim runs in real
  time, and ``sim_steps_per_s``: distinct agent steps among them (the server's tick rate);
* ``render_fps``: frames the page drew per second (software WebGL in headless chromium), and
  ``pixel_ratio``: the drawing-buffer scale the page settled at (it steps down while renders
  fall behind the stream);
* ``key_to_apply_ms``: key event in the page (``Date.now()``) to the server step applying it
  (same host, same clock);
* ``key_to_frame_ms``: key event to the arrival of the first frame computed with it (what a
  person sees, less drawing it: the step, the trip back and any wait in the page queue).
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time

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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


WAIT_GUARD_S = 60.0
"""A wait in the page that stays false this long fails the run (a dead server, a broken page)."""


def wait_in_page(page, condition: str):
    """Until the JavaScript expression ``condition`` is truthy in ``page``; returns its value.

    Not Playwright's ``wait_for_function``: it compiles its predicate with ``eval`` in the
    page, which the viewer's Content-Security-Policy (no ``unsafe-eval``) refuses. The page is
    measured under its real CSP (not ``bypass_csp``), so this sends the check as the source of
    a function (compiled through the debugger protocol, outside the page's CSP) that
    re-evaluates ``condition`` at every animation frame, as ``wait_for_function``'s default
    polling did (the approach of ``tests/viewer/viewer_helpers.wait_in_page``).
    """
    script = f"""() => new Promise((resolve, reject) => {{
      const guard = setTimeout(
        () => reject(new Error("hung: " + {json.dumps(condition)} + " stayed false")),
        {WAIT_GUARD_S * 1000:.0f});
      const check = () => {{
        let value;
        try {{ value = ({condition}); }} catch (err) {{ clearTimeout(guard); reject(err); return; }}
        if (value) {{ clearTimeout(guard); resolve(value); }} else requestAnimationFrame(check);
      }};
      check();
    }})"""
    return page.evaluate(script)


def _stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    ordered = sorted(values)
    pick = lambda q: ordered[min(len(ordered) - 1, int(q * len(ordered)))]  # noqa: E731
    return {
        "n": len(values),
        "median": round(pick(0.5), 1),
        "p90": round(pick(0.9), 1),
        "max": round(ordered[-1], 1),
    }


def measure(
    policy: str,
    density: float,
    seconds: float,
    presses: int,
    chromium: str,
    viewport: tuple[int, int] = (960, 600),
) -> dict:
    from playwright.sync_api import sync_playwright

    port = _free_port()
    code = (
        "from uavrl.viewer.server import serve_play;"
        f"serve_play({policy!r}, {port}, seed=0, options={{'density': {density!r}}})"
    )
    server = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()
        if "uavrl viewer" not in line:
            raise RuntimeError(f"server did not start: {line!r}")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, headless=True, args=FLAGS)
            page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            page.goto(f"http://127.0.0.1:{port}/")
            wait_in_page(page, "window.uavrl && window.uavrl.frames > 10")
            start = page.evaluate("[performance.now(), uavrl.frames]")
            renders = []
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                time.sleep(0.25)
                renders.append(page.evaluate("uavrl.renderFps"))
            end = page.evaluate("[performance.now(), uavrl.frames]")
            elapsed = (end[0] - start[0]) / 1000.0
            frames_per_s = (end[1] - start[1]) / elapsed
            sim_rate = None
            key_to_apply = []
            for i in range(presses):
                key = ("KeyW", "KeyD", "ArrowUp", "KeyS")[i % 4]
                page.keyboard.down(key)
                wait_in_page(
                    page,
                    "uavrl.lastFrame.input_seq >= 0 && uavrl.latencies.length >= " + str(2 * i + 1),
                )
                key_to_apply.append(page.evaluate("uavrl.lastFrame.input_latency_ms"))
                time.sleep(0.15)
                page.keyboard.up(key)
                wait_in_page(page, "uavrl.latencies.length >= " + str(2 * i + 2))
                key_to_apply.append(page.evaluate("uavrl.lastFrame.input_latency_ms"))
                time.sleep(0.1)
            key_to_frame = page.evaluate("uavrl.latencies")
            pixel_ratio = page.evaluate("uavrl.pixelRatio")
            # Server tick rate from the stream itself: steps advanced per second of server time.
            page.evaluate(
                "window.__s = [uavrl.lastFrame.server_time, uavrl.lastFrame.step,"
                " uavrl.lastFrame.episode]"
            )
            time.sleep(3.0)
            s0 = page.evaluate("window.__s")
            s1 = page.evaluate(
                "[uavrl.lastFrame.server_time, uavrl.lastFrame.step, uavrl.lastFrame.episode]"
            )
            if s0[2] == s1[2] and s1[0] > s0[0]:
                sim_rate = (s1[1] - s0[1]) / (s1[0] - s0[0])
            browser.close()
    finally:
        server.terminate()
        server.wait(10)
    return {
        "policy": policy,
        "density": density,
        "viewport": f"{viewport[0]}x{viewport[1]}",
        "frames_per_s": round(frames_per_s, 1),
        "sim_steps_per_s": None if sim_rate is None else round(sim_rate, 1),
        "render_fps_median": sorted(renders)[len(renders) // 2] if renders else None,
        "pixel_ratio": pixel_ratio,
        "key_to_apply_ms": _stats([v for v in key_to_apply if v is not None]),
        "key_to_frame_ms": _stats(key_to_frame),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="baseline")
    ap.add_argument("--density", type=float, default=80.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--presses", type=int, default=20)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--viewport", default="960x600", help="page size WxH in CSS pixels")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.viewport.lower().split("x"))
    result = measure(args.policy, args.density, args.seconds, args.presses, args.chromium, (w, h))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
