"""The fast path chosen for the machine and the batch: compiled kernels or eager, and the
number of torch threads.

Every task with compiled kernels has ``compile_*`` config fields (``compile_physics`` on urban
pursuit, attitude tracking and runway landing; ``compile_sensors`` on urban pursuit,
``compile_camera`` on runway landing) that take ``"auto"`` (the default), ``"on"`` or
``"off"`` (``True``/``False`` are read as on/off, as run folders written before ``auto``
hold them). :func:`resolve_compile` turns ``"auto"`` into a decision when the env is built:

- compiled where it pays: the kernel's batch is at least :attr:`KernelRule.min_envs` (the
  break-even measured on this project's 2-core CPU, counting the compile itself: see
  ``docs/fast_path.md``), the device is a CPU and a C++ compiler is on ``PATH`` (inductor
  needs one there);
- eager otherwise (small batches, no compiler, CUDA: the compiled CUDA path needs triton and
  has not been measured here, so ``auto`` leaves it eager and ``"on"`` asks for it).

The environment variable ``UAVRL_COMPILE=auto|on|off`` overrides ``"auto"`` (never an explicit
``"on"``/``"off"``) for a whole process: the test suite runs with ``off`` so that each test's
new batch size does not compile for tens of seconds.

Threads: inductor's CPU kernels run OpenMP loops whose thread count is baked in when they
compile, and on a 2-core machine the compiled kernels at 2 threads are slower than at 1
(measured: ``docs/fast_path.md``); small-tensor eager work is also fastest on one thread.
:func:`choose_threads` gives the count uavrl's commands set (``--threads auto``, the default),
:func:`apply_threads` sets it before the env's first step (so compiled kernels are compiled
for it) and returns it for the report. Code that builds envs itself picks its own thread count
(``torch.set_num_threads``); the envs never change it behind the caller's back.
"""

from __future__ import annotations

import functools
import os
import shutil
from dataclasses import dataclass
from typing import Any, Literal

import torch

Compile = Literal["auto", "on", "off"]
"""A ``compile_*`` config field's setting."""

COMPILE_SETTINGS: tuple[str, ...] = ("auto", "on", "off")
COMPILE_ENV_VAR = "UAVRL_COMPILE"
THREADS_ENV_VAR = "UAVRL_THREADS"
MAX_THREADS = 256


@dataclass(frozen=True)
class KernelRule:
    """When ``"auto"`` compiles one kernel.

    Attributes:
        min_envs: smallest batch (envs stepped by the kernel at once) at which the compiled
            kernel, with its compile time spread over a typical run, beats eager on a CPU.
    """

    min_envs: int


KERNELS: dict[str, KernelRule] = {
    "quadrotor_physics": KernelRule(min_envs=1024),
    "raycast": KernelRule(min_envs=1024),
    "fixed_wing_physics": KernelRule(min_envs=256),
    "camera": KernelRule(min_envs=1024),
}
"""The kernels uavrl compiles, by name, with their ``"auto"`` rule.

From ``benchmarks/bench_fast_path.py`` on this project's 2-core AMD EPYC (docs/fast_path.md):
urban pursuit's physics and raycast (compiled together) run 2.1x eager at 1024 envs and at
4096 (168k against 78k agent steps/s), and a cold compile of both (about 100 s; 11 s on a
warm cache) is paid back after about 10,600 batched steps at 1024 envs and 3,800 at 4096; at
256 envs it takes about 24,000. The fixed-wing RK4 runs 2.6x eager at 256 envs (4.2x at
1024) and its 40 s cold compile is paid back after about 4,400 steps. The camera's threshold
follows ``benchmarks/bench_camera.py`` (several times eager at thousands of envs)."""


def check_compile_setting(value: object, field: str) -> None:
    """``ValueError`` naming ``field`` unless ``value`` is auto/on/off or a bool."""
    if isinstance(value, bool) or value in COMPILE_SETTINGS:
        return
    raise ValueError(f"{field} must be one of 'auto', 'on', 'off' (or true/false), got {value!r}")


@functools.cache
def compiler_available() -> bool:
    """Whether a C++ compiler for inductor's CPU kernels is on ``PATH`` (``$CXX``, else
    ``g++``, ``c++`` or ``clang++``)."""
    names = [os.environ["CXX"]] if os.environ.get("CXX") else ["g++", "c++", "clang++"]
    return any(shutil.which(name) for name in names)


def _process_override() -> str | None:
    raw = os.environ.get(COMPILE_ENV_VAR, "").strip().lower()
    if not raw:
        return None
    if raw not in COMPILE_SETTINGS:
        raise ValueError(
            f"environment variable {COMPILE_ENV_VAR} must be one of 'auto', 'on', 'off', "
            f"got {raw!r}"
        )
    return None if raw == "auto" else raw


def resolve_compile(
    setting: bool | str, kernel: str, num_envs: int, device: torch.device | str
) -> bool:
    """Whether to run ``kernel`` (a key of :data:`KERNELS`) compiled for a batch of
    ``num_envs`` on ``device``, given a ``compile_*`` field's ``setting``.

    ``"on"``/``True`` and ``"off"``/``False`` are obeyed (``"on"`` without a C++ compiler on a
    CPU is a ``ValueError`` that says so, rather than inductor's long traceback at the first
    step); ``"auto"`` follows :data:`COMPILE_ENV_VAR` if set, else the kernel's rule.
    """
    check_compile_setting(setting, "compile setting")
    device = torch.device(device)
    if setting == "auto":
        setting = _process_override() or "auto"
    if setting in (True, "on"):
        if device.type == "cpu" and not compiler_available():
            raise ValueError(
                f"compiling {kernel} on the CPU needs a C++ compiler (g++, clang++ or $CXX) "
                "on PATH; install one or set the compile field to 'auto' or 'off'"
            )
        return True
    if setting in (False, "off"):
        return False
    return device.type == "cpu" and num_envs >= KERNELS[kernel].min_envs and compiler_available()


def choose_threads(compiled: bool, num_envs: int, cpus: int | None = None) -> int:
    """The torch thread count uavrl uses for env work of ``num_envs`` envs (``compiled``:
    whether any of its kernels runs compiled) on a machine of ``cpus`` usable cores.

    One thread on up to 2 cores, compiled or eager, at every batch size: measured on a
    2-core AMD EPYC (docs/fast_path.md), one thread is the fastest or within noise of it
    everywhere, and the compiled kernels at 2 threads collapse at 4096 envs (30k against
    168k agent steps/s) because the two threads contend with everything else on the two
    cores. On more cores, small batches stay on one thread (threads only add
    synchronisation to small tensors) and batches of 1024 envs or more use every core (not
    measured here: ``--threads N`` or ``UAVRL_THREADS`` overrides).
    """
    cpus = usable_cpus() if cpus is None else cpus
    if cpus <= 2 or num_envs < 1024:
        return 1
    return cpus


def usable_cpus() -> int:
    """Cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def parse_threads(raw: str | int, flag: str = "--threads") -> int | None:
    """``auto`` -> None (choose), else a whole number in ``[1, 256]``; ``ValueError`` naming
    ``flag`` otherwise."""
    text = str(raw).strip().lower()
    if text == "auto":
        return None
    try:
        value = int(text, 10)
    except ValueError:
        raise ValueError(
            f"{flag} must be 'auto' or a whole number in [1, 256], got {raw!r}"
        ) from None
    if not 1 <= value <= 256:
        raise ValueError(f"{flag} must be 'auto' or a whole number in [1, 256], got {value}")
    return value


def apply_threads(threads: int | None, compiled: bool, num_envs: int) -> int:
    """Set torch's thread count (``threads``, or :func:`choose_threads` when None, or
    :data:`THREADS_ENV_VAR` when set) and return it. Call before building envs: compiled
    kernels bake the count in when they compile."""
    if threads is None and os.environ.get(THREADS_ENV_VAR, "").strip():
        threads = parse_threads(os.environ[THREADS_ENV_VAR], THREADS_ENV_VAR)
    if threads is None:
        threads = choose_threads(compiled, num_envs)
    torch.set_num_threads(threads)
    return threads


def will_compile(config: object, kernels: dict[str, str], num_envs: int, device: str) -> bool:
    """Whether any of ``kernels`` (config field name -> kernel name) of ``config`` resolves to
    compiled: what :func:`apply_threads` needs to know before the env exists."""
    return any(resolve_compiled(config, kernels, num_envs, device).values())


def apply_threads_for_task(
    task: Any, env_kwargs: dict[str, Any], num_envs: int, device: str, threads: int | None
) -> int:
    """:func:`apply_threads` for the env that ``task`` (a ``TaskSpec``) builds from
    ``env_kwargs``: what ``uavrl bench`` sets before the env exists. Invalid kwargs count as
    eager (building the env then reports what is wrong)."""
    try:
        config = task.parse_config(env_kwargs)
        compiled = will_compile(config, dict(task.compile_kernels), num_envs, device)
    except (ValueError, TypeError):
        compiled = False
    return apply_threads(threads, compiled, num_envs)


def describe(choices: dict[str, bool], threads: int) -> str:
    """One line for the user: which kernels run compiled, and the thread count."""
    compiled = [name for name, on in choices.items() if on]
    what = f"compiled {' + '.join(compiled)}" if compiled else "eager"
    return f"{what}, {threads} torch thread{'s' if threads != 1 else ''}"


def resolve_compiled(
    config: object, kernels: dict[str, str], num_envs: int, device: torch.device | str
) -> dict[str, bool]:
    """``{field: compiled?}`` for each ``compile_*`` field of ``config`` named in ``kernels``
    (field -> kernel of :data:`KERNELS`): what an env runs, decided once when it is built."""
    chosen = {}
    for field, kernel in kernels.items():
        try:
            chosen[field] = resolve_compile(getattr(config, field), kernel, num_envs, device)
        except ValueError as exc:
            raise ValueError(f"{field}: {exc}") from None
    return chosen


@functools.cache
def cpu_info() -> dict[str, str]:
    """``{"cpu_model": ..., "vector": "avx512" | "avx2" | "avx" | "neon" | "unknown"}`` of
    this machine (from ``/proc/cpuinfo``; what inductor's CPU kernels are vectorised for)."""
    model, flags = "unknown", set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and model == "unknown":
                    model = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    extensions = (("avx512", "avx512f"), ("avx2", "avx2"), ("avx", "avx"), ("neon", "asimd"))
    vector = next((name for name, flag in extensions if flag in flags), "unknown")
    return {"cpu_model": model, "vector": vector}
