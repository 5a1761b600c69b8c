"""The registry of training tasks: ``TASKS["scene" | "wrist" | "ibs"]``, each imported on first use.

A task lives in ``cadgrasp/training/<name>_task.py`` and exposes its :class:`~cadgrasp.training.TrainTask`
as the module attribute ``TASK`` (or one task object, or one ``*Task`` class with that ``name`` and no
required arguments). Modules are imported by name on first lookup (as ``cli.main.COMMANDS``), so a task
whose module is missing from this install makes only that task unavailable. :func:`register_task` adds one
(a plug-in model, a test's toy task).
"""

import importlib
from collections.abc import Iterator, Mapping
from typing import Any

from cadgrasp.errors import CadGraspError, UnknownNameError
from cadgrasp.training.presets import TrainTask

TASK_MODULES: dict[str, str] = {
    "scene": "cadgrasp.training.scene_task",
    "wrist": "cadgrasp.training.wrist_task",
    "ibs": "cadgrasp.training.ibs_task",
    "scene_wrist": "cadgrasp.training.scene_wrist_task",
    "critic": "cadgrasp.training.critic_task",
}
"""Task name -> module defining it."""


class TaskUnavailableError(CadGraspError, KeyError):
    """A known task whose module is not part of this install."""

    def __str__(self) -> str:  # KeyError would otherwise repr() the message
        return str(self.args[0])


class _Tasks(Mapping):
    """Name -> task, importing a task's module when it is first asked for."""

    def __init__(self) -> None:
        self._loaded: dict[str, TrainTask] = {}
        self._extra: dict[str, TrainTask] = {}

    def __iter__(self) -> Iterator[str]:
        yield from TASK_MODULES
        yield from (n for n in self._extra if n not in TASK_MODULES)

    def __len__(self) -> int:
        return len(set(TASK_MODULES) | set(self._extra))

    def __contains__(self, name: object) -> bool:  # no import: the CLI checks names before any work
        return name in TASK_MODULES or name in self._extra

    def __getitem__(self, name: str) -> TrainTask:
        if name in self._extra:
            return self._extra[name]
        if name in self._loaded:
            return self._loaded[name]
        if name not in TASK_MODULES:
            raise UnknownNameError("training task", name, list(self))
        module_name = TASK_MODULES[name]
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:  # the module exists but imports something missing: a real error
                raise
            raise TaskUnavailableError(
                f"training task {name!r} is not available in this install ({module_name} is missing); "
                f"available: {', '.join(available_tasks()) or '(none)'}"
            ) from None
        self._loaded[name] = _task_of(module, name)
        return self._loaded[name]


def _task_of(module: Any, name: str) -> TrainTask:
    """The task object a task module exposes (see the module docstring)."""
    task = getattr(module, "TASK", None)
    if task is None:
        objs = [v for v in vars(module).values() if isinstance(v, TrainTask) and not isinstance(v, type)]
        objs = [v for v in objs if getattr(v, "name", None) == name]
        if len(objs) == 1:
            task = objs[0]
        else:
            classes = [
                v
                for k, v in vars(module).items()
                if isinstance(v, type)
                and k.endswith("Task")
                and getattr(v, "name", None) == name
                and v.__module__ == module.__name__
            ]
            if len(classes) != 1:
                raise CadGraspError(
                    f"{module.__name__} defines no training task: expose it as TASK = <{name} task instance>"
                )
            task = classes[0]()
    if getattr(task, "name", None) != name:
        raise CadGraspError(f"{module.__name__}.TASK is named {getattr(task, 'name', None)!r}, expected {name!r}")
    return task


TASKS = _Tasks()
"""Every training task by name (``TASKS["scene"]``); ``list(TASKS)`` names them without importing any."""


def available_tasks() -> list[str]:
    """The task names whose modules are present in this install (imports nothing)."""
    import importlib.util

    out = []
    for n in TASKS:
        if n in TASKS._extra:
            out.append(n)
            continue
        try:
            if importlib.util.find_spec(TASK_MODULES[n]) is not None:
                out.append(n)
        except (ImportError, ValueError):
            pass
    return out


def get_task(name: str) -> TrainTask:
    """The task called ``name`` (UnknownNameError listing the names; TaskUnavailableError if not installed)."""
    return TASKS[name]


def register_task(task: TrainTask, *, replace: bool = False) -> TrainTask:
    """Add ``task`` under ``task.name`` (``replace=True`` to swap out one already registered); returns it."""
    if not isinstance(task, TrainTask):
        raise CadGraspError(
            f"register_task: {type(task).__name__} is not a TrainTask (needs name, presets, build_model, "
            "build_dataset, collate, loss)"
        )
    if task.name in TASKS._extra and not replace:
        raise CadGraspError(f"register_task: a task {task.name!r} is registered already; pass replace=True")
    TASKS._extra[task.name] = task
    return task


def unregister_task(name: str) -> None:
    """Remove a task added by :func:`register_task` (the built-in ones stay)."""
    TASKS._extra.pop(name, None)
