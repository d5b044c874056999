"""Helpers the stages share: finding inputs in the store, or building them when asked."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from perp_cli.errors import UserError
from perp_cli.runtime import Run
from perp_cli.store import Artifact, Kind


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


def build(
    run: Run,
    kind: Kind,
    artifact_id: str,
    config: dict[str, Any],
    inputs: Sequence[Artifact],
    make: Callable[[Path], dict[str, Any]],
) -> tuple[Artifact, bool]:
    """``run.store.build`` with the run's root seed, ``--force`` and command line."""
    return run.store.build(
        kind,
        artifact_id,
        config=config,
        seed=run.cfg.seed,
        inputs=inputs,
        make=make,
        force=run.force,
        command=run.command,
    )


def existing(run: Run, kind: str, artifact_id: str) -> Artifact | None:
    """The verified artifact if the store has it, else None."""
    return run.store.open(kind, artifact_id) if run.store.exists(kind, artifact_id) else None
