"""Progress bars for the loops a user waits on (STYLE §7).

Off when stderr is not a terminal or with ``--no-progress``; then the loops run silently
and only the final summary is printed.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any, Protocol


class Advance(Protocol):
    def __call__(self, steps: int = 1, **fields: Any) -> None: ...


@contextlib.contextmanager
def progress_bar(
    enabled: bool, description: str, total: int, fields: str = ""
) -> Iterator[Advance]:
    """Yield ``advance(steps=1, **fields)``; ``fields`` is a format string shown after the bar,
    e.g. ``"ego {ego_speed:.2f} m/s"``."""
    if not enabled:
        yield lambda steps=1, **_: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    ]
    if fields:
        columns.append(TextColumn("{task.fields[status]}"))
    with Progress(*columns, console=Console(stderr=True), transient=False) as progress:
        task = progress.add_task(description, total=total, status="")

        def advance(steps: int = 1, **values: Any) -> None:
            status = fields.format(**values) if fields and values else None
            if status is None:
                progress.advance(task, steps)
            else:
                progress.update(task, advance=steps, status=status)

        yield advance
