"""``perp sweep``: the grid command; the scheduling lives in ``perp_cli.sweep``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from perp_cli.cli import (
    Common,
    ForceOpt,
    _make_run,
    _one_of,
    _parent,
    _parse_int_list,
    _parse_names,
    _store_root,
    _user_errors,
    stage_command,
)
from perp_cli.errors import UserError
from perp_cli.names import POLICIES, VARIANTS


@stage_command("sweep")
def sweep(
    ctx: typer.Context,
    common: Common,
    delta: Annotated[str, typer.Option("--delta", help="Hold lengths, comma-separated.")] = "20",
    seeds: Annotated[
        str, typer.Option(help="Training seeds: a range and/or list, e.g. 0-4 or 0,3,7.")
    ] = "0-4",
    variants: Annotated[
        str, typer.Option(help=f"Residuals to train, comma-separated ({', '.join(VARIANTS)}).")
    ] = "perp,vrp,tarp",
    baselines: Annotated[
        str, typer.Option(help="Policies evaluated beside the PCP and the residuals.")
    ] = "osl,human",
    executor: Annotated[str, typer.Option(help="local (processes) | ray.")] = "local",
    jobs: Annotated[int, typer.Option(min=1, help="Jobs at a time (Ray: CPUs).")] = 2,
    ray_address: Annotated[
        str | None,
        typer.Option("--ray-address", help="An existing Ray cluster [a local Ray]."),
    ] = None,
    force: ForceOpt = False,
) -> None:
    """Build every missing artifact of a δ × training seed × variant grid, then report over
    the seeds (mean and CI over seeds, paired differences, best of the seeds)."""
    from perp_cli import sweep as grid

    with _user_errors():
        if common.seed is not None:
            raise UserError("perp sweep takes its seeds from --seeds, not --seed.")
        _one_of(executor, "--executor", ("local", "ray"))
        deltas = _parse_int_list(delta, "--delta")
        seed_list = grid.parse_seeds(seeds)
        variant_list = _parse_names(variants, "--variants", VARIANTS) if variants else []
        baseline_list = _parse_names(baselines, "--baselines", POLICIES) if baselines else []
        run = _make_run(ctx, common, force=force)
        root = _store_root(ctx, common.artifacts).resolve()
        shared = ["--artifacts", str(root), "--no-progress"]
        for path in [*_parent(ctx)["config"], *(common.config or [])]:
            shared += ["--config", str(Path(path).resolve())]
        for item in [*_parent(ctx)["set"], *(common.set_ or [])]:
            shared += ["--set", item]
        shared += ["--quick"] * common.quick + ["--no-shipped"] * common.no_shipped
        shared += ["-v"] * common.verbose
        plan = grid.plan(run, deltas, seed_list, variant_list, baseline_list)
        if executor == "ray":
            submit, close = grid.ray_executor(ray_address, jobs)
        else:
            submit, close = grid.local_executor(jobs)
        logs = root / "logs" / "sweep"
        try:
            progress = grid.execute(
                run, plan, shared, submit, jobs, logs, lambda line: typer.echo(line, err=True)
            )
        finally:
            close()
        if progress.failed:
            raise UserError(
                f"{len(progress.failed)} job(s) of the sweep failed or could not run: "
                f"{'; '.join(progress.failed[:3])}; fix the cause and rerun the same sweep, "
                "which builds only what is missing."
            )
        typer.echo(grid.summary(run, plan))
