"""The server over real sockets: static files, path traversal, hardening, keys over a WebSocket."""

from __future__ import annotations

import asyncio
import json
import socket

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from uavrl.viewer.protocol import WS_MAX_SIZE
from uavrl.viewer.server import STATIC_DIR, resolve_static, start_server, three_dir
from uavrl.viewer.session import PlaySession


def raw_get(port: int, path: str, host: str = "127.0.0.1") -> tuple[int, bytes]:
    """Send ``GET path`` verbatim (no client-side normalisation of ``..``); status and body."""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode())
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


@pytest.fixture(scope="module")
def session():
    return PlaySession(None, density=20.0, seed=5)


async def recv_type(ws, kind: str, limit: int = 200) -> dict:
    for _ in range(limit):
        msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
        if msg["type"] == kind:
            return msg
    raise AssertionError(f"no {kind!r} message in {limit}")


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
                    for _ in range(500):
                        await asyncio.wait_for(ws.recv(), 5)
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
        handle = await start_server(PlaySession("baseline", density=40.0, seed=7))
        try:
            async with connect(handle.ws_url) as ws:
                await recv_type(ws, "frame")
                await ws.send(json.dumps({"type": "input", "held": keys, "seq": 41}))
                for _ in range(100):
                    frame = await recv_type(ws, "frame")
                    if frame["input_seq"] >= 41:
                        break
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
    """An input wakes the tick loop for the upcoming slot (1 Hz here: without the wake-up this
    test would wait a whole period); a slot already taken by an early tick is not taken twice:
    the loop first waits until that slot's own period begins."""
    from uavrl.viewer.server import ServerHandle

    async def main():
        handle = ServerHandle(_SlowSession(), "127.0.0.1")
        loop = asyncio.get_running_loop()
        start = loop.time()
        waiting = asyncio.create_task(handle._wait_for_slot(start + 30.0, period=60.0))
        await asyncio.sleep(0.01)
        handle._input.set()
        assert await waiting  # woken by the input, not timed out
        # The previous tick ran early (the slot is more than a period away): an input that is
        # already pending acts only once the slot's period begins, 0.2 s from now.
        start = loop.time()
        waiting = asyncio.create_task(handle._wait_for_slot(start + 0.3, period=0.1))
        await asyncio.sleep(0)
        handle._input.set()
        assert await waiting
        assert loop.time() >= start + 0.2
        # No input: the slot's time comes and the wait ends without an early tick.
        assert not await handle._wait_for_slot(loop.time() + 0.05, period=1.0)

    asyncio.run(main())
