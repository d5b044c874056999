"""Progress for the loops a user waits on: a rich bar at a terminal, plain lines in a log.

At a terminal, a bar with labelled elapsed and remaining time. When stderr is not a terminal
(``perp ... > log 2>&1``, a pipe, a batch job), a plain line every ``LOG_EVERY_S`` seconds
and at the end, e.g. ``pcp δ=20: 135/1000 (13%), 2m05s elapsed, ~13m20s left, ego 8.12
m/s``, so a log of a 25-minute stage is never silent. ``--no-progress`` turns both off.
"""

from __future__ import annotations

import contextlib
import sys
import time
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
    if not sys.stderr.isatty():
        with _log_lines(description, total, fields) as advance:
            yield advance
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
        TextColumn("elapsed"),
        TimeElapsedColumn(),
        TextColumn("left"),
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


#: Seconds between two plain progress lines in a log.
LOG_EVERY_S = 30.0


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m{secs:02d}s" if hours else f"{minutes}m{secs:02d}s"


@contextlib.contextmanager
def _log_lines(description: str, total: int, fields: str) -> Iterator[Advance]:
    started = last = time.monotonic()
    state = {"done": 0, "status": ""}

    def line() -> str:
        done, elapsed = state["done"], time.monotonic() - started
        left = f", ~{_clock(elapsed / done * (total - done))} left" if 0 < done < total else ""
        status = f", {state['status']}" if state["status"] else ""
        share = f" ({100 * done // total}%)" if total else ""
        return f"{description}: {done}/{total}{share}, {_clock(elapsed)} elapsed{left}{status}"

    def advance(steps: int = 1, **values: Any) -> None:
        nonlocal last
        state["done"] += steps
        if fields and values:
            state["status"] = fields.format(**values)
        now = time.monotonic()
        if now - last >= LOG_EVERY_S:
            last = now
            print(line(), file=sys.stderr, flush=True)

    yield advance
    print(line(), file=sys.stderr, flush=True)
