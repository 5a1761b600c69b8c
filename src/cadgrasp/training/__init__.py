"""Training of the stage-1 models: one generic loop (:func:`train`) driven by one task per model kind.

``TASKS["scene" | "wrist" | "ibs"]`` holds the tasks (each imported on first use, so a missing one breaks
only itself); ``cadgrasp train TASK DATA --preset NAME --out RUN`` is the command line. A run folder holds
``run.json``, ``metrics.jsonl``, ``loss.png``, ``checkpoint/`` and the final ``model.safetensors`` +
``config.json`` (load it with ``PretrainedModel.from_pretrained(RUN)``).
"""

from cadgrasp.training.presets import TrainPreset, TrainTask
from cadgrasp.training.tasks import (
    TASK_MODULES,
    TASKS,
    TaskUnavailableError,
    available_tasks,
    get_task,
    register_task,
    unregister_task,
)
from cadgrasp.training.trainer import TrainingInterrupted, resolve_preset, train

__all__ = [
    "TASKS",
    "TASK_MODULES",
    "TaskUnavailableError",
    "TrainPreset",
    "TrainTask",
    "TrainingInterrupted",
    "available_tasks",
    "get_task",
    "register_task",
    "resolve_preset",
    "train",
    "unregister_task",
]
