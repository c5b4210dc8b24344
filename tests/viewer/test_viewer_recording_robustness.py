"""Recordings under stress: a signal during ``uavrl record``, a file cut at any byte, a gzip
bomb, non-finite numbers, missing fields, a bad playback rate, a bad ``--out``, ``--port`` or
``--host``. Each must end in a valid file or in a ``ValueError`` that names the problem (the
CLI's ``uavrl: error: ...``, exit status 2), never in a traceback.

Waits are on events (a line the recorder printed, the process's exit), bounded only by the
hang guard (:data:`viewer_helpers.HANG_GUARD_S`).
"""

from __future__ import annotations

import gzip
import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import tracemalloc
import urllib.error
import urllib.request
import zlib
from pathlib import Path

import pytest
from viewer_helpers import HANG_GUARD_S

from uavrl.cli import main as cli_main
from uavrl.viewer import recording
from uavrl.viewer.protocol import MAX_RATE_HZ
from uavrl.viewer.recording import (
    MAX_LINE_BYTES,
    Recorder,
    Recording,
    load_recording,
    record_episodes,
    serve_replay,
)
from uavrl.viewer.session import PlaySession, ReplaySession
from uavrl.viewer.webserver import check_listen_address, run_blocking, three_dir

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """Three finished episodes (12 steps each, ended by R) and a fourth one under way."""
    path = tmp_path_factory.mktemp("rec") / "flight.uavrl.gz"
    session = PlaySession(None, seed=3, options={"density": 20.0})
    recorder = Recorder(session, path)
    for episode in range(4):
        for _ in range(12 if episode < 3 else 5):
            session.tick()
        if episode < 3:
            session.handle({"type": "reset"})
            session.tick()
    session.recorder = None
    recorder.close()
    return path


def gzip_members(data: bytes) -> list[bytes]:
    """The inflated contents of each gzip member of ``data`` (an independent reader)."""
    members, pos = [], 0
    while pos < len(data):
        inflate = zlib.decompressobj(31)
        members.append(inflate.decompress(data[pos:]))
        assert inflate.eof
        pos = len(data) - len(inflate.unused_data)
        members[-1] = (members[-1], pos)
    return members


# ---------------------------------------------------------------- signals
class _Lines:
    """A child process's stdout, line by line, on a reader thread (waits are hang-guarded)."""

    def __init__(self, stream) -> None:
        self.lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.put(line)
        self.lines.put(None)

    def wait_for(self, prefix: str) -> str:
        while True:
            try:
                line = self.lines.get(timeout=HANG_GUARD_S)
            except queue.Empty:
                raise AssertionError(f"hung: no {prefix!r} line in {HANG_GUARD_S:.0f} s") from None
            if line is None:
                raise AssertionError(f"the recorder exited before printing {prefix!r}")
            if line.startswith(prefix):
                return line


def _default_signals() -> None:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_recording_survives_sigterm_and_sighup(tmp_path, signum):
    out = tmp_path / "flight.uavrl.gz"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    command = [sys.executable, "-m", "uavrl.cli", "record", "urban-pursuit", "--policy"]
    command += ["baseline", "--density", "0", "--episodes", "1000", "--out", str(out)]
    child = subprocess.Popen(
        command,
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_signals,  # even when the test run itself ignores SIGHUP (nohup)
    )
    try:
        _Lines(child.stdout).wait_for("episode 1/1000")  # episode 1 is on disk now
        child.send_signal(signum)
        _, stderr = child.communicate(timeout=HANG_GUARD_S)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signum, stderr  # the signal took its course, after the file
    assert f"stopped by {signal.Signals(signum).name}" in stderr
    assert "Traceback" not in stderr
    assert out.is_file() and not out.with_name(out.name + ".part").exists()
    rec = load_recording(out)
    assert rec.skipped_bytes == 0  # finished properly, not merely cut
    assert len(rec.episodes) >= 1
    assert [e["episode"] for e in rec.episodes] == list(range(1, len(rec.episodes) + 1))
    for record in rec.episodes:  # each complete: its scene, its frames, its record
        frames = [f for f in rec.frames if f["episode"] == record["episode"]]
        assert record["episode"] in rec.scenes and frames
        assert record["outcome"] in ("success", "collision", "timeout", "out_of_bounds", "reset")
    assert f"{len(rec.episodes)} complete episode(s)" in stderr


def test_a_killed_recorder_leaves_a_part_file_with_its_finished_episodes(flight, tmp_path):
    """SIGKILL cannot be caught: the ``.part`` file still loads up to its last episode (the
    episode under way when it was cut is skipped)."""
    data = flight.read_bytes()
    members = gzip_members(data)
    cut = members[2][1] + (members[3][1] - members[2][1]) // 2  # inside episode 3
    part = tmp_path / "killed.uavrl.gz.part"
    part.write_bytes(data[:cut])
    rec = load_recording(part)
    assert [e["episode"] for e in rec.episodes] == [1, 2]
    assert rec.skipped_bytes == cut - members[2][1]


# ---------------------------------------------------------------- a file cut at any byte
def test_a_recording_cut_at_any_byte_loads_the_episodes_complete_before_the_cut(flight, tmp_path):
    data = flight.read_bytes()
    full = load_recording(flight)
    members = gzip_members(data)
    assert len(members) == 5  # the header, 3 finished episodes, the one under way
    assert [e["episode"] for e in full.episodes] == [1, 2, 3]
    frames_per_member = [m.count(b'"kind":"frame"') for m, _ in members]
    ends = [end for _, end in members]
    cut_file = tmp_path / "cut.uavrl.gz"
    offsets = sorted(
        set(range(0, len(data) + 1, 3))
        | {e + d for e in ends for d in range(-12, 13) if 0 <= e + d <= len(data)}
    )
    outcomes = {"loaded": 0, "refused": 0}
    for cut in offsets:
        cut_file.write_bytes(data[:cut])
        whole = sum(end <= cut for end in ends)  # members complete before the cut
        try:
            rec = load_recording(cut_file)
        except ValueError as exc:
            assert whole == 0, (cut, exc)  # only a cut inside the header is refused
            assert str(cut_file) in str(exc)
            outcomes["refused"] += 1
            continue
        outcomes["loaded"] += 1
        assert whole >= 1, cut
        assert rec.header == full.header
        assert rec.episodes == full.episodes[: min(whole - 1, 3)], cut
        assert rec.frames == full.frames[: sum(frames_per_member[:whole])], cut
        assert rec.skipped_bytes == cut - ends[whole - 1], cut
    assert outcomes["refused"] > 0 and outcomes["loaded"] > 0


def test_damaged_bytes_give_a_value_error_naming_the_file(flight, tmp_path):
    data = bytearray(flight.read_bytes())
    members = gzip_members(bytes(data))
    bad = tmp_path / "damaged.uavrl.gz"
    for pos in range(members[0][1] + 20, members[1][1] - 10, 7):  # inside episode 1's data
        damaged = bytearray(data)
        damaged[pos] ^= 0xFF
        bad.write_bytes(bytes(damaged))
        try:
            rec = load_recording(bad)
        except ValueError as exc:
            assert str(bad) in str(exc)
        else:  # a flip deflate cannot see is caught by the member's CRC, or it is in a name
            assert isinstance(rec, Recording)


# ---------------------------------------------------------------- bombs
def _header(flight) -> dict:
    return load_recording(flight).header


def test_a_gzip_bomb_is_rejected_while_it_is_streamed(flight, tmp_path):
    """512 MiB of one line in a ~0.5 MB file: refused at MAX_LINE_BYTES, never inflated."""
    bomb = tmp_path / "bomb.uavrl.gz"
    deflate = zlib.compressobj(9, zlib.DEFLATED, 31)
    with open(bomb, "wb") as f:
        f.write(deflate.compress(json.dumps(_header(flight)).encode() + b"\n"))
        block = b" " * 2**20
        for _ in range(512):
            f.write(deflate.compress(block))
        f.write(deflate.flush())
    assert bomb.stat().st_size < 2**20
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match="MAX_LINE_BYTES") as info:
            load_recording(bomb)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert str(bomb) in str(info.value)
    assert peak < 4 * MAX_LINE_BYTES, peak  # bounded by the line cap, not the 512 MiB


def test_the_total_inflated_size_is_capped(flight, tmp_path, monkeypatch):
    """Many short valid lines: refused once the JSON passes MAX_DECOMPRESSED_BYTES (set to
    1 MiB here so the test stays small)."""
    monkeypatch.setattr(recording, "MAX_DECOMPRESSED_BYTES", 2**20)
    full = load_recording(flight)
    path = tmp_path / "long.uavrl.gz"
    with gzip.open(path, "wt") as f:
        f.write(json.dumps(full.header) + "\n")
        f.write(json.dumps({"kind": "scene", "episode": 1, "scene": full.scenes[1]}) + "\n")
        line = json.dumps({"kind": "frame", **full.frames[0]}) + "\n"
        for _ in range(2 * 2**20 // len(line)):
            f.write(line)
    with pytest.raises(ValueError, match="MAX_DECOMPRESSED_BYTES"):
        load_recording(path)


# ---------------------------------------------------------------- entries
def write_recording(path: Path, header: dict, *lines: str) -> Path:
    with gzip.open(path, "wt", encoding="utf-8") as f:
        f.write(json.dumps(header) + "\n")
        for line in lines:
            f.write(line + "\n")
    return path


SCENE = '{"kind": "scene", "episode": 1, "scene": {"task": "uavrl/UrbanPursuit-v0"}}'


@pytest.mark.parametrize(
    ("line", "words"),
    [
        ('{"kind":"frame","episode":1,"step":0,"drone_position":[0,NaN,0]}',
         ["frame 1", "episode 1", "drone_position[1]"]),
        ('{"kind":"frame","episode":1,"step":0,"speed":1e999}', ["frame 1", "speed"]),
        ('{"kind":"frame","episode":1,"step":0,"stats":{"x":-Infinity}}', ["frame 1", "stats.x"]),
        ('{"kind":"episode","record":{"return":Infinity}}', ["record.return"]),
    ],
)  # fmt: skip
def test_non_finite_numbers_are_refused_naming_episode_frame_and_field(
    flight, tmp_path, line, words
):
    good = '{"kind":"frame","episode":1,"step":0}'
    path = write_recording(tmp_path / "nan.uavrl.gz", _header(flight), SCENE, good, line)
    with pytest.raises(ValueError, match="non-finite") as info:
        load_recording(path)
    message = str(info.value)
    assert str(path) in message and "line 4" in message
    for word in words:
        assert word in message, (word, message)


@pytest.mark.parametrize(
    ("lines", "words"),
    [
        (['{"episode": 1}'], ["line 2", "kind"]),
        (['"just a string"'], ["line 2", "kind"]),
        (['{"kind": "scene", "scene": {}}'], ["line 2", "'episode'"]),
        (['{"kind": "scene", "episode": 1}'], ["line 2", "'scene'"]),
        ([SCENE, '{"kind": "frame", "step": 0}'], ["line 3", "frame 0", "'episode'"]),
        ([SCENE, '{"kind": "frame", "episode": 1}'], ["line 3", "frame 0", "'step'"]),
        ([SCENE, '{"kind": "frame", "episode": true, "step": 0}'], ["frame 0", "'episode'"]),
        ([SCENE, '{"kind": "frame", "episode": 2, "step": 0}'], ["episode 2", "no scene"]),
        ([SCENE, '{"kind": "episode"}'], ["line 3", "'record'"]),
        ([SCENE, '{"kind": "warp"}'], ["line 3", "warp"]),
        ([SCENE, "{not json"], ["line 3", "JSON"]),
        (["[" * 100000], ["line 2"]),
    ],
)
def test_missing_or_ill_typed_fields_are_value_errors(flight, tmp_path, lines, words):
    path = write_recording(tmp_path / "bad.uavrl.gz", _header(flight), *lines)
    with pytest.raises(ValueError) as info:
        load_recording(path)
    message = str(info.value)
    assert str(path) in message
    for word in words:
        assert word in message, (word, message)


@pytest.mark.parametrize("rate", [0, -1, 0.0, MAX_RATE_HZ * 1.01, 1e6, "30", True, None])
def test_the_playback_rate_is_bounded_at_load_and_at_serve(flight, tmp_path, rate):
    header = {**_header(flight), "rate_hz": rate}
    if rate is None:
        del header["rate_hz"]
    path = write_recording(tmp_path / "rate.uavrl.gz", header, SCENE)
    with pytest.raises(ValueError, match="rate_hz") as info:
        load_recording(path)
    assert str(path) in str(info.value)
    if rate is None:
        return  # by hand, a header without rate_hz plays at its agent_hz
    # A recording built by hand (not loaded) is refused by the replay session and the server.
    frames = [{"episode": 1, "step": 0}]
    rec = Recording(header=header, scenes={1: {}}, frames=frames)
    with pytest.raises(ValueError, match="rate_hz"):
        ReplaySession(rec)

    class _Session:
        rate_hz = rate

    with pytest.raises(ValueError, match="rate_hz"):
        run_blocking(_Session(), port=0)


def test_the_highest_allowed_rate_loads(flight, tmp_path):
    header = {**_header(flight), "rate_hz": MAX_RATE_HZ}
    frame = '{"kind":"frame","episode":1,"step":0}'
    rec = load_recording(write_recording(tmp_path / "fast.uavrl.gz", header, SCENE, frame))
    assert ReplaySession(rec).rate_hz == MAX_RATE_HZ


def test_a_recording_without_frames_is_refused_by_replay_naming_the_file(flight, tmp_path):
    path = write_recording(tmp_path / "empty.uavrl.gz", _header(flight), SCENE)
    with pytest.raises(ValueError, match="no frames") as info:
        serve_replay(path, port=0)
    assert str(path) in str(info.value)


# ---------------------------------------------------------------- --out, --port, --host
def test_record_out_is_checked_before_anything_is_flown(tmp_path, monkeypatch, capsys):
    def no_flight(*args, **kwargs):
        raise AssertionError("the flight started before --out was checked")

    monkeypatch.setattr(recording, "PlaySession", no_flight)
    for out, words in [
        (tmp_path / "missing" / "a.uavrl.gz", ["--out", "does not exist"]),
        (tmp_path, ["--out", "is a folder"]),
    ]:
        with pytest.raises(ValueError) as info:
            record_episodes(None, 1, out)
        for word in words:
            assert word in str(info.value)
        # The CLI: one line and exit status 2, no traceback.
        with pytest.raises(SystemExit) as status:
            cli_main(["record", "urban-pursuit", "--policy", "none", "--out", str(out)])
        assert status.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("uavrl: error: --out") and "Traceback" not in err


def test_port_and_host_are_checked_with_clear_errors(flight, capsys):
    for port in (-1, 65536, 10**6, True, "80"):
        with pytest.raises(ValueError, match=r"--port must be an integer in \[0, 65535\]"):
            check_listen_address("127.0.0.1", port)
    for host in ("no-such-host.invalid", "256.1.1.1", "", "192.0.2.1"):
        with pytest.raises(ValueError, match="--host"):
            check_listen_address(host, 0)
    with socket.socket() as taken:  # a port something else already listens on
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(ValueError, match=f"--port {port}: cannot listen"):
            check_listen_address("127.0.0.1", port)
        with pytest.raises(SystemExit) as status:
            cli_main(["replay", str(flight), "--port", str(port)])
        assert status.value.code == 2
        assert capsys.readouterr().err.startswith("uavrl: error: --host 127.0.0.1 --port")
    for argv in (["--port", "70000"], ["--host", "no-such-host.invalid"]):
        with pytest.raises(SystemExit) as status:
            cli_main(["replay", str(flight), *argv])
        assert status.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("uavrl: error: --") and "Traceback" not in err


@pytest.mark.skipif(
    not (three_dir() / "three.module.js").is_file(), reason="three.js not installed (npm install)"
)
def test_replay_off_loopback_prints_its_token_url_and_stops_on_sigterm(flight):
    """``uavrl replay --host 0.0.0.0``: the printed URL carries the token and opens the page;
    the page without it is refused; SIGTERM stops the server cleanly (exit status 0)."""
    command = [sys.executable, "-m", "uavrl.cli", "replay", str(flight), "--host", "0.0.0.0"]
    command += ["--port", "0"]
    child = subprocess.Popen(
        command,
        cwd=REPO,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_signals,
    )
    try:
        lines = _Lines(child.stdout)
        url = lines.wait_for("uavrl viewer: ").split()[2]
        other = lines.wait_for("  from another machine: ").split()[3]
        assert url.startswith("http://127.0.0.1:") and "/?token=" in url
        token = url.split("?token=")[1]
        assert len(token) >= 24 and other.endswith(f"/?token={token}")
        with urllib.request.urlopen(url, timeout=HANG_GUARD_S) as response:
            assert response.status == 200 and b"<canvas" in response.read()
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(url.split("?")[0], timeout=HANG_GUARD_S)
        assert refused.value.code == 403
        child.send_signal(signal.SIGTERM)
        _, stderr = child.communicate(timeout=HANG_GUARD_S)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 0 and "Traceback" not in stderr, stderr


def test_a_non_finite_number_in_a_live_frame_is_recorded_as_null(tmp_path):
    """A diverging flight's NaN must not abort the recording (json refuses it): that entry
    is written with null there, counted, and the file stays loadable."""
    session = PlaySession(None, seed=4, options={"density": 0.0})
    recorder = Recorder(session, tmp_path / "nan.uavrl.gz")
    session.tick()
    bad = {**session.last_frame, "speed": math.nan, "extra": [1.0, -math.inf]}
    recorder.frame(bad)
    session.tick()
    session.recorder = None
    rec = load_recording(recorder.close())
    assert recorder.nonfinite == 1
    assert rec.frames[2]["speed"] is None and rec.frames[2]["extra"] == [1.0, None]
    assert rec.frames[2]["step"] == bad["step"] and len(rec.frames) == 4
