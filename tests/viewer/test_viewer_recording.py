"""Recording round trip and replay play/pause/seek (session level and over a WebSocket)."""

from __future__ import annotations

import asyncio
import gzip
import json

import pytest
from viewer_helpers import connect, guarded

from uavrl.viewer.protocol import MessageError
from uavrl.viewer.recording import FORMAT, VERSION, Recorder, load_recording, record_episodes
from uavrl.viewer.session import PlaySession, ReplaySession
from uavrl.viewer.webserver import start_server


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two short episodes flown by hand: 40 steps, an R reset, 30 steps."""
    path = tmp_path_factory.mktemp("rec") / "flight.uavrl.gz"
    session = PlaySession("baseline", seed=11, options={"density": 30.0})
    recorder = Recorder(session, path)
    live = [session.last_frame]
    for step in range(70):
        if step == 40:
            session.handle({"type": "reset"})
        session.set_input(["forward"] if 10 <= step < 20 else [])
        for message in session.tick():
            if message["type"] == "frame":
                live.append(message)
    session.recorder = None
    recorder.close()
    return path, session, live


def test_recording_round_trip(recorded):
    path, session, live = recorded
    rec = load_recording(path)
    assert rec.header["format"] == FORMAT and rec.header["version"] == VERSION
    assert rec.header["task"] == "uavrl/UrbanPursuit-v0" and rec.header["agent_hz"] == 30.0
    assert len(rec.frames) == len(live) == 71
    keep = set(rec.frames[0])
    for mine, theirs in zip(rec.frames, live, strict=True):
        assert mine == {k: v for k, v in theirs.items() if k in keep}
    assert sorted(rec.scenes) == [1, 2]
    assert rec.scenes[1] == PlaySession("baseline", seed=11, options={"density": 30.0}).task.scene()
    assert [e["outcome"] for e in rec.episodes] == ["reset"]
    assert rec.episodes[0]["interventions"]["count"] == 1
    assert max(f["interventions"]["count"] for f in rec.frames) == 1
    assert path.stat().st_size < 400 * len(rec.frames)  # compact: well under 0.4 KB a step


def test_record_episodes_and_version_checks(tmp_path):
    out = record_episodes(None, episodes=1, out_path=tmp_path / "a.gz", max_steps=15)
    assert len(load_recording(out).frames) == 16
    bad = tmp_path / "future.gz"
    with gzip.open(bad, "wt") as f:
        f.write(json.dumps({"format": FORMAT, "version": VERSION + 1}) + "\n")
    with pytest.raises(ValueError, match="version"):
        load_recording(bad)
    with gzip.open(bad, "wt") as f:
        f.write(json.dumps({"format": "something-else", "version": 1}) + "\n")
    with pytest.raises(ValueError, match="not a uavrl-recording"):
        load_recording(bad)
    (tmp_path / "plain.txt").write_text("hello")
    with pytest.raises(ValueError, match="gzip"):
        load_recording(tmp_path / "plain.txt")


def test_replay_session_play_pause_seek(recorded):
    rec = load_recording(recorded[0])
    replay = ReplaySession(rec)
    first = replay.greeting()
    assert [m["type"] for m in first] == ["hello", "scene", "frame"]
    assert first[0]["mode"] == "replay" and first[0]["length"] == 71
    replay.tick()
    assert replay.index == 1
    replay.handle({"type": "pause"})
    replay.tick()
    assert replay.index == 1
    replay.handle({"type": "seek", "index": 50})
    out = replay.tick()
    assert [m["type"] for m in out] == ["scene", "frame"]  # jumped into episode 2
    assert out[-1]["replay"] == {"index": 50, "length": 71, "playing": False}
    assert out[-1]["drone_position"] == rec.frames[50]["drone_position"]
    with pytest.raises(MessageError):
        replay.handle({"type": "seek", "index": 71})
    replay.handle({"type": "play"})
    replay.tick()
    assert replay.index == 51


async def recv_until(ws, predicate) -> dict:
    """The first message (parsed) for which ``predicate`` holds (under the hang guard)."""

    async def receive() -> dict:
        while not predicate(msg := json.loads(await ws.recv())):
            pass
        return msg

    return await guarded(receive(), "the expected message")


def test_replay_seek_over_websocket(recorded):
    rec = load_recording(recorded[0])

    async def main():
        handle = await start_server(ReplaySession(rec))
        try:
            async with connect(handle.ws_url) as ws:
                await ws.send('{"type": "pause"}')
                await ws.send('{"type": "seek", "index": 33}')
                msg = await recv_until(
                    ws, lambda m: m["type"] == "frame" and m["replay"]["index"] == 33
                )
                assert msg["drone_position"] == rec.frames[33]["drone_position"]
                await ws.send('{"type": "seek", "index": 9999}')
                msg = await recv_until(ws, lambda m: m["type"] == "error")
                assert msg["code"] == "bad_field"
        finally:
            await handle.close()

    asyncio.run(main())
