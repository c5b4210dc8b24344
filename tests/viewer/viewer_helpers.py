"""Helpers of the viewer tests: a server running on its own event-loop thread, and the one
bound every wait has.

Waits are on events (a tick the server counted, a message, a condition in the page), never on
the wall clock: a busy machine only makes them slower. :data:`HANG_GUARD_S` bounds each wait
so that a hung test fails instead of blocking the run; correctness never depends on it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import threading

from websockets.asyncio.client import connect as websockets_connect

from uavrl.viewer.webserver import start_server

HANG_GUARD_S = 300.0
"""Seconds after which a wait counts as hung (minutes: a guard, not a deadline)."""


async def guarded(awaitable, what: str = "the awaited event"):
    """``await awaitable`` under the hang guard (``AssertionError`` naming ``what`` if hung).

    Only the guard's own expiry reads as a hang: a ``TimeoutError`` raised inside ``awaitable``
    (a library's own deadline) propagates as itself, so the failure names what really timed out.
    """
    guard = asyncio.timeout(HANG_GUARD_S)
    try:
        async with guard:
            return await awaitable
    except TimeoutError:
        if guard.expired():
            raise AssertionError(f"hung: {what} did not happen in {HANG_GUARD_S:.0f} s") from None
        raise


def connect(uri: str, **kwargs):
    """``websockets``' client ``connect`` whose opening handshake is bounded by the hang guard
    instead of the library's 10 s deadline, and without keepalive pings (a wall-clock deadline
    too): on a loaded machine a handshake may take seconds; it is an event to wait for."""
    kwargs.setdefault("open_timeout", HANG_GUARD_S)
    kwargs.setdefault("ping_interval", None)
    return websockets_connect(uri, **kwargs)


class ServerThread:
    """``start_server(session)`` on a private event loop in a daemon thread (for sync tests)."""

    def __init__(self, session, run_ticks: bool = True, host: str = "127.0.0.1") -> None:
        self.host = host
        self.loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.handle = None
        self._thread = threading.Thread(
            target=self._run, args=(session, run_ticks), daemon=True, name="viewer-server"
        )
        self._thread.start()
        if not self._ready.wait(HANG_GUARD_S):
            raise RuntimeError(f"hung: the viewer server did not start in {HANG_GUARD_S:.0f} s")
        if self._error is not None:
            raise self._error

    def _run(self, session, run_ticks: bool) -> None:
        asyncio.set_event_loop(self.loop)

        async def boot() -> None:
            self.handle = await start_server(session, port=0, host=self.host, run_ticks=run_ticks)

        try:
            self.loop.run_until_complete(boot())
        except BaseException as exc:  # reported to the constructor
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self.loop.run_forever()

    def _run_on_loop(self, coroutine, what: str):
        future = asyncio.run_coroutine_threadsafe(guarded(coroutine, what), self.loop)
        # The guard inside bounds it while the loop runs; the outer bound covers a dead loop.
        return future.result(2 * HANG_GUARD_S)

    def call(self, fn):
        """Run ``fn()`` on the server's loop thread (no races with ticks); return its result."""

        async def wrapper():
            return fn()

        return self._run_on_loop(wrapper(), f"the server loop running {fn!r}")

    def watch(self, predicate, what: str = "the condition") -> concurrent.futures.Future:
        """Evaluate ``predicate()`` on the server's loop thread now and right after every later
        tick (before the next one runs); the future gets its first truthy value. Watching has
        begun when this returns, so an event caused after it is seen in the tick that made it.
        """
        started = threading.Event()

        async def waiter():
            started.set()
            while not (value := predicate()):
                await self.handle.wait_ticks(1)
            return value

        future = asyncio.run_coroutine_threadsafe(guarded(waiter(), what), self.loop)
        if not started.wait(HANG_GUARD_S):
            raise RuntimeError(f"hung: the server loop did not start watching {what}")
        return future

    def wait_until(self, predicate, what: str = "the condition"):
        """``predicate()``'s first truthy value, checked now and after each server tick."""
        return self.watch(predicate, what).result(2 * HANG_GUARD_S)  # the guard inside too

    def wait_ticks(self, count: int) -> int:
        """Return once the server has run ``count`` more ticks (its tick counter)."""
        return self._run_on_loop(self.handle.wait_ticks(count), f"{count} server ticks")

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self.handle.close(), self.loop).result(HANG_GUARD_S)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(HANG_GUARD_S)


def wait_in_page(page, condition: str):
    """Until the JavaScript expression ``condition`` is truthy in ``page``; returns its value.

    Playwright's ``wait_for_function`` compiles its predicate with ``eval`` inside the page,
    which the viewer's Content-Security-Policy (no ``unsafe-eval``) forbids; this sends the
    check as the source of a function (compiled by the browser's debugger protocol, outside
    the page's CSP) that re-evaluates ``condition`` at every animation frame. An error in
    ``condition`` fails the wait; the hang guard bounds it.
    """
    script = f"""() => new Promise((resolve, reject) => {{
      const guard = setTimeout(
        () => reject(new Error("hung: " + {json.dumps(condition)} + " stayed false")),
        {HANG_GUARD_S * 1000:.0f});
      const check = () => {{
        let value;
        try {{ value = ({condition}); }} catch (err) {{ clearTimeout(guard); reject(err); return; }}
        if (value) {{ clearTimeout(guard); resolve(value); }} else requestAnimationFrame(check);
      }};
      check();
    }})"""
    return page.evaluate(script)
