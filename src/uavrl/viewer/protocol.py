"""The viewer's WebSocket message schema (version 1) and the validation of client messages.

Every message is one JSON object in one text frame with a ``"type"`` string; messages from the
server also carry ``"v": PROTOCOL_VERSION``. The full schema is in ``docs/viewer_protocol.md``.
Client messages are validated here, at the boundary: a message that is not text, larger than
:data:`MAX_MESSAGE_BYTES`, not a JSON object, of an unknown type, or with a missing, extra or
ill-typed field raises :class:`MessageError`, which the server turns into an ``error`` reply
while the connection and the simulation go on.

The logical movement keys of an ``input`` message depend on the task being played (each
:class:`uavrl.viewer.tasks.ViewerTask` names its own); :func:`play_messages` builds the play
schema for one key set, and :data:`PLAY_MESSAGES` is urban pursuit's.
"""

from __future__ import annotations

import json
import math
from typing import Any

PROTOCOL_VERSION = 1
MAX_MESSAGE_BYTES = 4096
"""Largest client message accepted (bytes of UTF-8); larger ones get an ``error`` reply."""
WS_MAX_SIZE = 65536
"""Hard WebSocket frame limit: a larger frame closes that connection (code 1009)."""
MAX_RATE_HZ = 240.0
"""Fastest tick rate a served session or a recording may ask for (steps per second): the rate
is in (0, MAX_RATE_HZ]. 0 would freeze the server; a huge rate keeps a core busy ticking and
starves the handshakes of new clients. Every task plays at 50 Hz or less."""

MOVE_KEYS = ("forward", "back", "left", "right", "up", "down")
"""Urban pursuit's logical movement keys (see docs/viewer.md for every task's key map)."""

Schema = dict[str, dict[str, tuple[str | tuple[str, ...], bool]]]
"""type -> {field: (validator, required)}; a tuple validator is the allowed key names."""


def play_messages(keys: tuple[str, ...] = MOVE_KEYS) -> Schema:
    """The play-mode schema whose ``input`` messages may hold the logical ``keys``."""
    return {
        "input": {"held": (tuple(keys), True), "seq": ("count", False), "t": ("number", False)},
        "pause": {"paused": ("bool", False)},
        "reset": {},
        "release": {},
        "ping": {"t": ("number", False)},
    }


PLAY_MESSAGES = play_messages(MOVE_KEYS)
REPLAY_MESSAGES: Schema = {
    "play": {},
    "pause": {"paused": ("bool", False)},
    "seek": {"index": ("count", True)},
    "ping": {"t": ("number", False)},
}


class MessageError(ValueError):
    """A client message that breaks the schema; ``code`` is a short machine-readable reason."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


def _check(name: str, kind: str | tuple[str, ...], value: Any) -> Any:
    if isinstance(kind, tuple):  # a set of held keys, each one of ``kind``
        if not isinstance(value, list) or len(value) > len(kind):
            raise MessageError(
                "bad_field", f"{name!r} must be a list of at most {len(kind)} key names"
            )
        for key in value:
            if not isinstance(key, str) or key not in kind:
                raise MessageError(
                    "bad_field", f"unknown key {key!r} in {name!r}; known: {list(kind)}"
                )
        return sorted(set(value))
    if kind == "bool":
        if not isinstance(value, bool):
            raise MessageError("bad_field", f"{name!r} must be true or false")
        return value
    if kind == "count":
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**53:
            raise MessageError("bad_field", f"{name!r} must be an integer in [0, 2^53)")
        return value
    if kind == "number":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise MessageError("bad_field", f"{name!r} must be a number")
        if not math.isfinite(value):
            raise MessageError("bad_field", f"{name!r} must be finite")
        return float(value)
    raise AssertionError(kind)


def parse_message(raw: str | bytes, schema: Schema) -> dict:
    """Validate one client message against ``schema``; return it as a clean dict.

    Raises:
        MessageError: the message is binary, too large, not JSON, not an object, of an unknown
            type, or has a missing, unknown or ill-typed field.
    """
    if isinstance(raw, bytes | bytearray | memoryview):
        raise MessageError("binary", "binary frames are not accepted; send JSON text")
    if len(raw) > MAX_MESSAGE_BYTES or len(raw.encode("utf-8")) > MAX_MESSAGE_BYTES:
        raise MessageError("too_large", f"message exceeds {MAX_MESSAGE_BYTES} bytes")
    try:
        message = json.loads(raw, parse_constant=_reject_constant)
    except (ValueError, RecursionError) as exc:
        raise MessageError("bad_json", f"not valid JSON ({exc})") from None
    if not isinstance(message, dict):
        raise MessageError("not_object", "a message must be a JSON object")
    kind = message.get("type")
    if not isinstance(kind, str) or kind not in schema:
        raise MessageError(
            "unknown_type", f"unknown message type {kind!r}; known: {sorted(schema)}"
        )
    fields = schema[kind]
    extra = sorted(set(message) - set(fields) - {"type"})
    if extra:
        raise MessageError("bad_field", f"unknown field(s) {extra} for {kind!r}")
    clean: dict[str, Any] = {"type": kind}
    for name, (validator, required) in fields.items():
        if name in message:
            clean[name] = _check(name, validator, message[name])
        elif required:
            raise MessageError("bad_field", f"{kind!r} needs the field {name!r}")
    return clean


def check_rate_hz(value: Any, what: str = "rate_hz") -> float:
    """``value`` as a float if it is a number in (0, :data:`MAX_RATE_HZ`]; else ``ValueError``
    naming ``what`` and the allowed range."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{what} must be a number in (0, {MAX_RATE_HZ:g}], got {value!r}")
    if not (math.isfinite(value) and 0 < value <= MAX_RATE_HZ):
        raise ValueError(f"{what} must be in (0, {MAX_RATE_HZ:g}] steps per second, got {value!r}")
    return float(value)


def _reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not allowed")


def encode(message: dict[str, Any]) -> str:
    """One server message as compact JSON text (adds ``"v"``)."""
    return json.dumps({"v": PROTOCOL_VERSION, **message}, separators=(",", ":"), allow_nan=False)


def error_message(exc: MessageError) -> dict[str, Any]:
    return {"type": "error", "code": exc.code, "error": exc.detail}
