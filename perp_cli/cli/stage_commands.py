"""The stage commands of ``perp``: one per stage in ``perp_cli.stages``, each a thin call.

A command turns its own options into ``--set`` overrides (``_flag_sets``), makes the ``Run``
(``_make_run``: config, store, progress) and calls its stage, imported inside the command so
that ``perp --help`` loads no stage, torch or libsumo. No science here.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from perp_cli.cli.common import (
    BuildMissingOpt,
    Common,
    DeltaOpt,
    ForceOpt,
    _flag_sets,
    _make_run,
    _one_of,
    _parse_int_list,
    _parse_names,
    _study_plan,
    _study_report,
    _user_errors,
    stage_command,
)
from perp_cli.errors import UserError
from perp_cli.names import DRIVER_MODELS, FORMATS, POLICIES, VARIANTS

#: One flag and one default for `perp eval` and `perp report`: they print one eval alike.
ComparePaperOpt = Annotated[
    bool,
    typer.Option(
        "--compare-paper/--no-compare-paper",
        help="The paper's numbers beside ours, where the evals ran the paper's ring.",
    ),
]


@stage_command("train-pcp")
def train_pcp(
    ctx: typer.Context,
    common: Common,
    delta: DeltaOpt = 20,
    iterations: Annotated[
        int | None, typer.Option(min=1, help="TRPO iterations [pcp.iterations].")
    ] = None,
    n_envs: Annotated[
        int | None, typer.Option("--n-envs", min=1, help="SUMO processes [pcp.n_envs].")
    ] = None,
    trials: Annotated[
        int | None, typer.Option(min=1, help="Seeds to train; keep the best [pcp.trials].")
    ] = None,
    force: ForceOpt = False,
) -> None:
    """Train the piecewise-constant policy (PCP) for one hold length with TRPO."""
    from perp_cli.stages import train_pcp as stage

    extra = _flag_sets(
        ("pcp.iterations", iterations), ("pcp.n_envs", n_envs), ("pcp.trials", trials)
    )
    with _user_errors():
        run = _make_run(ctx, common, extra, force=force)
        typer.echo(stage.train_pcp(run, delta).id)


@stage_command("import-pcp")
def import_pcp(
    ctx: typer.Context,
    common: Common,
    directory: Annotated[
        Path, typer.Argument(help="The authors' release: hc_<δ>/model-<N>.pth and config.yaml.")
    ],
    delta: Annotated[
        str | None,
        typer.Option("--delta", help="Hold lengths to import, comma-separated [all in DIR]."),
    ] = None,
    force: ForceOpt = False,
) -> None:
    """Import the authors' released PCPs as pcp artifacts (used with --set pcp.source=authors)."""
    from perp_cli.stages import import_pcp as stage

    with _user_errors():
        deltas = _parse_int_list(delta, "--delta") if delta else None
        run = _make_run(ctx, common, ["pcp.source=authors"], force=force)
        for artifact in stage.import_pcps(run, directory, deltas):
            typer.echo(artifact.id)


@stage_command("collect")
def collect(
    ctx: typer.Context,
    common: Common,
    delta: DeltaOpt = 20,
    rollouts: Annotated[
        int | None,
        typer.Option(min=1, help="Rollouts, traits balanced [collect.rollouts]."),
    ] = None,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Collect the DTI dataset: windows of ego states under the PCP's advice, five traits."""
    from perp_cli import pipeline
    from perp_cli.stages import plan

    with _user_errors():
        run = _make_run(
            ctx,
            common,
            _flag_sets(("collect.rollouts", rollouts)),
            force=force,
            build_missing=build_missing,
        )
        typer.echo(plan.build(run, pipeline.dataset(delta)).id)


@stage_command("train-dti")
def train_dti(
    ctx: typer.Context,
    common: Common,
    deltas: Annotated[
        str | None,
        typer.Option(
            "--deltas",
            help="Hold lengths whose datasets it trains on, comma-separated [dti.deltas].",
        ),
    ] = None,
    epochs: Annotated[int | None, typer.Option(min=1, help="Maximum epochs [dti.epochs].")] = None,
    drives: Annotated[
        list[str] | None,
        typer.Option(
            "--drives",
            metavar="ID",
            help="Drives (perp drive) whose trait to infer beside the five, in the latent plot "
            "and the metrics; never trained on (repeatable or comma-separated) [dti.drives].",
        ),
    ] = None,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Train the driver-trait-inference LSTM-VAE on the datasets of the config's hold lengths."""
    import json

    from perp_cli import pipeline
    from perp_cli.stages import plan

    with _user_errors():
        extra = _flag_sets(("dti.epochs", epochs))
        if deltas:
            extra.append(f"dti.deltas={_parse_int_list(deltas, '--deltas')}")
        if drives:
            extra.append(f"dti.drives={json.dumps(_drive_ids(ctx, common, drives))}")
        run = _make_run(ctx, common, extra, force=force, build_missing=build_missing)
        if build_missing:
            plan.announce(run, plan.steps(run, pipeline.dti())[:-1])
        typer.echo(plan.build(run, pipeline.dti()).id)


def _drive_ids(ctx: typer.Context, common: Common, given: list[str]) -> list[str]:
    """Whole drive ids, sorted, from ids or unique prefixes (repeated or comma-separated):
    the DTI's id names them."""
    from perp_cli.store.manifest_rules import is_artifact_id

    store = _make_run(ctx, common).store
    ids = set()
    for text in (t.strip() for part in given for t in part.split(",")):
        if text:
            # A whole id is looked up by the stage (a missing drive is a sentence there).
            ids.add(text if is_artifact_id("drive", text) else store.get(text).id)
    wrong = sorted(i for i in ids if not is_artifact_id("drive", i))
    if wrong:
        raise UserError(f"--drives {', '.join(wrong)}: not a drive; pass drive ids.")
    return sorted(ids)


@stage_command("train-perp")
def train_perp(
    ctx: typer.Context,
    common: Common,
    delta: DeltaOpt = 20,
    variant: Annotated[str, typer.Option(help=" | ".join(VARIANTS))] = "perp",
    iterations: Annotated[
        int | None, typer.Option(min=1, help="TRPO iterations [residual.iterations].")
    ] = None,
    reward: Annotated[
        str | None, typer.Option(help="paper | speed | fleet [residual.reward].")
    ] = None,
    n_envs: Annotated[
        int | None, typer.Option("--n-envs", min=1, help="SUMO processes [residual.n_envs].")
    ] = None,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Train a residual policy (PeRP, V-RP or TA-RP) on the frozen PCP of a hold length."""
    from perp_cli import pipeline
    from perp_cli.stages import plan

    extra = _flag_sets(
        ("residual.iterations", iterations),
        ("residual.reward", reward),
        ("residual.n_envs", n_envs),
    )
    with _user_errors():
        variant = _one_of(variant, "--variant", VARIANTS)
        run = _make_run(ctx, common, extra, force=force, build_missing=build_missing)
        node = pipeline.residual(delta, variant)
        if build_missing:
            plan.announce(run, plan.steps(run, node)[:-1])
        typer.echo(plan.build(run, node).id)


@stage_command("eval")
def evaluate(
    ctx: typer.Context,
    common: Common,
    delta: Annotated[
        str | None,
        typer.Option(
            "--delta", help="Hold lengths, comma-separated [eval.deltas, else every δ with a PCP]."
        ),
    ] = None,
    policy: Annotated[
        str, typer.Option(help=f"The policy under test: {' | '.join(POLICIES)}.")
    ] = "perp",
    baselines: Annotated[str, typer.Option(help="Baselines, comma-separated.")] = (
        "osl,pcp,vrp,tarp"
    ),
    rollouts: Annotated[
        int | None, typer.Option(min=1, help="Rollouts per policy and δ [eval.rollouts].")
    ] = None,
    jobs: Annotated[
        int | None, typer.Option(min=1, help="Processes running rollouts [eval.jobs].")
    ] = None,
    driver: Annotated[
        str | None,
        typer.Option(
            help=f"The driver model judging every policy: {' | '.join(DRIVER_MODELS)} "
            "[eval.driver; its parameters are the [driver] keys]."
        ),
    ] = None,
    compare_paper: ComparePaperOpt = True,
    draw_report: Annotated[
        bool,
        typer.Option(
            "--report/--no-report",
            help="Then print the tables and draw the figures (the report artifact); a sweep's "
            "or study's evals, which it reads itself, skip it.",
        ),
    ] = True,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Evaluate policies with paired rollouts and print the paper's tables."""
    from perp_cli import pipeline
    from perp_cli.stages import evaluate as stage
    from perp_cli.stages import plan, report

    with _user_errors():
        deltas = _parse_int_list(delta, "--delta") if delta else None
        names = _parse_names(policy, "--policy", POLICIES)
        names += [b for b in _parse_names(baselines, "--baselines", POLICIES) if b not in names]
        if driver is not None:
            driver = _one_of(driver, "--driver", DRIVER_MODELS)
        run = _make_run(
            ctx,
            common,
            _flag_sets(("eval.rollouts", rollouts), ("eval.jobs", jobs), ("eval.driver", driver)),
            force=force,
            build_missing=build_missing or common.quick,
        )
        if run.build_missing:
            for d in deltas or list(run.cfg.eval.deltas or []):
                plan.announce(run, plan.steps(run, pipeline.evaluation(d, names)))
        evals = stage.evaluate_deltas(run, deltas, names, plan.need(run))
        if not draw_report:
            return
        # The report of what was just evaluated: its own artifact, never forced.
        again = dataclasses.replace(run, force=False)
        report.run(again, evals, fmt="rich", compare_paper=compare_paper)


@stage_command("report")
def report(
    ctx: typer.Context,
    common: Common,
    eval_ids: Annotated[
        list[str] | None, typer.Argument(help="Eval artifact ids (or unique prefixes).")
    ] = None,
    latest: Annotated[bool, typer.Option(help="This config's newest eval of each δ.")] = False,
    fmt: Annotated[str, typer.Option("--format", help=" | ".join(FORMATS))] = "rich",
    out: Annotated[Path | None, typer.Option(help="Also write tables and figures here.")] = None,
    compare_paper: ComparePaperOpt = True,
    mixed: Annotated[
        bool,
        typer.Option("--mixed", help="Allow evals of different configs or seeds in one report."),
    ] = False,
    claims: Annotated[
        Path | None,
        typer.Option(
            "--claims",
            metavar="STUDY",
            help="The claims table of a built study (e.g. experiments/claims.toml).",
        ),
    ] = None,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite",
            help="Let --out replace files that no perp report wrote there (or that changed).",
        ),
    ] = False,
    drive: Annotated[
        str | None,
        typer.Option(
            "--drive",
            metavar="ID",
            help="The report of a drive (perp drive): offset from the advice, the ring's speed "
            "against a simulated driver, the trait a DTI inferred.",
        ),
    ] = None,
    force: ForceOpt = False,
) -> None:
    """Render the tables and figures of evaluated policies (reads artifacts, never simulates)."""
    from perp_cli.stages import report as stage
    from perp_cli.stages.latest import select_evals

    with _user_errors():
        fmt = _one_of(fmt, "--format", FORMATS)
        if drive is not None:
            from perp_cli.stages import drive_report

            if eval_ids or latest or claims is not None:
                raise UserError(
                    "--drive reports one drive on its own: drop the eval ids, --latest and "
                    "--claims."
                )
            run = _make_run(ctx, common, force=force)
            drive_report.run(run, drive, fmt=fmt, out=out, overwrite=overwrite)
            return
        if claims is not None:
            from perp_cli.runs import study

            if eval_ids or latest or out is not None:
                raise UserError(
                    "--claims reads its evals from the study file: drop the eval ids, --latest "
                    "and --out."
                )
            spec = study.load(claims, quick=common.quick)
            run = _make_run(ctx, dataclasses.replace(common, quick=False))
            typer.echo(_study_report(run, spec, _study_plan(run, spec), fmt), nl=False)
            return
        run = _make_run(ctx, common, force=force)
        evals = select_evals(run, eval_ids or [], latest=latest, mixed=mixed)
        stage.run(run, evals, fmt=fmt, out=out, compare_paper=compare_paper, overwrite=overwrite)
