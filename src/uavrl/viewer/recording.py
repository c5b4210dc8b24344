"""Record and replay: a compact, versioned file of per-step viewer state, for every task.

Format ``uavrl-recording`` version 2: gzip-compressed JSON Lines (UTF-8), one object a line.

* Line 1, the header: ``{"format": "uavrl-recording", "version": 2, "task": ENV_ID,
  "policy": label, "rate_hz": steps per second of playback, "dt": simulated seconds per step,
  "keys": [...], ...}`` plus the task's own hello fields (urban pursuit: ``density``,
  ``agent_hz``, ``ray_directions``, ...; attitude: ``aircraft``, ``change``; IoT: ``layout``,
  ``num_devices``, ...): the play session's ``hello`` message less its ``type`` and ``mode``.
* Then, in time order, ``{"kind": "scene", "episode": k, "scene": {...}}`` when episode ``k``
  starts (the task adapter's scene, :meth:`uavrl.viewer.tasks.ViewerTask.scene`, with its
  ``task``), ``{"kind": "frame", ...}`` per agent step (the viewer's ``frame`` message less
  its live-only fields) and ``{"kind": "episode", "record": {...}}`` when an episode ends
  (outcome, return, length, interventions, the task's metrics).

Crash safety. The file is a sequence of gzip members (RFC 1952 allows several; ``gzip -d``
and :func:`gzip.open` read them as one stream): the header is one member and each episode
(its scene, frames and record) another, finished and flushed to disk when the episode ends.
A file cut anywhere (a crash, a full disk, SIGKILL) therefore still holds every episode that
ended before the cut, and :func:`load_recording` reads them and skips the unfinished member
at the end (``Recording.skipped_bytes`` says how much). ``uavrl record`` writes ``FILE.part``
and renames it to ``FILE`` when done; on SIGTERM, SIGHUP or Ctrl-C it stops after the current
step, finishes the file the same way (the interrupted episode as a last, unfinished member)
and then lets the signal take its course.

Reading is bounded: at most :data:`MAX_DECOMPRESSED_BYTES` of JSON in all and
:data:`MAX_LINE_BYTES` a line (a gzip bomb is rejected while it is streamed, never inflated
in memory); every number must be finite; each entry must have its fields of the right type;
``rate_hz`` must be in (0, :data:`~uavrl.viewer.protocol.MAX_RATE_HZ`]. Anything else is a
``ValueError`` that names the file, the line and the field.

Version 1 (urban pursuit only, no ``rate_hz``) is still read: its task is urban pursuit and it
replays at its ``agent_hz``. Version 2 is a new number because a version-1 reader would take
any recording for urban pursuit. A reader rejects another format, a newer version or a task
the viewer does not show with a message naming it. About 0.1 KB per urban-pursuit step after
compression (60 s of flight at 30 Hz is roughly 0.2 MB).
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavrl.viewer.protocol import MAX_RATE_HZ, check_rate_hz
from uavrl.viewer.session import PlaySession, ReplaySession
from uavrl.viewer.tasks import task_name
from uavrl.viewer.webserver import check_listen_address, run_blocking

FORMAT = "uavrl-recording"
VERSION = 2
READABLE_VERSIONS = (1, 2)
MAX_DECOMPRESSED_BYTES = 256 * 2**20
"""Most bytes of JSON a recording may inflate to (256 MiB: hours of any task; about 40 000
runway-landing steps with their camera images). Reading stops there with a ``ValueError``."""
MAX_LINE_BYTES = 8 * 2**20
"""Longest line (one entry) a recording may hold (8 MiB; a runway frame is about 6 KB)."""
STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGTERM", "SIGHUP", "SIGINT") if hasattr(signal, name)
)
"""Signals after which ``record_episodes`` finishes the file before the process ends."""
_V1_TASK = "uavrl/UrbanPursuit-v0"
_LIVE_ONLY = ("type", "paused", "keys", "input_seq", "server_time", "replay")
_READ_CHUNK = 65536
_GZIP = 16 + zlib.MAX_WBITS  # zlib's wbits for one gzip member


@dataclass
class Recording:
    header: dict[str, Any]
    scenes: dict[int, dict[str, Any]] = field(default_factory=dict)
    frames: list[dict[str, Any]] = field(default_factory=list)
    episodes: list[dict[str, Any]] = field(default_factory=list)
    skipped_bytes: int = 0
    """Bytes at the end of the file that were skipped: an episode that was still being
    written when the file was cut (a crash or a kill); 0 for a finished file."""


def check_output_path(path: str | os.PathLike, flag: str = "--out") -> Path:
    """``path`` as a ``Path`` if a recording can be written there (its folder exists and is
    writable, it is not a folder); else ``ValueError`` naming ``flag``. Checked before
    anything is recorded, so that a bad path fails at once rather than after the flight."""
    path = Path(path)
    folder = path.parent
    if path.is_dir():
        raise ValueError(f"{flag} {path} is a folder; name the recording file to write in it")
    if not folder.is_dir():
        raise ValueError(f"{flag} {path}: the folder {folder} does not exist")
    if path.exists() and not path.is_file():
        raise ValueError(f"{flag} {path} exists and is not a regular file")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {path}: the folder {folder} is not writable")
    return path


class Recorder:
    """Writes a play session's scenes, frames and episode records to ``path`` as it runs: the
    header and then each episode as its own gzip member, flushed when the episode ends."""

    def __init__(self, session, path: str | os.PathLike, flag: str = "record path") -> None:
        self.path = check_output_path(path, flag)
        self._tmp = self.path.with_name(self.path.name + ".part")
        try:
            self._file = open(self._tmp, "wb")  # noqa: SIM115 - closed by close()
        except OSError as exc:
            raise ValueError(f"{flag} {self.path}: cannot write {self._tmp} ({exc})") from None
        self._member = None
        self.frames = 0
        self.episodes = 0
        self.nonfinite = 0
        """Entries written with a non-finite number replaced by null (a file holds none)."""
        hello = {k: v for k, v in session.hello().items() if k not in ("type", "mode")}
        self._write({"format": FORMAT, "version": VERSION, **hello})
        self._end_member()
        session.recorder = self
        self.scene(session.episode, session.scene_message()["scene"])
        if session.last_frame is not None:
            self.frame(session.last_frame)

    def _write(self, obj: dict[str, Any]) -> None:
        try:
            text = json.dumps(obj, separators=(",", ":"), allow_nan=False)
        except ValueError:  # a NaN or an infinity (a diverging flight): written as null
            self.nonfinite += 1
            text = json.dumps(_nulled(obj), separators=(",", ":"), allow_nan=False)
        line = text.encode("utf-8") + b"\n"
        if self._member is None:
            self._member = zlib.compressobj(6, zlib.DEFLATED, _GZIP)
        self._file.write(self._member.compress(line))

    def _end_member(self) -> None:
        """Finish the gzip member being written and push it to the disk."""
        if self._member is not None:
            self._file.write(self._member.flush())
            self._member = None
            self._file.flush()
            os.fsync(self._file.fileno())

    def scene(self, episode: int, scene: dict[str, Any]) -> None:
        self._write({"kind": "scene", "episode": episode, "scene": scene})

    def frame(self, frame: dict[str, Any]) -> None:
        self._write({"kind": "frame", **{k: v for k, v in frame.items() if k not in _LIVE_ONLY}})
        self.frames += 1

    def episode(self, record: dict[str, Any]) -> None:
        self._write({"kind": "episode", "record": record})
        self._end_member()  # the episode is complete on disk from here on
        self.episodes += 1

    def close(self) -> Path:
        """Finish the file (the episode under way as a last member) and rename it into place."""
        if not self._file.closed:
            try:
                self._end_member()
            finally:
                self._file.close()
            os.replace(self._tmp, self.path)
        return self.path


def _nulled(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by ``None``."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _nulled(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_nulled(v) for v in obj]
    return obj


# ------------------------------------------------------------------ reading
class _NonFinite(ValueError):
    pass


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # 1e999 parses to inf
        raise _NonFinite(text)
    return value


def _reject_constant(name: str) -> None:  # NaN, Infinity, -Infinity
    raise _NonFinite(name)


def _nonfinite_field(obj: Any, where: str = "") -> str | None:
    """The path (``a.b[2]``) of the first non-finite number in ``obj``, or ``None``."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return where or "(the entry)"
    if isinstance(obj, dict):
        items = obj.items()
    else:
        items = enumerate(obj) if isinstance(obj, list) else []
    for key, value in items:
        sub = f"{where}[{key}]" if isinstance(key, int) else (f"{where}.{key}" if where else key)
        found = _nonfinite_field(value, sub)
        if found is not None:
            return found
    return None


def _lines(path: Path):
    """Yield ``(line number, bytes)`` of each complete gzip member of ``path``, streamed and
    bounded; return (StopIteration value) the bytes of an unfinished last member."""
    total = 0
    number = 0
    members = 0
    with open(path, "rb") as f:
        inflate = zlib.decompressobj(_GZIP)
        started = 0  # bytes fed into the member being read
        partial = bytearray()  # the unfinished line of that member
        pending: list[bytes] = []  # its complete lines (yielded when the member is whole)
        while chunk := f.read(_READ_CHUNK):
            while chunk:
                try:
                    out = inflate.decompress(chunk, _READ_CHUNK)
                except zlib.error as exc:
                    if members == 0:
                        raise ValueError(
                            f"{path} is not a gzip-compressed {FORMAT} file ({exc})"
                        ) from None
                    raise ValueError(
                        f"{path}: damaged data in the gzip member after line {number} ({exc})"
                    ) from None
                consumed = len(chunk) - len(inflate.unconsumed_tail or inflate.unused_data)
                started += consumed
                total += len(out)
                if total > MAX_DECOMPRESSED_BYTES:
                    raise ValueError(
                        f"{path} inflates to more than {MAX_DECOMPRESSED_BYTES // 2**20} MiB "
                        "(MAX_DECOMPRESSED_BYTES): not read"
                    )
                if b"\n" in out:
                    *complete, rest = (bytes(partial) + out).split(b"\n")
                    partial = bytearray(rest)
                else:  # a long line grows in place (no copy of all of it per chunk)
                    complete = []
                    partial += out
                if len(partial) > MAX_LINE_BYTES:
                    raise ValueError(
                        f"{path}, line {number + len(pending) + 1} is longer than "
                        f"{MAX_LINE_BYTES // 2**20} MiB (MAX_LINE_BYTES): not read"
                    )
                pending.extend(complete)
                if inflate.eof:
                    if partial:
                        raise ValueError(
                            f"{path}: a gzip member ends inside line {number + len(pending) + 1}"
                        )
                    for line in pending:
                        number += 1
                        yield number, line
                    members += 1
                    pending, started = [], 0
                    chunk = inflate.unused_data
                    inflate = zlib.decompressobj(_GZIP)
                else:
                    chunk = inflate.unconsumed_tail
        return started


def load_recording(path: str | os.PathLike) -> Recording:
    """Read a recording; ``ValueError`` naming the file, line and field for anything wrong (a
    wrong format or version, a damaged or oversized file, a bad entry). A file cut short loads
    the episodes that were complete before the cut."""
    path = Path(path)
    try:
        return _load(path)
    except OSError as exc:
        raise ValueError(f"cannot read the recording {path} ({exc.strerror or exc})") from None
    except RecursionError:
        raise ValueError(f"{path}: an entry is nested too deeply") from None


def _load(path: Path) -> Recording:
    lines = _lines(path)
    rec: Recording | None = None
    frame_episode: dict[int, int] = {}
    while True:
        try:
            number, raw = next(lines)
        except StopIteration as stop:
            skipped = stop.value or 0
            break
        obj = _parse(path, number, raw, len(rec.frames) if rec else None)
        if rec is None:
            rec = Recording(header=_check_header(path, obj))
            continue
        _add_entry(path, number, obj, rec, frame_episode)
    if rec is None:
        raise ValueError(
            f"{path} holds no complete {FORMAT} header (empty, or cut short in its first line)"
        )
    rec.skipped_bytes = skipped
    return rec


def _parse(path: Path, number: int, raw: bytes, frame_index: int | None) -> Any:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}, line {number}: not UTF-8 text") from None
    try:
        return json.loads(text, parse_float=_finite_float, parse_constant=_reject_constant)
    except _NonFinite:
        obj = json.loads(text)
        where = _nonfinite_field(obj) or "?"
        if number == 1:
            what = "the header"
        elif isinstance(obj, dict) and obj.get("kind") == "frame":
            what = f"frame {frame_index} (episode {obj.get('episode')!r})"
        elif isinstance(obj, dict):
            what = f"the {obj.get('kind')!r} entry of episode {obj.get('episode')!r}"
        else:
            what = "the entry"
        raise ValueError(
            f"{path}, line {number}: {what} has a non-finite number (NaN or infinity) in "
            f"field {where!r}"
        ) from None
    except (ValueError, RecursionError):
        what = "a JSON header" if number == 1 else "a JSON recording entry"
        raise ValueError(f"{path}, line {number}: not {what}") from None


def _check_header(path: Path, header: Any) -> dict[str, Any]:
    if not isinstance(header, dict):
        raise ValueError(f"{path}: the first line is not a JSON header object")
    if header.get("format") != FORMAT:
        raise ValueError(f"{path} is not a {FORMAT} file (format {header.get('format')!r})")
    version = header.get("version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise ValueError(
            f"{path} has {FORMAT} version {version!r}; this uavrl reads "
            f"versions {', '.join(map(str, READABLE_VERSIONS))}"
        )
    if version == 1:  # urban pursuit only, played at its agent rate
        header.setdefault("task", _V1_TASK)
        header.setdefault("rate_hz", header.get("agent_hz", 30.0))
    try:
        task_name(header.get("task"))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: {exc}") from None
    if "rate_hz" not in header:
        raise ValueError(f"{path}: the header has no 'rate_hz' (steps per second of playback)")
    try:
        check_rate_hz(header["rate_hz"], "the header's 'rate_hz'")
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    for key in ("policy", "task"):
        if key in header and not isinstance(header[key], str):
            raise ValueError(f"{path}: the header's {key!r} must be a string")
    return header


def _count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**53


def _add_entry(path: Path, number: int, obj: Any, rec: Recording, frame_episode) -> None:
    where = f"{path}, line {number}"
    if not isinstance(obj, dict) or not isinstance(obj.get("kind"), str):
        raise ValueError(f"{where}: not a recording entry (an object with a 'kind')")
    kind = obj.pop("kind")
    if kind == "scene":
        if not _count(obj.get("episode")):
            raise ValueError(f"{where}: a scene needs 'episode', an integer >= 0")
        if not isinstance(obj.get("scene"), dict):
            raise ValueError(f"{where}: the scene of episode {obj['episode']} has no 'scene' dict")
        rec.scenes[obj["episode"]] = obj["scene"]
    elif kind == "frame":
        index = len(rec.frames)
        for key in ("episode", "step"):
            if not _count(obj.get(key)):
                raise ValueError(f"{where}: frame {index} needs {key!r}, an integer >= 0")
        if obj["episode"] not in rec.scenes:
            raise ValueError(f"{where}: frame {index} of episode {obj['episode']} has no scene")
        rec.frames.append(obj)
    elif kind == "episode":
        if not isinstance(obj.get("record"), dict):
            raise ValueError(f"{where}: an episode entry needs a 'record' object")
        rec.episodes.append(obj["record"])
    else:
        raise ValueError(f"{where}: unknown entry kind {kind!r}")


# ------------------------------------------------------------------ commands
class _StopSignals:
    """While active (main thread only): SIGTERM, SIGHUP and SIGINT only note themselves, so the
    recording loop can stop between steps and finish the file; :meth:`restore` puts the old
    handlers back and :meth:`deliver` then lets the signal do what it would have done. A signal
    that was ignored (``nohup``) stays ignored."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._old: dict[int, Any] = {}
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in STOP_SIGNALS:
            old = signal.getsignal(sig)
            if old is signal.SIG_IGN or old is None:
                continue
            self._old[sig] = old
            signal.signal(sig, self._note)

    def _note(self, signum, frame) -> None:
        if self.received is None:
            self.received = signum

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}

    def deliver(self) -> None:
        if self.received is None:
            return
        handler = signal.getsignal(self.received)
        if callable(handler):
            handler(self.received, None)  # SIGINT: KeyboardInterrupt, as before
        elif handler is signal.SIG_DFL:
            signal.signal(self.received, signal.SIG_DFL)
            os.kill(os.getpid(), self.received)


def record_episodes(
    policy_spec: str | None,
    episodes: int,
    out_path: str | os.PathLike,
    seed: int | None = 0,
    max_steps: int | None = None,
    task: str = "urban-pursuit",
    options: dict[str, Any] | None = None,
) -> Path:
    """Fly ``episodes`` episodes of ``policy_spec`` on ``task`` (no human, as fast as the CPU
    allows) and write them to ``out_path``; ``max_steps`` caps the total steps (for tests).
    ``task`` and ``options`` as for :class:`uavrl.viewer.session.PlaySession`. Prints a line per
    finished episode. Returns the path.

    ``out_path`` is checked before anything is flown (``ValueError`` naming ``--out``). On
    SIGTERM, SIGHUP or Ctrl-C the file is finished with every episode so far (the interrupted
    one last, unfinished) and renamed into place; then the signal takes its usual course.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"--episodes must be an integer >= 1, got {episodes!r}")
    check_output_path(out_path, "--out")
    session = PlaySession(policy_spec, seed=seed, task=task, options=options)
    session.on_episode = lambda record: print(
        f"episode {record['episode']}/{episodes}: {record['outcome']}", flush=True
    )
    signals = _StopSignals()
    try:
        recorder = Recorder(session, out_path, "--out")
        steps = 0
        try:
            while (
                session.stats.episodes < episodes
                and (max_steps is None or steps < max_steps)
                and signals.received is None
            ):
                session.tick()
                steps += 1
        finally:
            session.recorder = None
            path = recorder.close()
    finally:
        signals.restore()
    if signals.received is not None:
        name = signal.Signals(signals.received).name
        print(
            f"uavrl record: stopped by {name}; {recorder.episodes} complete episode(s) "
            f"written to {path}",
            file=sys.stderr,
            flush=True,
        )
        signals.deliver()
    return path


def serve_replay(
    path: str | os.PathLike,
    port: int = 8765,
    host: str = "127.0.0.1",
    open_browser: bool = False,
) -> None:
    """Serve the viewer in replay mode for the recording at ``path`` (blocks until Ctrl-C).

    ``ValueError`` (naming the flag or the file) for a port outside [0, 65535], a host that
    cannot be listened on, or a recording that cannot be replayed (see :func:`load_recording`;
    its ``rate_hz`` must be in (0, MAX_RATE_HZ])."""
    check_listen_address(host, port)
    recording = load_recording(path)
    if recording.skipped_bytes:
        print(
            f"{path} was cut short: an unfinished episode at its end "
            f"({recording.skipped_bytes} bytes) is skipped",
            flush=True,
        )
    try:
        session = ReplaySession(recording)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    run_blocking(session, port, host, open_browser)


__all__ = [
    "FORMAT",
    "MAX_DECOMPRESSED_BYTES",
    "MAX_LINE_BYTES",
    "MAX_RATE_HZ",
    "VERSION",
    "Recorder",
    "Recording",
    "check_output_path",
    "load_recording",
    "record_episodes",
    "serve_replay",
]
