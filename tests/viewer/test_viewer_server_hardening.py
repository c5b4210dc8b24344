"""The server against hostile or broken input: a frame that is not JSON, foreign or malformed
``Host`` and ``Origin`` headers, DNS rebinding, the token off loopback, the CSP header.

Every wait is for a message, a tick or a state, bounded only by the hang guard
(:data:`viewer_helpers.HANG_GUARD_S`), never by a wall-clock deadline.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket

import pytest
from viewer_helpers import HANG_GUARD_S, connect, guarded
from websockets.exceptions import InvalidStatus

from uavrl.viewer import server as play_server
from uavrl.viewer.recording import Recording
from uavrl.viewer.session import PlaySession, ReplaySession
from uavrl.viewer.webserver import (
    CONTENT_SECURITY_POLICY,
    ServerHandle,
    split_authority,
    start_server,
)


def raw_request(port: int, lines: list[str]) -> tuple[int, dict[str, str], bytes]:
    """Send a request's head verbatim (bytes as given, UTF-8); status, headers, body."""
    with socket.create_connection(("127.0.0.1", port), timeout=HANG_GUARD_S) as sock:
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode("utf-8", "surrogateescape"))
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
            if b"\r\n\r\n" in data and b"101 Switching" in data.split(b"\r\n", 1)[0]:
                break  # the upgrade was accepted: nothing more is sent until we speak
    head, _, body = data.partition(b"\r\n\r\n")
    status_line, *header_lines = head.decode("latin-1").split("\r\n")
    headers = {}
    for line in header_lines:
        name, _, value = line.partition(":")
        headers[name.strip().lower()] = value.strip()
    return int(status_line.split()[1]), headers, body


def handshake(path: str, host: str, origin: str | None = None) -> list[str]:
    lines = [
        f"GET {path} HTTP/1.1",
        f"Host: {host}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
    ]
    return lines + ([f"Origin: {origin}"] if origin is not None else [])


async def in_thread(fn, *args):
    return await asyncio.get_running_loop().run_in_executor(None, fn, *args)


async def recv_until(ws, predicate, what: str) -> dict:
    async def receive() -> dict:
        while not predicate(msg := json.loads(await ws.recv())):
            pass
        return msg

    return await guarded(receive(), what)


# ---------------------------------------------------------------- a frame that is not JSON
def test_a_non_finite_frame_is_dropped_and_the_tick_loop_and_greetings_go_on():
    """A hand-built recording (the loader would refuse it) with NaN and inf in frame 1: the
    tick loop logs and drops that frame and goes on; a client that connects while the replay
    stands on it still gets its hello, then frames (no close 1011)."""
    frames = [{"episode": 1, "step": k, "time": float(k)} for k in range(6)]
    frames[1]["time"] = math.nan
    frames[1]["speed"] = math.inf
    rec = Recording(header={"task": "uavrl/UrbanPursuit-v0", "rate_hz": 200.0}, frames=frames)
    rec.scenes[1] = {"task": "uavrl/UrbanPursuit-v0"}
    session = ReplaySession(rec)

    async def main():
        handle = await start_server(session)
        try:
            async with connect(handle.ws_url) as ws:  # plays through frame 1 to the end
                await recv_until(ws, lambda m: m.get("replay", {}).get("index") == 5, "the end")
            assert handle.dropped >= 1 and handle.tick_errors == 0
            await ws_seek(handle, 1)  # stand on the bad frame
            ticks = handle.ticks
            await guarded(handle.wait_ticks(3), "ticks on the bad frame")
            assert handle.ticks >= ticks + 3 and not handle._task.done()
            async with connect(handle.ws_url) as ws:  # its greeting holds the bad frame
                hello = await recv_until(ws, lambda m: m["type"] == "hello", "the hello")
                assert hello["mode"] == "replay"
                await ws.send('{"type": "seek", "index": 2}')
                frame = await recv_until(ws, lambda m: m["type"] == "frame", "a good frame")
                assert frame["replay"]["index"] == 2 and frame["time"] == 2.0
        finally:
            await handle.close()

    async def ws_seek(handle, index):
        async with connect(handle.ws_url) as ws:
            await ws.send('{"type": "pause", "paused": true}')
            await ws.send(json.dumps({"type": "seek", "index": index}))
            await guarded(handle.wait_ticks(1), "the seek's tick")

    asyncio.run(main())


# ---------------------------------------------------------------- Host and Origin
@pytest.fixture(scope="module")
def session():
    return PlaySession(None, seed=5, options={"density": 20.0})


MALFORMED_ORIGINS = [
    "http://[::1",
    "http://127.0.0.1:abc",
    "http://127.0.0.1:99999",
    "http://127.0.0.1:-1",
    "http://127.0.0.1:\u0663\u0663",  # Arabic-Indic digits: isdigit(), not a port
    "http://[not-an-ip]:80",
    "http://",
    "http",
    "null",
    "",
    "file://",
    "http://user@127.0.0.1:{port}",
    "http://127.0.0.1:{port}/path",
    "https://127.0.0.1:{port}",
    "ws://127.0.0.1:{port}",
    "http://127.0.0.1:{port}.evil.example",
    "http://localhost.evil.example:{port}",
    "http://127.0.0.1:{other}",
    "http://evil.example",
    "http://\u00e9vil:{port}",
    "http://127.0.0.1:{port} http://evil.example",
]


def test_malformed_or_foreign_origins_are_refused_cleanly(session):
    async def main():
        handle = await start_server(session, run_ticks=False)
        try:
            port = handle.port
            for raw in MALFORMED_ORIGINS:
                origin = raw.format(port=port, other=port + 1)
                request = handshake("/ws", f"127.0.0.1:{port}", origin)
                status, _, _ = await in_thread(raw_request, port, request)
                assert status in (400, 403), (origin, status)  # never a 500
            for good in (f"http://127.0.0.1:{port}", f"HTTP://127.0.0.1:{port}", None):
                request = handshake("/ws", f"127.0.0.1:{port}", good)
                status, _, _ = await in_thread(raw_request, port, request)
                assert status == 101, good
            # The page of one loopback name may not drive the socket under another name.
            request = handshake("/ws", f"127.0.0.1:{port}", f"http://localhost:{port}")
            assert (await in_thread(raw_request, port, request))[0] == 403
            # Two Origin headers: refused.
            request = handshake("/ws", f"127.0.0.1:{port}", f"http://127.0.0.1:{port}")
            request.append("Origin: http://evil.example")
            assert (await in_thread(raw_request, port, request))[0] == 403
        finally:
            await handle.close()

    asyncio.run(main())


def test_a_foreign_host_is_refused_for_pages_and_the_socket(session):
    """DNS rebinding: a name the attacker points at 127.0.0.1 reaches the server with its own
    Host (and, for the socket, a matching Origin); the server refuses it."""

    async def main():
        handle = await start_server(session, run_ticks=False)
        try:
            port = handle.port
            for host in (
                f"evil.example:{port}",
                f"127.0.0.1.evil.example:{port}",
                f"127.0.0.1:{port + 1}",
                "127.0.0.1",  # port 80
                f"127.0.0.1:{port}:{port}",
                f"[::1:{port}",
                f"127.0.0.1:{port}/",
                "",
            ):
                page = ["GET / HTTP/1.1", f"Host: {host}"]
                status, _, _ = await in_thread(raw_request, port, page)
                assert status in (400, 403), (host, status)
                ws = handshake("/ws", host, f"http://{host}")
                status, _, _ = await in_thread(raw_request, port, ws)
                assert status in (400, 403), (host, status)
            two = ["GET / HTTP/1.1", f"Host: 127.0.0.1:{port}", f"Host: evil.example:{port}"]
            assert (await in_thread(raw_request, port, two))[0] in (400, 403)
            for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}"):
                status, headers, body = await in_thread(
                    raw_request, port, ["GET / HTTP/1.1", f"Host: {host}"]
                )
                assert status == 200 and b"<canvas" in body, host
        finally:
            await handle.close()

    asyncio.run(main())


def test_pages_carry_a_content_security_policy(session):
    async def main():
        handle = await start_server(session, run_ticks=False)
        try:
            port = handle.port
            for path in ("/", "/viewer.js", "/viewer.css", "/nope"):
                _, headers, _ = await in_thread(
                    raw_request, port, [f"GET {path} HTTP/1.1", f"Host: 127.0.0.1:{port}"]
                )
                assert headers["content-security-policy"] == CONTENT_SECURITY_POLICY, path
                assert headers["x-frame-options"] == "DENY"
        finally:
            await handle.close()

    directives = dict(d.strip().split(" ", 1) for d in CONTENT_SECURITY_POLICY.split(";"))
    assert directives["script-src"] == "'self'"  # no inline script, no eval
    assert directives["connect-src"] == "'self'" and directives["default-src"] == "'none'"
    assert "unsafe" not in CONTENT_SECURITY_POLICY


def test_off_loopback_the_page_and_the_socket_need_the_token(session):
    async def main():
        handle = await start_server(session, host="0.0.0.0", run_ticks=False)
        try:
            port, token = handle.port, handle.token
            assert token and len(token) >= 24
            assert handle.url.endswith(f"/?token={token}") and handle.ws_url.endswith(token)
            host = f"127.0.0.1:{port}"

            def get(path, host=host):
                return raw_request(port, [f"GET {path} HTTP/1.1", f"Host: {host}"])[0]

            assert await in_thread(get, "/") == 403
            assert await in_thread(get, "/?token=wrong") == 403
            assert await in_thread(get, f"/?token={token}") == 200
            assert await in_thread(get, f"/index.html?token={token}") == 200
            assert await in_thread(get, "/viewer.js") == 200  # no secret in the script
            name = socket.gethostname()
            assert await in_thread(get, f"/?token={token}", f"{name}:{port}") == 200
            assert await in_thread(get, f"/?token={token}", f"evil.example:{port}") == 403
            origin = f"http://{host}"
            for path, status in [
                ("/ws", 403),
                ("/ws?token=wrong", 403),
                (f"/ws?token={token}", 101),
            ]:
                request = handshake(path, host, origin)
                assert (await in_thread(raw_request, port, request))[0] == status, path
            # Knowing the token does not let another site's page in.
            request = handshake(f"/ws?token={token}", host, "http://evil.example")
            assert (await in_thread(raw_request, port, request))[0] == 403
            async with connect(handle.ws_url.replace("0.0.0.0", "127.0.0.1")) as ws:
                assert (await recv_until(ws, lambda m: True, "the hello"))["type"] == "hello"
            with pytest.raises(InvalidStatus) as info:
                async with connect(f"ws://127.0.0.1:{port}/ws"):
                    pass
            assert info.value.response.status_code == 403
        finally:
            await handle.close()

    asyncio.run(main())


def test_known_hosts_by_bind_address():
    loopback = ServerHandle(session=None, host="127.0.0.2")
    for name in ("127.0.0.2", "127.0.0.1", "localhost", "::1"):
        assert loopback._known_host(name), name
    for name in ("evil.example", "10.0.0.1", socket.gethostname().lower() + ".evil.example"):
        assert not loopback._known_host(name), name
    wildcard = ServerHandle(session=None, host="0.0.0.0")
    for name in ("10.0.0.1", "::1", "localhost", socket.gethostname().lower()):
        assert wildcard._known_host(name), name
    assert not wildcard._known_host("evil.example")


def test_split_authority():
    assert split_authority("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert split_authority("LocalHost") == ("localhost", None)
    assert split_authority("[::1]:80") == ("::1", 80)
    for bad in ("", ":80", "a b:1", "[::1", "[x]:1", "h:", "h:123456", "h:1:2", "h:+1", "h/x"):
        assert split_authority(bad) is None, bad


def test_serve_play_checks_port_and_record_path_before_building_the_session(tmp_path, monkeypatch):
    def no_session(*args, **kwargs):
        raise AssertionError("the session was built before the arguments were checked")

    monkeypatch.setattr(play_server, "PlaySession", no_session)
    with pytest.raises(ValueError, match=r"--port must be an integer in \[0, 65535\]"):
        play_server.serve_play(None, 65536)
    with pytest.raises(ValueError, match="--host"):
        play_server.serve_play(None, 0, host="no-such-host.invalid")
    with pytest.raises(ValueError, match="record_path .* does not exist"):
        play_server.serve_play(None, 0, record_path=tmp_path / "nope" / "r.uavrl.gz")


class _OneHertz:
    """A session stand-in ticking at 1 Hz whose tick does nothing."""

    rate_hz = 1.0
    message_types = "play"

    def greeting(self):
        return []

    def handle(self, message, now=None):
        return []

    def tick(self):
        return []


def test_close_stops_the_tick_loop_even_when_an_input_arrives_in_the_same_turn():
    """``close()`` cancels the tick loop; an input that wakes the loop in that very turn (a
    page's key-up as it closes) must not swallow the cancel (Python 3.11's ``wait_for`` did:
    the loop went on ticking and ``close()`` never returned, a hung test)."""

    async def main():
        handle = ServerHandle(_OneHertz(), "127.0.0.1")
        handle._task = asyncio.create_task(handle.run_ticks())
        await guarded(handle.wait_ticks(1), "the first tick")
        await asyncio.sleep(0)  # the loop now waits for its next slot (1 s away) or an input
        handle._input.set()
        handle._task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await guarded(asyncio.shield(handle._task), "the tick loop ending")
        assert handle._task.cancelled()

    asyncio.run(main())
