"""The server over real sockets: static files, path traversal, hardening, keys over a WebSocket.

Every wait is for a message or a state, bounded only by the hang guard
(:data:`viewer_helpers.HANG_GUARD_S`), never by a wall-clock deadline.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time

import pytest
from viewer_helpers import HANG_GUARD_S, ServerThread, connect, guarded
from websockets.exceptions import ConnectionClosed, InvalidStatus

from uavrl.viewer.protocol import WS_MAX_SIZE
from uavrl.viewer.session import PlaySession
from uavrl.viewer.webserver import STATIC_DIR, ServerHandle, resolve_static, start_server, three_dir


def raw_get(port: int, path: str, host: str = "127.0.0.1") -> tuple[int, bytes]:
    """Send ``GET path`` verbatim (no client-side normalisation of ``..``); status and body."""
    with socket.create_connection(("127.0.0.1", port), timeout=HANG_GUARD_S) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode())
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


@pytest.fixture(scope="module")
def session():
    return PlaySession(None, seed=5, options={"density": 20.0})


async def recv_until(ws, predicate, what: str) -> dict:
    """The first message (parsed) for which ``predicate`` holds."""

    async def receive() -> dict:
        while not predicate(msg := json.loads(await ws.recv())):
            pass
        return msg

    return await guarded(receive(), what)


async def recv_type(ws, kind: str) -> dict:
    return await recv_until(ws, lambda msg: msg["type"] == kind, f"a {kind!r} message")


def test_static_files_and_path_traversal(session):
    async def main():
        handle = await start_server(session, run_ticks=False)
        try:
            port = handle.port
            loop = asyncio.get_running_loop()

            def get(path, host="127.0.0.1"):
                return loop.run_in_executor(None, raw_get, port, path, host)

            status, body = await get("/")
            assert status == 200 and b"<canvas" in body
            status, body = await get("/viewer.js")
            assert status == 200 and b"three" in body
            if (three_dir() / "three.module.js").is_file():
                assert (await get("/vendor/three/three.module.js"))[0] == 200
            for path in (
                "/../../../../etc/passwd",
                "/..%2f..%2f..%2fetc%2fpasswd",
                "/%2e%2e/%2e%2e/etc/passwd",
                "/static/../server.py",
                "/../server.py",
                "/%2e%2e/server.py",
                "/..\\server.py",
                "/vendor/three/../../package.json",
                "/vendor/three/three.cjs",
                "/vendor/three/%2e%2e%2f%2e%2e%2fpackage.json",
                "/server.py",
                "/.gitignore",
                "/%00index.html",
                "/%ff",
                "/index.html/..",
                "/nope.html",
            ):
                status, _ = await get(path)
                assert status == 404, path
        finally:
            await handle.close()

    asyncio.run(main())


def test_resolve_static_stays_inside_its_folders():
    assert resolve_static("/") == STATIC_DIR / "index.html"
    assert resolve_static("/viewer.js?x=1") == STATIC_DIR / "viewer.js"
    assert resolve_static("/vendor/three/three.core.js") == three_dir() / "three.core.js"
    for bad in ("/../x", "/a/b", "//etc/passwd", "/vendor/three/x.js", "index.html"):
        assert resolve_static(bad) is None, bad


def test_malformed_messages_get_errors_and_the_server_keeps_running(session):
    async def main():
        handle = await start_server(session, run_ticks=True)
        try:
            async with connect(handle.ws_url) as ws:
                assert (await recv_type(ws, "hello"))["mode"] == "play"
                for raw, code in [
                    ("{{{", "bad_json"),
                    ('{"type": "selfdestruct"}', "unknown_type"),
                    ('{"type": "input", "held": ["warp"]}', "bad_field"),
                    ("x" * 5000, "too_large"),
                    (b"\x00\x01", "binary"),
                ]:
                    await ws.send(raw)
                    assert (await recv_type(ws, "error"))["code"] == code
                await ws.send('{"type": "ping", "t": 1}')
                assert (await recv_type(ws, "pong"))["t"] == 1
            # A frame above the hard limit closes only that connection (1009).
            async with connect(handle.ws_url, max_size=None) as ws:
                await recv_type(ws, "hello")
                await ws.send("y" * (WS_MAX_SIZE + 1))
                with pytest.raises(ConnectionClosed) as info:
                    await recv_until(ws, lambda msg: False, "the connection closing")
                assert info.value.rcvd.code == 1009
            ticks = handle.ticks
            async with connect(handle.ws_url) as ws:  # still serving, still simulating
                await recv_type(ws, "frame")
                await recv_type(ws, "frame")
            assert handle.ticks > ticks and handle.tick_errors == 0
            assert handle.rejected >= 5
        finally:
            await handle.close()

    asyncio.run(main())


def test_cross_origin_pages_cannot_connect(session):
    async def main():
        handle = await start_server(session, run_ticks=False)
        try:
            with pytest.raises(InvalidStatus) as info:
                async with connect(handle.ws_url, origin="http://evil.example"):
                    pass
            assert info.value.response.status_code == 403
            origin = f"http://127.0.0.1:{handle.port}"
            async with connect(handle.ws_url, origin=origin) as ws:
                await recv_type(ws, "hello")
        finally:
            await handle.close()

    asyncio.run(main())


@pytest.mark.parametrize(("keys", "axis", "sign"), [(["right"], 1, 1), (["up"], 2, -1)])
def test_key_over_websocket_applies_within_one_agent_step(keys, axis, sign):
    async def main():
        handle = await start_server(PlaySession("baseline", seed=7, options={"density": 40.0}))
        try:
            async with connect(handle.ws_url) as ws:
                await recv_type(ws, "frame")
                await ws.send(json.dumps({"type": "input", "held": keys, "seq": 41}))
                frame = await recv_until(
                    ws,
                    lambda msg: msg["type"] == "frame" and msg["input_seq"] >= 41,
                    "the frame of the step that applied the input",
                )
                entry = handle.session.input.log[-1]
                assert entry["seq"] == 41 and entry["steps"] == 1
                assert frame["control"] == "human"
                assert sign * frame["command"][axis] > 0
                assert frame["keys"] == keys
        finally:
            await handle.close()

    asyncio.run(main())


class _SlowSession:
    """A play session stand-in ticking at 1 Hz whose tick only counts."""

    rate_hz = 1.0
    message_types = "play"

    def __init__(self) -> None:
        self.ticks = 0

    def greeting(self):
        return []

    def handle(self, message, now=None):
        return []

    def tick(self):
        self.ticks += 1
        return []


def test_an_input_runs_the_upcoming_tick_at_once_in_its_slot():
    """An input wakes the tick loop for the upcoming slot (the slot minutes away here: without
    the wake-up this test would wait that long, the hang guard); a slot already taken by an
    early tick is not taken twice: the loop first waits until that slot's own period begins.
    Only lower bounds on the clock are asserted: a busy machine may wake the loop late."""

    async def main():
        handle = ServerHandle(_SlowSession(), "127.0.0.1")
        loop = asyncio.get_running_loop()
        start = loop.time()
        slot = start + HANG_GUARD_S
        waiting = asyncio.create_task(handle._wait_for_slot(slot, period=2 * HANG_GUARD_S))
        await asyncio.sleep(0)  # the wait has begun
        handle._input.set()
        assert await waiting  # woken by the input, not timed out
        assert loop.time() < slot
        # The previous tick ran early (the slot is more than a period away): an input that is
        # already pending acts only once the slot's period begins, 0.2 s from now (or at the
        # slot, not early, when the loop wakes only after it).
        start = loop.time()
        waiting = asyncio.create_task(handle._wait_for_slot(start + 0.3, period=0.1))
        await asyncio.sleep(0)
        handle._input.set()
        early = await waiting
        woke = loop.time()
        assert woke >= start + 0.2
        assert early or woke >= start + 0.3
        # No input: the slot's time comes and the wait ends without an early tick.
        slot = loop.time() + 0.05
        assert not await handle._wait_for_slot(slot, period=1.0)
        assert loop.time() >= slot

    asyncio.run(main())


def test_a_tick_loop_that_runs_behind_still_serves_messages():
    """A session whose every tick takes longer than its period (a machine too busy for the
    rate): the loop yields between ticks, so pings are answered while it runs behind, and it
    keeps ticking between them; counted in ticks, not seconds. The server runs on its own
    thread so that a loop that never yields fails this test (hang guard) instead of hanging it."""

    class _BehindSession(_SlowSession):
        rate_hz = 1000.0  # 1 ms period; each tick below takes 2 ms

        def __init__(self) -> None:
            super().__init__()
            self.handled = []

        def handle(self, message, now=None):
            self.handled.append((message["type"], self.ticks))
            return [{"type": "pong", "t": message.get("t")}] if message["type"] == "ping" else []

        def tick(self):
            # Blocks the event loop for 2 ms as a torch step does, releasing the GIL as torch
            # does: a pure-Python busy loop would also starve this test's client thread of the
            # GIL (one process), which a browser in its own process never is.
            time.sleep(0.002)
            return super().tick()

    session = _BehindSession()
    server = ServerThread(session)
    try:

        async def client():
            async with connect(server.handle.ws_url) as ws:
                for t in range(5):
                    await ws.send(json.dumps({"type": "ping", "t": t}))
                    assert (await recv_type(ws, "pong"))["t"] == t

        asyncio.run(guarded(client(), "the client's pings"))
        assert [kind for kind, _ in session.handled] == ["ping"] * 5
        handle = server.handle
        assert server.call(lambda: handle.ticks == session.ticks > 0 and handle.early_ticks == 0)
        ticks_seen = [tick for _, tick in session.handled]
        assert all(a < b for a, b in zip(ticks_seen, ticks_seen[1:], strict=False))
        before = server.call(lambda: handle.ticks)
        assert server.wait_ticks(3) >= before + 3
    finally:
        server.stop()
