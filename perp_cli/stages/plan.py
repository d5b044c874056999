"""What a ``--build-missing`` command will build, said before it starts.

Every id is computed from the config alone (the store's one lookup rule), so the whole chain
below a command is known up front: the PCPs, the datasets of the DTI's hold lengths, the
DTI, the residuals and the eval, each with the command that makes it. The CLI prints the
missing (or stale) ones as a plan line, so that a chain of hours never starts unannounced.
"""

from __future__ import annotations

from perp_cli.names import VARIANTS
from perp_cli.runtime import Run
from perp_cli.stages import collect, evaluate, train_dti, train_pcp, train_perp

Step = tuple[str, str, str]  # (kind, id, the command that makes it)


def pcp(run: Run, delta: int) -> list[Step]:
    return [("pcp", train_pcp.pcp_id(run, delta), train_pcp.make_command(run, delta))]


def dataset(run: Run, delta: int) -> list[Step]:
    step = ("dataset", collect.dataset_id(run, delta), f"perp collect --delta {delta}")
    return [*pcp(run, delta), step]


def dti(run: Run) -> list[Step]:
    steps = [s for d in run.cfg.dti.deltas for s in dataset(run, d)]
    return [*steps, ("dti", train_dti.dti_id(run), "perp train-dti")]


def residual(run: Run, delta: int, variant: str) -> list[Step]:
    steps = [*pcp(run, delta), *(dti(run) if variant == "perp" else [])]
    command = f"perp train-perp --delta {delta} --variant {variant}"
    return [*steps, ("residual", train_perp.residual_id(run, delta, variant), command)]


def evaluation(run: Run, delta: int, policies: list[str]) -> list[Step]:
    steps: list[Step] = []
    if "pcp" in policies:
        steps += pcp(run, delta)
    for variant in (v for v in VARIANTS if v in policies):
        steps += residual(run, delta, variant)
    command = f"perp eval --delta {delta}"
    return [*steps, ("eval", evaluate.eval_id(run, delta, policies), command)]


def missing(run: Run, steps: list[Step]) -> list[Step]:
    """The steps whose artifact is absent or stale, once each, in build order."""
    from perp_cli.stages.common import existing

    seen: set[str] = set()
    todo = []
    for kind, aid, command in steps:
        if aid not in seen:
            seen.add(aid)
            if existing(run, kind, aid) is None:
                todo.append((kind, aid, command))
    return todo


def announce(run: Run, steps: list[Step]) -> None:
    """One plan line (on stderr) naming what will be built, if anything."""
    todo = missing(run, steps)
    if todo:
        listed = "; ".join(f"{command} → {aid}" for _, aid, command in todo)
        run.log(f"plan: {len(todo)} artifact(s) to build: {listed}")
