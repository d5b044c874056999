"""Helpers the stages share: finding inputs in the store, or building them when asked.

One rule finds every artifact: the id the stage would build, recomputed from the resolved
config, the code versions and the ids of its inputs (each stage's ``*_id`` function). An
artifact with that id is served only if none of its inputs was rebuilt after it was made;
a stale one is rebuilt under ``--build-missing`` or ``--force``, else refused.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import Run
from perp_cli.store import Artifact, Kind

if TYPE_CHECKING:
    from perp_cli.policies.trpo import Checkpoints


def require(
    run: Run,
    kind: Kind,
    artifact_id: str,
    what: str,
    command: str,
    build: Callable[[], Artifact],
) -> Artifact:
    """The artifact ``artifact_id``; else ``build()`` under ``--build-missing``, else one
    sentence naming the command that makes it. A stale one is treated as missing (the
    store hands this verdict to the build that follows, which does not walk it again)."""
    found = run.store.lookup(kind, artifact_id)
    if found is not None and not found.stale:
        return found.artifact
    if found is not None:
        if not (run.build_missing or run.force):
            raise UserError(
                f"the {what} ({artifact_id}) is stale: {found.stale[0]} Rebuild it with "
                f"`{command} --force`, or pass --build-missing."
            )
        run.log(f"rebuilding the stale {what} ({artifact_id}): {command}")
        return build()
    if run.build_missing:
        run.log(f"building the missing {what}: {command}")
        return build()
    raise UserError(
        f"no {what} in {run.store.root} for this config (id {artifact_id}): run `{command}` "
        "(or pass --build-missing)."
    )


def build(
    run: Run,
    kind: Kind,
    artifact_id: str,
    config: dict[str, Any],
    inputs: Sequence[Artifact],
    make: Callable[[Path], dict[str, Any]],
) -> tuple[Artifact, bool]:
    """``run.store.build`` with the run's root seed, ``--force`` and command line; why a
    stale artifact is rebuilt goes to the run's log."""
    return run.store.build(
        kind,
        artifact_id,
        config=config,
        seed=run.cfg.seed,
        inputs=inputs,
        make=make,
        force=run.force,
        command=run.command,
        log=run.log,
    )


def refuse_unrunnable(run: Run, kinds: set[str]) -> None:
    """Refuse a training of ``kinds`` that its backend cannot run (the twin on several
    lanes) before the store is touched: a stage calls it first, and a plan before its first
    step, rather than after the steps ahead of it were built."""
    on_twin = {"pcp": run.cfg.pcp.backend, "residual": run.cfg.residual.backend}
    if any(on_twin.get(kind) == "twin" for kind in kinds):
        from perp_cli.twin.ring import check_scenario

        check_scenario(run.cfg.scenario)


def existing(run: Run, kind: str, artifact_id: str) -> Artifact | None:
    """The verified artifact if the store has it and it is not stale, else None."""
    return run.store.servable(kind, artifact_id)


def checkpoints(
    run: Run, kind: Kind, artifact_id: str, name: str, label: str, every: int
) -> Checkpoints:
    """Resume checkpoints of one training of ``artifact_id`` (design §8.3): the file ``name``
    in the id's resume directory, usable only by the same code (the components of ``kind``)."""
    from perp_cli.policies.trpo import Checkpoints
    from perp_cli.store.versions import KIND_COMPONENTS, fingerprint

    return Checkpoints(
        path=run.store.resume_dir(artifact_id) / name,
        every=every,
        label=label,
        log=run.log,
        code={component: fingerprint(component) for component in KIND_COMPONENTS[kind]},
    )
