"""Where trials run: a local process pool (default, no Ray needed) or Ray (local or a cluster).

A *trial* is one call ``trial_fn(spec) -> dict`` on a JSON-ready ``spec``: one batched env
and one learner, pinned to the CPUs (and GPU share) the backend gives it. Both backends run
the same function on the same specs and return ``{trial id: result}``; a trial that raises is
returned as ``{"status": "error", "error": ..., "traceback": ...}`` and never stops the
others.

* :class:`LocalBackend`: ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` start
  method (a fresh interpreter per worker: no forked torch threads), ``cpus // cpus_per_trial``
  workers. The workers never outlive the driver: a driver that is interrupted (Ctrl-C,
  SIGTERM) stops them, and a worker whose driver died (SIGKILL, out of memory) stops itself
  (:func:`_worker_init`); a stopped trial writes its checkpoint first, so the next run
  continues it.
* :class:`RayBackend`: ``ray.init()`` with ``num_cpus=cpus`` on this machine (loopback only:
  :func:`import_ray`),
  or ``address="auto"|"HOST:PORT"`` to join a running cluster; each trial is a Ray task
  declaring ``num_cpus=cpus_per_trial`` and, where CUDA is present, ``num_gpus=gpus_per_trial``
  (fractional: several trials share a GPU). Ray is an optional extra: ``pip install
  uavrl[ray]``.

Each trial sets ``torch.set_num_threads(cpus_per_trial)`` (:func:`pin_threads`) before any
work, under both backends, so that the same spec gives the same numbers under either.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

INSTALL_RAY = 'Ray is not installed; install it with: pip install "uavrl[ray]"'
BACKENDS = ("local", "ray")
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Set to ``0`` before Ray is first imported, Ray binds a runtime it starts to 127.0.0.1 (it
otherwise resolves even ``_node_ip_address="127.0.0.1"`` to the machine's external address)."""
ORPHAN_POLL_S = 0.5
"""How often a local worker checks that its driver is alive."""
ORPHAN_GRACE_S = 60.0
"""How long an orphaned worker's trial may take to write its checkpoint before the worker
exits regardless."""
ADDRESS_TIMEOUT_S = 3.0
"""How long ``--address HOST:PORT`` may take to accept a TCP connection before it is called
unreachable."""


def _worker_failure(spec: dict[str, object], what: str, exc: BaseException) -> dict[str, object]:
    """The result of a trial whose worker died before it could report (its own errors come
    back as results with their traceback)."""
    return {
        "id": spec["id"],
        "status": "error",
        "error": f"{what}: {type(exc).__name__}: {exc}",
        "traceback": "",
    }


@dataclass(frozen=True)
class Resources:
    """What the whole run may use and what each trial declares."""

    cpus: int
    """CPUs the run may use (local pool size x cpus_per_trial; Ray's ``num_cpus``)."""
    cpus_per_trial: int = 1
    """CPUs each trial declares; also its torch threads."""
    gpus_per_trial: float = 0.0
    """GPU share each trial declares (0 without CUDA; e.g. 0.25: four trials per GPU)."""

    def validate(self) -> Resources:
        for name in ("cpus", "cpus_per_trial"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(
                    f"--{name.replace('_', '-')} must be an integer >= 1, got {value!r}"
                )
        if self.cpus_per_trial > self.cpus:
            raise ValueError(
                f"--cpus-per-trial {self.cpus_per_trial} is more than --cpus {self.cpus}: no "
                "trial could ever be scheduled"
            )
        if not 0.0 <= self.gpus_per_trial <= 1.0:  # NaN fails too
            raise ValueError(f"--gpus-per-trial must be in [0, 1], got {self.gpus_per_trial}")
        return self

    @property
    def parallel(self) -> int:
        """Trials running at once on the CPUs given."""
        return max(1, self.cpus // self.cpus_per_trial)


def import_ray(local: bool):
    """``import ray``; ``local``: a runtime started here listens on loopback only (unless the
    user set :data:`LOOPBACK_ENV` or Ray was imported already). ``ValueError`` with the
    install line if Ray is missing."""
    if local and "ray" not in sys.modules:
        os.environ.setdefault(LOOPBACK_ENV, "0")
    try:
        import ray
    except ImportError:
        raise ValueError(INSTALL_RAY) from None
    return ray


def default_gpus_per_trial(parallel: int) -> float:
    """A fair GPU share per trial when CUDA is present (``1/parallel`` of one GPU), else 0."""
    try:
        import torch

        if torch.cuda.is_available():
            return round(1.0 / max(1, parallel), 4)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    return 0.0


def pin_threads(cpus: int) -> None:
    """Torch threads of this process = the CPUs its trial declared."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch

    torch.set_num_threads(max(1, int(cpus)))


_driver_pid: int | None = None
"""In a local worker: the pid of the driver that started it (:func:`_worker_init`)."""


def _guarded(trial_fn: Callable[[dict], dict], spec: dict, cpus: int) -> dict:
    """``trial_fn(spec)`` with threads pinned; an exception becomes an error result."""
    try:
        pin_threads(cpus)
        return trial_fn(spec)
    except KeyboardInterrupt:
        if _driver_pid is not None and os.getppid() != _driver_pid:
            os._exit(1)  # orphaned and stopped: its checkpoint is written, nobody waits
        raise
    except Exception as exc:  # noqa: BLE001 - a trial's failure is reported, not raised
        return {
            "id": spec.get("id"),
            "status": "error",
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
        }


def _stop_trial(signum: int, frame: object) -> None:
    """SIGTERM in a local worker: stop the trial as Ctrl-C stops ``uavrl train`` (the trainer
    writes its checkpoint, then the exception ends the trial); once only, so that a second
    signal cannot cut that checkpoint short."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def _watch_driver(driver_pid: int) -> None:
    """In a local worker: once the driver is gone (the worker re-parented), stop the trial
    and exit after :data:`ORPHAN_GRACE_S` at the latest."""
    while os.getppid() == driver_pid:
        time.sleep(ORPHAN_POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(ORPHAN_GRACE_S)
    os._exit(1)


def _worker_init(driver_pid: int) -> None:
    """Initializer of a local worker. A terminal's Ctrl-C reaches the whole process group;
    workers ignore SIGINT and let the driver stop them with SIGTERM (once), so a trial is
    stopped exactly once and has time to checkpoint."""
    global _driver_pid
    _driver_pid = driver_pid
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop_trial)
    threading.Thread(target=_watch_driver, args=(driver_pid,), daemon=True).start()


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """While open (in the main thread), SIGTERM to the driver raises KeyboardInterrupt, so
    ``kill PID`` stops a local run as Ctrl-C does instead of orphaning its workers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class LocalBackend:
    """A process pool on this machine (``spawn``); no Ray needed."""

    name = "local"

    def __init__(self, resources: Resources):
        self.resources = resources.validate()

    def describe(self) -> str:
        r = self.resources
        return f"local process pool: {r.parallel} worker(s) x {r.cpus_per_trial} CPU"

    def run(
        self,
        trial_fn: Callable[[dict], dict],
        specs: Iterable[dict],
        on_result: Callable[[dict], None] | None = None,
    ) -> dict[str, dict]:
        specs = list(specs)
        results: dict[str, dict] = {}
        if not specs:
            return results
        workers = min(self.resources.parallel, len(specs))
        context = multiprocessing.get_context("spawn")
        cpus = self.resources.cpus_per_trial
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=context,
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )
        try:
            with _sigterm_as_interrupt():
                futures = {pool.submit(_guarded, trial_fn, spec, cpus): spec for spec in specs}
                for future in as_completed(futures):
                    spec = futures[future]
                    try:
                        result = future.result()
                    except Exception as exc:  # noqa: BLE001 - a worker died (killed, OOM)
                        result = _worker_failure(spec, "worker process failed", exc)
                    results[spec["id"]] = result
                    if on_result is not None:
                        on_result(result)
        except BaseException:
            # interrupted: the running trials checkpoint and stop; queued ones never start
            for process in list(getattr(pool, "_processes", {}).values()):
                with contextlib.suppress(OSError):
                    os.kill(process.pid, signal.SIGTERM)
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return results

    def close(self) -> None:
        pass


def check_address(address: str, timeout_s: float = ADDRESS_TIMEOUT_S) -> str:
    """``address`` (``auto`` or ``HOST:PORT``) checked before Ray is asked to join it: a
    ``HOST:PORT`` must accept a TCP connection within ``timeout_s``; ``ValueError`` naming
    ``--address`` otherwise (no hang)."""
    address = address.strip()
    if address == "auto":
        return address
    host, sep, port_text = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(
            f"--address must be auto or HOST:PORT (e.g. 10.0.0.1:6379), got {address!r}"
        )
    try:
        with socket.create_connection((host, int(port_text)), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise ValueError(
            f"--address {address}: no Ray head reachable there within {timeout_s:g} s "
            f"({reason}); start one with `ray start --head --port={port_text}` or check the "
            "address"
        ) from None
    return address


class RayBackend:
    """Trials as Ray tasks, on a local Ray runtime or a cluster joined with ``address``."""

    name = "ray"

    def __init__(self, resources: Resources, address: str | None = None):
        self.resources = resources.validate()
        try:
            ray = import_ray(local=address is None)
        except ValueError as exc:
            raise ValueError(f"--backend ray: {exc}") from None
        self._ray = ray
        self._owns_runtime = False
        if address is not None:
            check_address(address)
        if ray.is_initialized():
            pass  # an embedding program (or a test) started Ray: use it as it is
        elif address is None:
            ray.init(
                num_cpus=resources.cpus,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
            self._owns_runtime = True
        else:
            try:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
            except (ConnectionError, RuntimeError, TimeoutError) as exc:
                raise ValueError(f"--address {address}: cannot join a Ray cluster: {exc}") from None
            self._owns_runtime = True
        total = ray.cluster_resources()
        cpus = float(total.get("CPU", 0.0))
        gpus = float(total.get("GPU", 0.0))
        if resources.cpus_per_trial > cpus:
            raise ValueError(
                f"--cpus-per-trial {resources.cpus_per_trial} is more than the cluster's "
                f"{cpus:g} CPUs: no trial could be scheduled"
            )
        if resources.gpus_per_trial > gpus:
            raise ValueError(
                f"--gpus-per-trial {resources.gpus_per_trial:g} asks for a GPU the cluster does "
                f"not have ({gpus:g} GPUs)"
            )
        self._cluster = {"CPU": cpus, "GPU": gpus}

    def describe(self) -> str:
        r = self.resources
        return (
            f"Ray: {self._cluster['CPU']:g} CPUs, {self._cluster['GPU']:g} GPUs; each trial "
            f"{r.cpus_per_trial} CPU, {r.gpus_per_trial:g} GPU"
        )

    def run(
        self,
        trial_fn: Callable[[dict], dict],
        specs: Iterable[dict],
        on_result: Callable[[dict], None] | None = None,
    ) -> dict[str, dict]:
        ray = self._ray
        r = self.resources
        remote = ray.remote(num_cpus=r.cpus_per_trial, num_gpus=r.gpus_per_trial, max_retries=2)(
            _guarded
        )
        pending = {remote.remote(trial_fn, spec, r.cpus_per_trial): spec for spec in specs}
        results: dict[str, dict] = {}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                spec = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - the worker died after its retries
                    result = _worker_failure(spec, "Ray task failed", exc)
                results[spec["id"]] = result
                if on_result is not None:
                    on_result(result)
        return results

    def close(self) -> None:
        if self._owns_runtime:
            self._ray.shutdown()
            self._owns_runtime = False


def make_backend(name: str, resources: Resources, address: str | None = None):
    """The backend called ``name`` (``local`` or ``ray``); ``ValueError`` for anything else,
    for ``--address`` without Ray, and for Ray missing."""
    if name not in BACKENDS:
        raise ValueError(f"unknown --backend {name!r}; known: {', '.join(BACKENDS)}")
    if name == "local":
        if address is not None:
            raise ValueError("--address joins a Ray cluster; use it with --backend ray")
        return LocalBackend(resources)
    return RayBackend(resources, address)
