"""The task registry: one :class:`TaskSpec` per task, the one place that says what a task is.

Each task module declares its spec next to the env and registers it at import::

    TASK = register(TaskSpec(name="urban-pursuit", env_id="uavrl/UrbanPursuit-v0", ...))

The CLI (``train``, ``eval``, ``bench``, ``play``, ``record``, ``score``, ``demo``), the policy
resolver (:mod:`uavrl.eval.policies`), the throughput probe, the benchmarks and the viewer
look tasks up here (:func:`get_task`, :func:`all_tasks`); none of them names a task. Adding a
task is one new module in :mod:`uavrl.tasks` with its ``register(TaskSpec(...))`` call and
its tests: the modules of this package are discovered (:func:`discover`) when ``uavrl`` is
imported, which also registers each task's Gymnasium id. Tasks of other packages register
through the ``uavrl.tasks`` entry-point group (each entry point names a module to import).

What lives in other layers is named by ``"module:attribute"`` strings and imported on first
use, so that a task module depends only on ``core``, ``physics`` and ``sensors`` (DESIGN.md):
the evaluation protocol (in :mod:`uavrl.eval`), the baselines' factories (in
:mod:`uavrl.controllers`) and the viewer adapter (in :mod:`uavrl.viewer`).
"""

from __future__ import annotations

import functools
import importlib
import pkgutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym


def load_object(reference: str) -> Any:
    """The object named by ``"package.module:attribute[.attribute...]"``."""
    module_name, _, attribute = reference.partition(":")
    obj: Any = importlib.import_module(module_name)
    for part in attribute.split(".") if attribute else ():
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class TaskOption:
    """A command-line flag of a task that sets one field of its config (one env kwarg).

    ``defaults`` gives the flag's default per command (``train``, ``play``, ``record``); a
    command missing from it does not offer the flag. A default of ``None`` leaves the field
    at the config's default unless the flag is given. The value is checked by the task's
    config (``ValueError`` naming the field and its range), not by the parser.
    """

    flag: str
    """e.g. ``"--density"``."""
    field: str
    """The config field (env kwarg) it sets."""
    help: str
    defaults: Mapping[str, Any]
    """Command -> default value."""
    type: Callable[[str], Any] = str
    """Parser of the flag's value (ignored for ``store_true``/``store_false``)."""
    action: Literal["store", "store_true", "store_false"] = "store"


@dataclass(frozen=True)
class Baseline:
    """A classical controller offered by name (``--policy NAME``)."""

    factory: str
    """``"module:callable"``; ``callable(env_kwargs: dict) -> Policy`` builds the controller for
    the task made with ``env_kwargs`` (empty: the task's defaults)."""
    label: str
    """Its name in tables and the viewer's HUD."""
    aliases: tuple[str, ...] = ()
    """Other names accepted for it."""
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    """Env kwargs it must fly with (e.g. the landing autoland's ``observation="state"``)."""


@dataclass(frozen=True)
class TrainRecipe:
    """What ``uavrl train TASK --algo NAME`` trains: an algorithm of :data:`uavrl.algos.
    ALGORITHMS` with its default preset on the task with some fixed env kwargs."""

    algorithm: str
    """Key of :data:`uavrl.algos.ALGORITHMS`."""
    preset: str | None = None
    """Preset used when ``--preset`` is not given (None: the algorithm's default preset)."""
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    """Env kwargs the recipe needs (e.g. the IoT task's ``allocation_mode``)."""


@dataclass(frozen=True)
class Headline:
    """One number of a line's headline table, read from the evaluation protocol's JSON of one
    method (``uavrl reproduce`` shows it beside the current table and the published figure)."""

    key: str
    """``/``-joined path into the method's JSON (``success_per_20/40/mean``)."""
    label: str
    scale: float = 1.0
    """Multiplies the JSON value (e.g. 100 for a fraction shown in percent)."""
    current: float | None = None
    """The number in the current table (docs/results.md) for the shipped policy."""
    published: float | None = None
    """The line's published number (the paper's table), where there is one."""


@dataclass(frozen=True)
class ReproduceRecipe:
    """What ``uavrl reproduce LINE`` runs for the research line of this task: the command that
    trained the shipped policy (a recipe of :attr:`TaskSpec.recipes` with its settings), and
    the numbers of the line's table that the report puts beside the current and published
    ones."""

    recipe: str
    """Key of the task's ``recipes`` (``uavrl train TASK --algo RECIPE``)."""
    shipped: str | None
    """The shipped policy the recipe produced (``--eval-only``), None if none is shipped."""
    num_envs: int
    steps: int
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    """Task flags of the shipped command (besides the recipe's own env kwargs)."""
    config_overrides: Mapping[str, Any] = field(default_factory=dict)
    """``--set`` values of the shipped command."""
    demonstrator: str | None = None
    """``--demonstrator``: the baseline that flies the warm-up and labels the transitions."""
    demonstrator_noise: float = 0.0
    """``--demonstrator-noise`` (std of the Gaussian noise on the demonstrator's actions)."""
    command: str = ""
    """The command that trained the shipped policy (shown in the report)."""
    headline: tuple[Headline, ...] = ()
    source: str = "docs/results.md"
    """Where the current table is."""
    note: str = ""


@dataclass(frozen=True)
class TaskSpec:
    """Everything the rest of uavrl needs to know about one task.

    Attributes whose values live above the task layer are ``"module:attribute"`` strings,
    imported by :meth:`evaluation`, :meth:`viewer_adapter` and :meth:`baseline_policy`.
    """

    name: str
    """CLI name, e.g. ``"urban-pursuit"``."""
    env_id: str
    """Gymnasium id, e.g. ``"uavrl/UrbanPursuit-v0"``."""
    env_class: type
    """The ``BatchedEnv`` subclass: ``env_class(num_envs=N, device=D, **kwargs)``."""
    parse_config: Callable[[Mapping[str, Any]], Any]
    """The public config parser: env kwargs -> the task's validated config dataclass
    (``ValueError`` naming a bad or unknown field)."""
    summary: str
    """One line for ``--help``."""
    line: int
    """Number of the research line (orders listings, the demo and the docs)."""
    aliases: tuple[str, ...] = ()
    """Other names :func:`get_task` accepts (``uavrl score attitude``)."""
    baselines: Mapping[str, Baseline] = field(default_factory=dict)
    recipes: Mapping[str, TrainRecipe] = field(default_factory=dict)
    """``--algo`` name -> recipe (empty: ``uavrl train`` does not offer the task yet)."""
    options: tuple[TaskOption, ...] = ()
    play_policy: str | None = None
    """The policy ``uavrl play``/``record`` fly when ``--policy`` is not given."""
    evaluation: str | None = None
    """``"module:attribute"`` of the task's evaluation protocol (:class:`uavrl.eval.protocol.
    EvalProtocol`) behind ``uavrl eval TASK`` and ``uavrl demo``."""
    viewer: str | None = None
    """``"module:attribute"`` of the viewer adapter class (:class:`uavrl.viewer.tasks.
    ViewerTask`) behind ``uavrl play``/``record``."""
    protocol_kwargs: tuple[str, ...] = ()
    """Env kwargs that protocols and the viewer choose themselves (the density of a density
    sweep): dropped from a checkpoint's recorded env kwargs when it is loaded for them."""
    compile_kernels: Mapping[str, str] = field(default_factory=dict)
    """Config field -> kernel of :data:`uavrl.core.fastpath.KERNELS` that the field compiles
    (e.g. ``{"compile_physics": "quadrotor_physics"}``): how the commands know, before the env
    exists, whether ``"auto"`` will compile (for the thread count they set)."""
    adapt_checkpoint: str | None = None
    """``"module:callable"``; ``callable(policy, env_kwargs) -> (policy, env_kwargs)`` turns a
    loaded checkpoint into the policy the task's protocols fly (e.g. adds the greedy channel
    allocation of a path-only IoT policy); None: as loaded."""
    reproduce: ReproduceRecipe | None = None
    """The line's recipe for ``uavrl reproduce`` (None: the command does not offer the task)."""

    # ------------------------------------------------------------------ construction
    def make_env(self, num_envs: int = 1, device: Any = "cpu", **kwargs: Any):
        """The batched env (``num_envs`` sub-envs on ``device``) made with ``kwargs``."""
        return self.env_class(num_envs=num_envs, device=device, **kwargs)

    def default_config(self) -> Any:
        """The task's default config (what ``make_env()`` simulates without kwargs)."""
        return self.parse_config({})

    # ------------------------------------------------------------------ lazy layers
    def evaluation_protocol(self) -> Any:
        """The evaluation protocol object; ``ValueError`` if the task has none."""
        if self.evaluation is None:
            raise ValueError(f"task {self.name!r} has no evaluation protocol yet")
        return load_object(self.evaluation)

    def viewer_adapter(self) -> type:
        """The viewer adapter class; ``ValueError`` if the viewer does not show the task."""
        if self.viewer is None:
            raise ValueError(f"the viewer does not show task {self.name!r} yet")
        return load_object(self.viewer)

    def find_baseline(self, name: str) -> Baseline | None:
        """The baseline called ``name`` (or one of its aliases), else None."""
        for key, baseline in self.baselines.items():
            if name == key or name in baseline.aliases:
                return baseline
        return None

    def baseline_names(self) -> tuple[str, ...]:
        return tuple(self.baselines)


# ---------------------------------------------------------------------- the registry
_REGISTRY: dict[str, TaskSpec] = {}
_discovered = False


def register(spec: TaskSpec) -> TaskSpec:
    """Add ``spec`` and register its Gymnasium id (``gym.make`` -> one numpy env that passes
    ``check_env``; ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` -> the
    batched env). Registering the same spec again (a module re-imported) is a no-op; another
    spec under a name or id already taken is a ``ValueError``."""
    for other in _REGISTRY.values():
        same = other.name == spec.name or other.env_id == spec.env_id
        if same and other.env_class.__qualname__ != spec.env_class.__qualname__:
            raise ValueError(f"task {spec.name!r} / {spec.env_id!r} is already registered")
    _REGISTRY[spec.name] = spec
    if spec.env_id not in gym.registry:
        gym.register(
            id=spec.env_id,
            entry_point=functools.partial(_make_single, spec.name),
            vector_entry_point=functools.partial(_make_batched, spec.name),
        )
    return spec


def unregister(name: str) -> None:
    """Remove task ``name`` and its Gymnasium id (tests that register a task of their own)."""
    spec = _REGISTRY.pop(name)
    gym.registry.pop(spec.env_id, None)


def _make_single(task: str, **kwargs: Any):
    from uavrl.core.adapters import SingleEnv

    return SingleEnv(get_task(task).make_env, **kwargs)


def _make_batched(task: str, num_envs: int = 1, device: Any = "cpu", **kwargs: Any):
    return get_task(task).make_env(num_envs=num_envs, device=device, **kwargs)


def discover() -> None:
    """Import every module of :mod:`uavrl.tasks` and of the ``uavrl.tasks`` entry-point group
    once, so that their ``register`` calls run."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    import uavrl.tasks as package

    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        if not info.name.startswith("_") and info.name != "registry":
            importlib.import_module(f"{package.__name__}.{info.name}")
    from importlib.metadata import entry_points

    for entry in entry_points(group="uavrl.tasks"):
        importlib.import_module(entry.value.partition(":")[0])


def all_tasks() -> list[TaskSpec]:
    """Every registered task, in the order of the research lines."""
    discover()
    return sorted(_REGISTRY.values(), key=lambda spec: (spec.line, spec.name))


def task_names() -> list[str]:
    return [spec.name for spec in all_tasks()]


def get_task(name_or_id: str) -> TaskSpec:
    """The task with CLI name or Gymnasium id ``name_or_id``; ``ValueError`` listing the known
    names otherwise."""
    discover()
    if name_or_id in _REGISTRY:
        return _REGISTRY[name_or_id]
    for spec in _REGISTRY.values():
        if name_or_id == spec.env_id or name_or_id in spec.aliases:
            return spec
    known = ", ".join(task_names())
    raise ValueError(f"unknown task {name_or_id!r}; known: {known}")
