"""The viewer's local web server: static page over HTTP and state over a WebSocket, one port.

It serves any session object (duck-typed: ``rate_hz``, ``message_types``, ``greeting()``,
``handle(message, now)``, ``tick()``; :class:`uavrl.viewer.session.PlaySession` and
``ReplaySession``) and knows nothing of tasks or recordings; the commands on top of it are
:func:`uavrl.viewer.server.serve_play` and :func:`uavrl.viewer.recording.serve_replay`.

Built on the ``websockets`` package (pure Python asyncio). ``GET /ws`` upgrades to the
WebSocket of :mod:`uavrl.viewer.protocol`; every other ``GET`` is a static file: the page in
``static/`` and three.js from the ``three`` npm package (``node_modules/three/build``, installed
by ``npm install`` in this folder; ``UAVRL_THREE_DIR`` overrides the folder). Only those files
are served: a path that names anything else, climbs out with ``..`` or hides an encoded
separator gets 404. The server binds 127.0.0.1 unless told otherwise.

Who may connect (:meth:`ServerHandle.check_request`). Every request must carry one ``Host``
header that names this server, with the served port: bound to loopback, ``localhost`` or a
loopback address (``127.0.0.1``, ``[::1]``); bound to another address (``--host 0.0.0.0``),
an IP address, ``localhost`` or this machine's name. A DNS name that an attacker points here
(DNS rebinding) is refused (403). A WebSocket handshake from a browser must come from a page
of this very origin: its ``Origin`` must be ``http://`` + that ``Host`` (anything else,
malformed or ``null``, is 403), so another site the user visits cannot fly or pause the
vehicle. Off loopback, the server also makes a per-session token (:attr:`ServerHandle.token`)
and prints the page's URL with it (``/?token=...``); the page and the socket are refused
without it, so another machine's user needs the printed URL. Pages are served with a
Content-Security-Policy that allows only this origin's scripts and styles and its own
socket: no inline script, no other site.

A tick task calls the session's ``tick()`` at its rate (``session.rate_hz``: urban pursuit's
30 Hz and attitude tracking's 50 Hz agent rates, 10 steps/s for IoT collection) on the event
loop and broadcasts the frames; when a tick runs late the schedule restarts rather than
bursting. A key input runs the upcoming tick at once instead of at its time (it takes that
tick's slot: the rate stays the session's, the simulation at most one tick ahead of the wall
clock), so a key acts in the step after it arrives without waiting for the schedule. The
loop yields to the event loop after every tick, even when it runs behind, so that messages
are still received and sent on a machine too busy to keep the rate. A tick that raises, or a
message that is not JSON (a NaN in a frame), is logged and skipped (``tick_errors``,
``dropped``); the loop and later clients' greetings go on.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import logging
import math
import mimetypes
import os
import secrets
import signal
import socket
import time
import urllib.parse
import webbrowser
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path
from typing import Any

from websockets.asyncio.server import ServerConnection, broadcast, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from uavrl.viewer.protocol import (
    PLAY_MESSAGES,
    REPLAY_MESSAGES,
    WS_MAX_SIZE,
    MessageError,
    check_rate_hz,
    encode,
    error_message,
    parse_message,
)

log = logging.getLogger("uavrl.viewer")

VIEWER_DIR = Path(__file__).resolve().parent
STATIC_DIR = VIEWER_DIR / "static"
THREE_FILES = ("three.module.js", "three.core.js")
CONTENT_SECURITY_POLICY = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
"""Sent with every response: the page runs only this origin's script files (no inline script,
no event-handler attributes), loads only its own styles and talks only to its own socket."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a bind address or a Host header's name) is this machine's loopback."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def split_authority(authority: str) -> tuple[str, int | None] | None:
    """``(hostname, port)`` of a ``Host`` header or an origin's authority, lowercased, IPv6
    without brackets, port ``None`` when absent; ``None`` if malformed."""
    if authority.startswith("["):
        end = authority.find("]")
        if end < 0:
            return None
        name, rest = authority[1:end], authority[end + 1 :]
        try:
            ipaddress.IPv6Address(name)
        except ValueError:
            return None
    else:
        name, colon, port = authority.partition(":")
        rest = colon + port
        if not name or any(not (c.isascii() and (c.isalnum() or c in ".-")) for c in name):
            return None
    if not rest:
        return name.lower(), None
    digits = rest[1:]
    if rest[0] != ":" or not digits.isascii() or not digits.isdigit() or len(digits) > 5:
        return None
    port = int(digits)
    return (name.lower(), port) if port <= 65535 else None


def check_listen_address(host: Any, port: Any) -> None:
    """``ValueError`` naming ``--port``/``--host`` unless ``port`` is an integer in
    [0, 65535] and ``host`` an address this process can listen on (resolved and bound once to
    find out, before any slow setup)."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"--port must be an integer in [0, 65535] (0: a free one), got {port!r}")
    if not isinstance(host, str) or not host.strip():
        raise ValueError(f"--host must be a host name or an IP address, got {host!r}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (OSError, UnicodeError) as exc:
        raise ValueError(f"--host {host}: not an address of this machine ({exc})") from None
    family, kind, proto, _, address = infos[0]
    try:
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind(address)
    except OSError as exc:
        raise ValueError(
            f"--host {host} --port {port}: cannot listen there ({exc.strerror or exc})"
        ) from None


def three_dir() -> Path:
    """Folder holding three.js's ES module build (``three.module.js``)."""
    env = os.environ.get("UAVRL_THREE_DIR")
    return Path(env) if env else VIEWER_DIR / "node_modules" / "three" / "build"


def missing_three_message() -> str:
    return (
        f"three.js not found in {three_dir()}: run `npm install` in {VIEWER_DIR} "
        "(it installs the `three` package named in package.json)"
    )


def resolve_static(raw_path: str) -> Path | None:
    """The file a request path names, or ``None`` (404). Never leaves the served folders."""
    path = raw_path.split("?", 1)[0].split("#", 1)[0]
    decoded = urllib.parse.unquote(path, errors="strict")
    if "\\" in decoded or "\x00" in decoded or not decoded.startswith("/"):
        return None
    parts = decoded.split("/")[1:]
    if any(p in ("..", ".") or p.startswith(".") for p in parts):
        return None
    if decoded == "/":
        parts = ["index.html"]
    if len(parts) == 3 and parts[:2] == ["vendor", "three"]:
        return three_dir() / parts[2] if parts[2] in THREE_FILES else None
    if len(parts) != 1 or not parts[0]:
        return None
    candidate = (STATIC_DIR / parts[0]).resolve()
    if candidate.parent != STATIC_DIR or not candidate.is_file():
        return None
    return candidate


def _response(status: HTTPStatus, body: bytes, content_type: str) -> Response:
    headers = Headers(
        [
            ("Content-Type", content_type),
            ("Content-Length", str(len(body))),
            ("Cache-Control", "no-store"),
            ("X-Content-Type-Options", "nosniff"),
            ("Referrer-Policy", "no-referrer"),
            ("Content-Security-Policy", CONTENT_SECURITY_POLICY),
            ("X-Frame-Options", "DENY"),
            ("Connection", "close"),
        ]
    )
    return Response(status.value, status.phrase, headers, body)


def _not_found() -> Response:
    return _response(HTTPStatus.NOT_FOUND, b"404 not found\n", "text/plain; charset=utf-8")


def _refuse(status: HTTPStatus, why: str) -> Response:
    return _response(status, f"{status.value} {why}\n".encode(), "text/plain; charset=utf-8")


@dataclass
class ServerHandle:
    """A running viewer server (from :func:`start_server`)."""

    session: Any
    host: str
    port: int = 0
    token: str | None = None
    """Off loopback, the secret the page URL and the socket must carry (``?token=``)."""
    clients: set[ServerConnection] = field(default_factory=set)
    rejected: int = 0
    refused: int = 0
    """HTTP requests and handshakes refused (bad Host, foreign Origin, missing token)."""
    ticks: int = 0
    """Ticks run (each one ``session.tick()``; a failing one counts in ``tick_errors``)."""
    tick_errors: int = 0
    dropped: int = 0
    """Messages from the session that could not be sent (not JSON: a NaN, say); logged."""
    early_ticks: int = 0
    _server: Any = None
    _task: asyncio.Task | None = None
    _input: asyncio.Event = field(default_factory=asyncio.Event)
    _ticked: asyncio.Condition = field(default_factory=asyncio.Condition)

    @property
    def base_url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    @property
    def url(self) -> str:
        """The page's URL (with the token, off loopback)."""
        return self.base_url + (f"?token={self.token}" if self.token else "")

    @property
    def ws_url(self) -> str:
        ws = self.base_url.replace("http://", "ws://", 1) + "ws"
        return ws + (f"?token={self.token}" if self.token else "")

    async def wait_ticks(self, count: int = 1) -> int:
        """Wait until ``count`` more ticks have run (ticked or failed); return ``ticks``. Lets a
        caller say "N server steps later" without a wall-clock deadline."""
        target = self.ticks + self.tick_errors + count
        async with self._ticked:
            await self._ticked.wait_for(lambda: self.ticks + self.tick_errors >= target)
        return self.ticks

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self._server.close()
        await self._server.wait_closed()

    # -------------------------------------------------------------- HTTP
    def _known_host(self, name: str) -> bool:
        if is_loopback(self.host):
            return is_loopback(name)  # localhost or a loopback address literal
        if name == "localhost" or name == self.host.lower():
            return True
        try:
            ipaddress.ip_address(name)
            return True  # an address literal cannot be a rebound DNS name
        except ValueError:
            pass
        return name in {socket.gethostname().lower(), socket.getfqdn().lower()}

    def check_request(self, request: Request, path: str, query: str) -> Response | None:
        """The refusal for ``request`` (400 or 403 with the reason), or ``None`` to serve it:
        see the module docstring."""
        hosts = request.headers.get_all("Host")
        if len(hosts) != 1:
            return _refuse(HTTPStatus.BAD_REQUEST, "one Host header needed")
        authority = split_authority(hosts[0])
        if authority is None:
            return _refuse(HTTPStatus.BAD_REQUEST, "malformed Host header")
        name, port = authority
        if (port or 80) != self.port or not self._known_host(name):
            return _refuse(HTTPStatus.FORBIDDEN, "unknown Host (this server's own name only)")
        if path == "/ws":
            origins = request.headers.get_all("Origin")
            if len(origins) > 1:
                return _refuse(HTTPStatus.FORBIDDEN, "several Origin headers")
            if origins:  # a browser page: it must be this server's own
                origin = origins[0]
                scheme, sep, rest = origin.partition("://")
                if scheme.lower() != "http" or not sep or split_authority(rest) != authority:
                    return _refuse(HTTPStatus.FORBIDDEN, "forbidden origin")
        if self.token is not None and path in ("/", "/index.html", "/ws"):
            given = urllib.parse.parse_qs(query).get("token", [""])[-1]
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                return _refuse(
                    HTTPStatus.FORBIDDEN,
                    "this viewer needs the token of the URL it printed (?token=...)",
                )
        return None

    def process_request(self, connection: ServerConnection, request: Request):
        try:
            return self._process_request(request)
        except Exception:  # never a 500 with a traceback for a strange request
            log.warning("viewer: refused a malformed request", exc_info=True)
            self.refused += 1
            return _refuse(HTTPStatus.BAD_REQUEST, "malformed request")

    def _process_request(self, request: Request):
        path, _, query = request.path.partition("?")
        refusal = self.check_request(request, path, query.partition("#")[0])
        if refusal is not None:
            self.refused += 1
            return refusal
        if path == "/ws":
            return None  # go on with the WebSocket handshake
        try:
            file = resolve_static(request.path)
        except UnicodeDecodeError:
            file = None
        if file is None:
            return _not_found()
        if file.parent == three_dir() and not file.is_file():
            body = missing_three_message().encode()
            return _response(HTTPStatus.NOT_FOUND, body, "text/plain; charset=utf-8")
        try:
            body = file.read_bytes()
        except OSError:
            return _not_found()
        ctype = mimetypes.guess_type(file.name)[0] or "application/octet-stream"
        if file.suffix == ".js":
            ctype = "text/javascript"
        if ctype.startswith("text/"):
            ctype += "; charset=utf-8"
        return _response(HTTPStatus.OK, body, ctype)

    def _encode(self, message: dict[str, Any]) -> str | None:
        """``message`` as JSON text, or ``None`` (logged, counted) if it cannot be: a NaN or an
        infinity in a frame must not take the tick loop or a client's greeting down."""
        try:
            return encode(message)
        except (ValueError, TypeError) as exc:
            self.dropped += 1
            kind = message.get("type")
            log.warning("viewer: dropped a %r message that is not JSON (%s)", kind, exc)
            return None

    # -------------------------------------------------------------- WebSocket
    async def handler(self, ws: ServerConnection) -> None:
        default = PLAY_MESSAGES if self.session.message_types == "play" else REPLAY_MESSAGES
        schema = getattr(self.session, "schema", default)
        self.clients.add(ws)
        try:
            for message in self.session.greeting():
                if (text := self._encode(message)) is not None:
                    await ws.send(text)
            async for raw in ws:
                now = time.time()
                try:
                    message = parse_message(raw, schema)
                    replies = self.session.handle(message, now=now)
                    if message.get("type") == "input":
                        self._input.set()  # the tick loop may run the next step now
                except MessageError as exc:
                    self.rejected += 1
                    replies = [error_message(exc)]
                for reply in replies:
                    if (text := self._encode(reply)) is not None:
                        await ws.send(text)
        except ConnectionClosed:
            pass
        finally:
            self.clients.discard(ws)
            if not self.clients and hasattr(self.session, "clear_input"):
                self.session.clear_input()

    async def run_ticks(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.session.rate_hz
        next_time = loop.time()
        while True:
            try:
                messages = self.session.tick()
                self.ticks += 1
            except Exception:  # keep serving; the log says what broke
                self.tick_errors += 1
                log.exception("viewer tick failed")
                messages = []
            for message in messages:
                if self.clients and (text := self._encode(message)) is not None:
                    broadcast(self.clients, text)
            async with self._ticked:
                self._ticked.notify_all()
            next_time += period
            if next_time - loop.time() < -period:  # fell behind: restart the schedule, no burst
                next_time = loop.time()
            if await self._wait_for_slot(next_time, period):
                self.early_ticks += 1

    async def _wait_for_slot(self, slot: float, period: float) -> bool:
        """Sleep until loop time ``slot``, or less: an input that arrives within the period
        before ``slot`` runs that slot's tick at once (True). The early tick takes its slot, so
        the rate stays the session's and the simulation is never more than one tick ahead of
        the wall clock, while a key takes effect one step after it arrives instead of waiting
        up to a period for the next tick."""
        loop = asyncio.get_running_loop()
        self._input.clear()  # the tick that just ran applied every input received before it
        ahead = slot - period - loop.time()
        if ahead > 0:  # the previous tick ran early: its own slot has not come yet
            await asyncio.sleep(ahead)
        delay = slot - loop.time()
        if delay <= 0:  # running behind: still let the loop receive and send before the tick
            await asyncio.sleep(0)
            return False
        # asyncio.timeout, not wait_for: Python 3.11's wait_for swallows a cancel that comes in
        # the same turn as the input (it returns the input instead), and then close() waited
        # forever for a tick loop that went on ticking.
        try:
            async with asyncio.timeout(delay):
                await self._input.wait()
        except TimeoutError:
            return False
        return True


async def start_server(
    session: Any,
    port: int = 0,
    host: str = "127.0.0.1",
    run_ticks: bool = True,
    token: str | bool | None = None,
) -> ServerHandle:
    """Start serving ``session`` (a PlaySession or ReplaySession); ``port=0`` picks a free one.

    With ``run_ticks=False`` nothing advances the session by itself (tests call ``tick``).
    ``token``: ``None`` makes one off loopback only; ``True`` always; a string is the token.
    ``ValueError`` for a rate that is not a positive finite number, a port outside
    [0, 65535] or an address that cannot be listened on.
    """
    rate = getattr(session, "rate_hz", None)
    if (
        isinstance(rate, bool)
        or not isinstance(rate, int | float)
        or not (math.isfinite(rate) and rate > 0)
    ):
        raise ValueError(f"the session's rate_hz must be a positive finite number, got {rate!r}")
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"--port must be an integer in [0, 65535] (0: a free one), got {port!r}")
    if token is None:
        token = not is_loopback(host)
    handle = ServerHandle(
        session=session,
        host=host,
        token=secrets.token_urlsafe(24) if token is True else (token or None),
    )
    try:
        handle._server = await serve(
            handle.handler,
            host,
            port,
            process_request=handle.process_request,
            max_size=WS_MAX_SIZE,
            max_queue=16,
            ping_interval=20,
            server_header="uavrl-viewer",
        )
    except OSError as exc:  # address in use, not this machine's, no permission, no such name
        raise ValueError(
            f"--host {host} --port {port}: cannot listen there ({exc.strerror or exc})"
        ) from None
    handle.port = handle._server.sockets[0].getsockname()[1]
    if run_ticks:
        handle._task = asyncio.create_task(handle.run_ticks())
    return handle


def run_blocking(session: Any, port: int, host: str = "127.0.0.1", open_browser: bool = False):
    """Serve ``session`` until Ctrl-C, SIGTERM or SIGHUP, printing the page's address (with its
    token off loopback) and opening it when asked.

    ``ValueError`` (exit status 2 from the CLI) for a port outside [0, 65535], a host that
    cannot be listened on or a session rate outside (0, MAX_RATE_HZ]."""
    check_rate_hz(session.rate_hz, "the session's rate_hz")
    check_listen_address(host, port)
    if not (three_dir() / "three.module.js").is_file():
        raise SystemExit(missing_three_message())

    async def main() -> None:
        handle = await start_server(session, port=port, host=host)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        handled = []
        for sig in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)):
            if sig is not None and signal.getsignal(sig) is not signal.SIG_IGN:
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.add_signal_handler(sig, stop.set)
                    handled.append(sig)
        url = handle.url
        if host in ("0.0.0.0", "::"):  # every interface: name addresses a browser can open
            url = url.replace(handle.base_url, f"http://127.0.0.1:{handle.port}/", 1)
            if host == "::":
                url = url.replace("127.0.0.1", "[::1]", 1)
        print(f"uavrl viewer: {url}  (Ctrl-C to stop)", flush=True)
        if handle.token:
            other = url.replace(url.split("/")[2], f"{socket.gethostname()}:{handle.port}", 1)
            print(
                f"  from another machine: {other} (or this machine's address for that host); "
                "the page and its socket need this token",
                flush=True,
            )
        if open_browser:
            webbrowser.open(url)
        try:
            await stop.wait()  # a stop signal; Ctrl-C cancels this
        finally:
            for sig in handled:
                loop.remove_signal_handler(sig)
            await handle.close()

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(main())
