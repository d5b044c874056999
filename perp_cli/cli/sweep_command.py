"""``perp sweep`` and ``perp study``: the grid commands; the scheduling lives in
``perp_cli.runs.sweep``, a study's plan and claims in ``perp_cli.runs.study``."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from perp_cli.cli.common import (
    Common,
    ForceOpt,
    _make_run,
    _one_of,
    _parent,
    _parse_int_list,
    _parse_names,
    _store_root,
    _study_plan,
    _study_report,
    _user_errors,
    stage_command,
)
from perp_cli.errors import UserError
from perp_cli.names import POLICIES, VARIANTS

ExecutorOpt = Annotated[str, typer.Option(help="local (processes) | ray.")]
JobsOpt = Annotated[
    int,
    typer.Option(
        min=1,
        help="Jobs at a time, each in a lane with its share of the cores (Ray: CPUs).",
    ),
]
RayAddressOpt = Annotated[
    str | None, typer.Option("--ray-address", help="An existing Ray cluster [a local Ray].")
]


def _executor(executor: str, ray_address: str | None, jobs: int):
    """The executor's ``(submit, close)`` (``perp_cli.runs.lanes``): Ray's, or local processes
    in lanes that split this machine's cores (said on stderr)."""
    from perp_cli.runs import lanes

    if executor == "ray":
        return lanes.ray_executor(ray_address, jobs)
    cores = lanes.machine_cores()
    typer.echo(lanes.describe(lanes.split(cores, jobs), cores), err=True)
    return lanes.local_executor(jobs, cores)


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
    executor: ExecutorOpt = "local",
    jobs: JobsOpt = 2,
    ray_address: RayAddressOpt = None,
    force: ForceOpt = False,
) -> None:
    """Build every missing artifact of a δ × training seed × variant grid, then report over
    the seeds (mean and CI over seeds, paired differences, best of the seeds)."""
    from perp_cli.runs import sweep as grid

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
        submit, close = _executor(executor, ray_address, jobs)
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


@stage_command("study")
def study(
    ctx: typer.Context,
    common: Common,
    study_file: Annotated[Path, typer.Argument(help="A study file, e.g. experiments/claims.toml.")],
    executor: ExecutorOpt = "local",
    jobs: JobsOpt = 2,
    ray_address: RayAddressOpt = None,
    fmt: Annotated[str, typer.Option("--format", help="The claims table's format.")] = "rich",
    force: ForceOpt = False,
) -> None:
    """Build every missing artifact of a study (egos × δ × training seeds × policies, one
    eval of the baselines per ego and δ), then print its claims table."""
    import time

    from perp_cli.names import FORMATS
    from perp_cli.runs import study as studies
    from perp_cli.runs import sweep as grid

    with _user_errors():
        if common.seed is not None:
            raise UserError("perp study takes its training seeds from the study file, not --seed.")
        if common.config or common.set_ or _parent(ctx)["config"] or _parent(ctx)["set"]:
            raise UserError(
                "perp study takes its configs from the study file (study.egos, study.configs): "
                "put --config/--set values in one of those files."
            )
        _one_of(executor, "--executor", ("local", "ray"))
        fmt = _one_of(fmt, "--format", FORMATS)
        spec = studies.load(study_file, quick=common.quick)
        run = _make_run(ctx, dataclasses.replace(common, quick=False), force=force)
        root = _store_root(ctx, common.artifacts).resolve()
        shared = ["--artifacts", str(root), "--no-progress"]
        shared += ["--no-shipped"] * common.no_shipped + ["-v"] * common.verbose
        plan = _study_plan(run, spec)
        submit, close = _executor(executor, ray_address, jobs)
        logs = root / "logs" / "study" / spec.name
        began = time.monotonic()
        say = lambda line: typer.echo(line, err=True)  # noqa: E731
        try:
            progress = grid.execute(run, plan, shared, submit, jobs, logs, say, label="study")
        finally:
            close()
        say(
            f"study {spec.name}: {len(plan)} jobs ({progress.cached} cached, {progress.done} "
            f"built) in {time.monotonic() - began:.1f} s wall on {jobs} lane(s); logs in {logs}"
        )
        if progress.failed:
            raise UserError(
                f"{len(progress.failed)} job(s) of the study failed or could not run: "
                f"{'; '.join(progress.failed[:3])}; fix the cause and rerun the same study, "
                "which builds only what is missing."
            )
        typer.echo(_study_report(run, spec, plan, fmt), nl=False)


@stage_command("tune")
def tune(
    ctx: typer.Context,
    common: Common,
    tune_file: Annotated[
        Path, typer.Argument(help="A tune file, e.g. experiments/tune/quick.toml.")
    ],
    force: ForceOpt = False,
) -> None:
    """Search a PCP's recipe with Optuna: each trial's PCP trained by the pipeline, scored by
    a twin eval on held-out episodes; prints the trials, writes the best as a config layer."""
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import QUICK_CONFIG
    from perp_cli.tune import search, space

    with _user_errors():
        if common.config or common.set_ or _parent(ctx)["config"] or _parent(ctx)["set"]:
            raise UserError(
                "perp tune takes its configs from the tune file (tune.configs): put --config/"
                "--set values in one of those files, or search them in tune.space."
            )
        spec = space.load(tune_file, quick=common.quick)
        # The tune's configs, then (--quick) the tiny scale, which wins, as in a study.
        files = [*spec.configs, *([QUICK_CONFIG] if common.quick else [])]

        def config_of(sets: list[str]):
            return resolve_config(files, sets, common.seed)

        search.check(config_of, spec)  # before the store is opened: bad input writes nothing
        run = _make_run(ctx, dataclasses.replace(common, quick=False, config=files), force=force)

        def run_of(sets: list[str]):
            return dataclasses.replace(run, cfg=config_of(sets), force=False)

        artifact, cached = search.tune(run, spec, run_of)
        m = artifact.manifest.metrics
        if cached:
            run.log(f"cached: tune {artifact.id} (every one of its {m['trials']} trials is done)")
        typer.echo(
            f"{artifact.id}: {m['complete']} complete and {m['pruned']} pruned trials; best "
            f"trial {m['best_trial']}, fleet {m['best_score_fleet_speed']:.3f} m/s on the twin "
            f"({m['best_pcp']}). Its config layer: {artifact.file(search.BEST_FILE)} (judge it "
            "in SUMO with perp eval --config before shipping it)."
        )
