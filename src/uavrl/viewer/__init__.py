"""Browser viewer: a local server streams a task's simulation to a three.js page.

Tasks shown (each env exposes the scene protocol ``scene(row)`` / ``frame(row)``, see
:mod:`uavrl.viewer.tasks`): urban pursuit, attitude tracking and IoT collection, each with a
keyboard takeover at 1.25x authority.

Entry points (imported lazily so ``import uavrl`` stays light):

* :func:`uavrl.viewer.server.serve_play` -- ``uavrl play TASK`` (live, keyboard takeover)
* :func:`uavrl.viewer.server.start_server` -- the same server as an awaitable handle (tests)
* :func:`uavrl.viewer.recording.record_episodes` / :func:`uavrl.viewer.recording.serve_replay`

See docs/viewer.md for the scene protocol, the message schema, the key maps and the blending
rule.
"""
