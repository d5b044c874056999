"""What a command needs, said before it starts and built in order (``--build-missing``).

Every id is computed from the config alone (``perp_cli.pipeline``, the store's one lookup
rule), so the whole chain below a command is known up front: the PCPs, the datasets of the
DTI's hold lengths, the DTI, the residuals and the eval, each with the command that makes
it. The CLI prints the missing (or stale) ones as a plan line, so that a chain of hours never
starts unannounced; ``build`` then runs a node's stage, handing it a ``need`` that finds each
input or builds it first.

This module sits above the stages: the one place that maps a kind to the stage function
that builds it (the stages themselves only read ``perp_cli.pipeline``).
"""

from __future__ import annotations

from collections.abc import Callable

from perp_cli import pipeline
from perp_cli.errors import UserError
from perp_cli.pipeline import Need, Node
from perp_cli.pipeline.runtime import Run
from perp_cli.stages import collect, common, evaluate, train_dti, train_pcp, train_perp
from perp_cli.store import Artifact
from perp_cli.store.kinds import check_covers, computed


class StageInputsError(RuntimeError):
    """A stage built its artifact on other inputs than the stage graph declares for it: a
    bug in perp, not the user's (so it keeps its traceback)."""


Step = tuple[str, str, str]  # (kind, id, the command that makes it)

#: Each kind's stage: builds (or reuses) the node's artifact, its inputs got through ``need``.
BUILDERS: dict[str, Callable[[Run, Node, Need], Artifact]] = {
    "pcp": lambda run, node, need: train_pcp.train_pcp(run, node.delta),
    "dataset": lambda run, node, need: collect.collect_dataset(run, node.delta, need),
    "dti": lambda run, node, need: train_dti.train_dti(run, need),
    "residual": lambda run, node, need: train_perp.train_residual(
        run, node.delta, node.variant, need
    ),
    "eval": lambda run, node, need: evaluate.evaluate_delta(run, node.delta, node.policies, need),
}
check_covers("perp_cli.stages.plan.BUILDERS", BUILDERS, computed())


def need(run: Run) -> Need:
    """A node's artifact from the store; else built under ``--build-missing``, else refused."""
    return lambda node: require(run, node)


def build(run: Run, node: Node) -> Artifact:
    """The stage command of ``node``: build it (or reuse it), its inputs found or built."""
    artifact = BUILDERS[node.kind](run, node, need(run))
    # The id hashes the declared inputs' ids: a stage that stood on others would lie.
    # A check, not an assert: ``python -O`` must not let such an artifact through.
    declared = {pipeline.artifact_id(run, i) for i in pipeline.inputs(run, node)}
    recorded = {i.id for i in artifact.manifest.inputs}
    if recorded != declared:
        raise StageInputsError(
            f"the {node.kind} stage built {artifact.id} on inputs {sorted(recorded)}, but the "
            f"stage graph (perp_cli.pipeline) declares {sorted(declared)} for {node.label}: "
            "its id would hash inputs it did not stand on (a bug in perp)."
        )
    return artifact


def require(run: Run, node: Node) -> Artifact:
    """``node``'s artifact; built under ``--build-missing``, else one sentence naming the
    command that makes it. A stale one is treated as missing."""
    if node.recorded is not None:
        return recorded(run, node)
    stage = pipeline.STAGES[node.kind]
    command = pipeline.command(run, node)
    if stage.names_missing_inputs:
        absent = [i for i in pipeline.inputs(run, node) if _missing(run, i)]
        command = " && ".join([*(pipeline.command(run, i) for i in absent), command])
    return common.require(
        run,
        node.kind,
        pipeline.artifact_id(run, node),
        stage.what(run, node),
        command,
        lambda: build(run, node),
    )


def recorded(run: Run, node: Node) -> Artifact:
    """A recorded artifact (a drive): found by its id, never built, whatever the flags."""
    found = run.store.lookup(node.kind, node.recorded)
    if found is None:
        raise UserError(
            f"no {node.kind} {node.recorded} in {run.store.root}: a {node.kind} is recorded by "
            f"`perp {node.kind}`, never built; `perp artifacts list --kind {node.kind}` lists "
            "those there."
        )
    return found.artifact


def steps(run: Run, node: Node) -> list[Step]:
    """Every artifact ``node`` stands on and ``node`` itself, each after its inputs."""
    return [
        (n.kind, pipeline.artifact_id(run, n), pipeline.command(run, n))
        for n in pipeline.closure(run, [node])
    ]


def _missing(run: Run, node: Node) -> bool:
    return common.existing(run, node.kind, pipeline.artifact_id(run, node)) is None


def missing(run: Run, steps: list[Step]) -> list[Step]:
    """The steps whose artifact is absent or stale, once each, in build order."""
    seen: set[str] = set()
    todo = []
    for kind, aid, command in steps:
        if aid not in seen:
            seen.add(aid)
            if common.existing(run, kind, aid) is None:
                todo.append((kind, aid, command))
    return todo


def announce(run: Run, steps: list[Step]) -> None:
    """One plan line (on stderr) naming what will be built, if anything; a plan with a step
    its backend cannot run is refused first (``common.refuse_unrunnable``)."""
    todo = missing(run, steps)
    common.refuse_unrunnable(run, {kind for kind, _, _ in todo})
    if todo:
        listed = "; ".join(f"{command} → {aid}" for _, aid, command in todo)
        run.log(f"plan: {len(todo)} artifact(s) to build: {listed}")
