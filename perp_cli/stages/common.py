"""Helpers the stages share: finding inputs in the store, or building them when asked."""

from __future__ import annotations

from collections.abc import Callable

from perp_cli.errors import UserError
from perp_cli.runtime import Run
from perp_cli.store import Artifact


def require(
    run: Run,
    found: Artifact | None,
    what: str,
    command: str,
    build: Callable[[], Artifact],
) -> Artifact:
    """``found``, or ``build()`` under ``--build-missing``, or one sentence naming the command."""
    if found is not None:
        return found
    if run.build_missing:
        run.log(f"building the missing {what}: {command}")
        return build()
    raise UserError(
        f"no {what} in {run.store.root} for this config: run `{command}` (or pass --build-missing)."
    )
