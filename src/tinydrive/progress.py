"""Progress bars, the one helper for them (rich, on stderr so that ``--json`` output stays clean).

- :func:`epoch_progress`: one bar counting units (epochs), with live fields;
- :func:`task_progress`: a ``(task, done, total)`` callback for library
  functions that report several named tasks (dataset generation).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


class _Bar:
    def __init__(self, progress: Progress | None, task: int | None):
        self._progress, self._task = progress, task

    def advance(self, **fields: float) -> None:
        """Count one unit done and show ``fields`` (e.g. loss, accuracy)."""
        if self._progress is not None and self._task is not None:
            text = "  ".join(f"{k} {v:.4f}" for k, v in fields.items())
            self._progress.update(self._task, advance=1, fields=text)


@contextmanager
def epoch_progress(enabled: bool, description: str, total: int, completed: int = 0) -> Iterator[_Bar]:
    """Yield a bar counting ``total`` units from ``completed``; a no-op when not ``enabled``."""
    if not enabled:
        yield _Bar(None, None)
        return
    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[fields]}"),
        console=Console(stderr=True),
        transient=False,
    )
    with progress:
        task = progress.add_task(description, total=total, completed=completed, fields="")
        yield _Bar(progress, task)


#: A progress callback: ``(task name, units done, units in total)``.
ProgressCallback = Callable[[str, int, int], None]


@contextmanager
def task_progress(enabled: bool, label: str) -> Iterator[ProgressCallback | None]:
    """Yield a callback that shows one bar per task, labelled ``label task``; None when not ``enabled``."""
    if not enabled:
        yield None
        return
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        TextColumn("{task.fields[note]}"), console=Console(stderr=True), transient=False)
    tasks: dict[str, int] = {}

    def update(task: str, done: int, total: int, note: str = "") -> None:
        """Move task's bar to ``done`` of ``total``; ``note``: a word beside it (for example the laps driven)."""
        if task not in tasks:
            tasks[task] = progress.add_task(f"{label} {task}", total=total, note=note)
        progress.update(tasks[task], completed=done, note=note)

    with progress:
        yield update
