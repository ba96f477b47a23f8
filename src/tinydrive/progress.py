"""Progress bars (rich, on stderr so that ``--json`` output stays clean)."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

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
