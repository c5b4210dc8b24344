"""``uavrl play``: a live play session on the viewer's web server, recorded when asked.

The server itself (static page, WebSocket, tick loop, :func:`~uavrl.viewer.webserver.
start_server`, :func:`~uavrl.viewer.webserver.run_blocking`) is :mod:`uavrl.viewer.webserver`;
this module puts a :class:`~uavrl.viewer.session.PlaySession` (and a
:class:`~uavrl.viewer.recording.Recorder`) on it. Imports go one way: ``server`` uses
``recording``, ``session`` and ``webserver``; none of them imports ``server``.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from uavrl.viewer.recording import Recorder, check_output_path
from uavrl.viewer.session import PlaySession
from uavrl.viewer.webserver import check_listen_address, run_blocking


def serve_play(
    policy_spec: str | None,
    port: int,
    host: str = "127.0.0.1",
    open_browser: bool = False,
    record_path: str | os.PathLike | None = None,
    seed: int | None = None,
    task: str = "urban-pursuit",
    options: dict[str, Any] | None = None,
) -> None:
    """``uavrl play TASK``: fly ``policy_spec`` (or none) live; blocks until Ctrl-C.

    ``task`` is a CLI task name or Gymnasium id (urban pursuit, attitude tracking, IoT
    collection), ``options`` its env options (attitude ``change``, IoT ``layout``); see
    :class:`uavrl.viewer.session.PlaySession`. Prints one line per finished episode (outcome,
    interventions); ``record_path`` also writes the session as a recording (see
    :mod:`uavrl.viewer.recording`).

    ``port``, ``host`` and ``record_path`` are checked before the session is built
    (``ValueError`` naming the flag: a port outside [0, 65535], a host that cannot be listened
    on, a recording path in a missing folder or naming a folder).
    """
    check_listen_address(host, port)
    if record_path is not None:
        check_output_path(record_path, "record_path")
    torch.set_num_threads(1)  # tiny tensors: threads only add latency
    session = PlaySession(policy_spec, seed=seed, task=task, options=options)
    recorder = Recorder(session, record_path, "record_path") if record_path is not None else None
    session.on_episode = lambda record: print(f"episode {record}", flush=True)
    try:
        run_blocking(session, port, host, open_browser)
    finally:
        if recorder is not None:
            session.recorder = None
            print(f"recording written to {recorder.close()}", flush=True)
