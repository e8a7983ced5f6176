"""The task registry: what an evaluation item runs, by name (``evaluate.tasks``, the DVC matrix, ``--task(s)``).

One :class:`Task` record per task — its name, what it measures, the function that runs it on an item
(:class:`robot.experiments.evaluation.Item` → :class:`robot.experiments.evaluation.TaskOutput`) and the
section of ``evaluate`` it reads — added to :data:`TASKS` with :func:`register_task` (a name already
taken is an error). The three built-in tasks (tracking, gating, obstacle) are registered by
:mod:`robot.experiments.evaluation`, beside their runners; their names are declared here as well
(:data:`BUILTIN`, as :mod:`robot.bench.names` declares the bench names), so that params validate
(``evaluate.tasks``, :class:`robot.experiments.config.EvaluateConfig`) without loading the evaluation
and the episode loop (robot.control, torch). This module imports nothing of robot.experiments: the
config and the evaluation both read it, neither through the other. A new task: docs/extending.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any

from robot.config import ParamsError


def one_episode(cfg: Any) -> int:
    """A task of one episode per item (gating, obstacle): its :attr:`Task.episodes`."""
    return 1


@dataclasses.dataclass(frozen=True)
class Task:
    """One entry of the task table."""

    name: str  # its name in evaluate.tasks, the DVC matrix and --task(s)
    measures: str  # one line: what it measures (help texts, docs)
    run: Callable[[Any], Any]  # (Item) -> TaskOutput: one controller on the item's bench (evaluation.py)
    config: str  # the section of evaluate it reads: evaluate.<config>.steps is the length of one episode
    episodes: Callable[[Any], int] = one_episode  # (EvaluateConfig) -> episodes of one item (a progress total)


TASKS: dict[str, Task] = {}
# the built-in tasks, registered by robot.experiments.evaluation; named here so params validate without it
BUILTIN: tuple[str, ...] = ("tracking", "gating", "obstacle")


def register_task(task: Task) -> Task:
    """Add ``task`` to :data:`TASKS` (a name already taken is a ValueError); returns it."""
    if task.name in TASKS:
        raise ValueError(f"task name {task.name!r} is taken")
    TASKS[task.name] = task
    return task


def task_names() -> list[str]:
    """Every task a params file may name: the built-in ones, then the registered others, in order."""
    return [*BUILTIN, *(n for n in TASKS if n not in BUILTIN)]


def check_tasks(names: Iterable[str], key: str = "evaluate.tasks") -> None:
    """A :class:`~robot.config.ParamsError` naming ``key`` for the first name that is no task."""
    known = task_names()
    for t in names:
        if t not in known:
            raise ParamsError(f"{key}: unknown task {t!r} (known: {', '.join(known)})")
