"""The ``perp`` command line: Typer only, no science.

Each command resolves the config, opens the store and calls one stage in ``perp_cli.stages``.
Stages (and torch, libsumo, stable-baselines3 behind them) are imported inside the commands
so that ``perp --help`` answers at once. A ``UserError`` becomes one sentence on stderr and a
non-zero exit; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from perp_cli import __version__
from perp_cli.errors import UserError

app = typer.Typer(
    name="perp",
    help="Reproduce and extend PeRP (personalized residual policies for traffic advisory) on SUMO.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
artifacts_app = typer.Typer(
    help="List, show and verify the artifacts in the store.", no_args_is_help=True
)
app.add_typer(artifacts_app, name="artifacts")

# ------------------------------------------------------------------ shared options

ArtifactsOpt = Annotated[
    Path | None,
    typer.Option(
        "--artifacts",
        metavar="DIR",
        help="Artifact store directory (env PERP_ARTIFACTS, default ./artifacts).",
    ),
]
ConfigOpt = Annotated[
    list[Path] | None,
    typer.Option("--config", metavar="FILE", help="TOML config file (repeatable, later wins)."),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set", metavar="KEY=VALUE", help="Override one config value, e.g. pcp.iterations=5."
    ),
]
SeedOpt = Annotated[int | None, typer.Option("--seed", min=0, help="Root seed of the run.")]
QuickOpt = Annotated[
    bool, typer.Option("--quick", help="Tiny scale for CI: experiments/quick.toml.")
]
NoProgressOpt = Annotated[bool, typer.Option("--no-progress", help="No progress bars.")]
VerboseOpt = Annotated[bool, typer.Option("--verbose", "-v", help="Say more.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Rebuild even if the artifact exists.")]
BuildMissingOpt = Annotated[
    bool, typer.Option("--build-missing", help="Build missing input artifacts instead of failing.")
]


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"perp {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    ctx: typer.Context,
    artifacts: ArtifactsOpt = None,
    config: ConfigOpt = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set", metavar="KEY=VALUE", help="Override one config value, e.g. pcp.iterations=5."
        ),
    ] = None,
    version: Annotated[
        bool | None,
        typer.Option(
            "--version", callback=_version_callback, is_eager=True, help="Show the version."
        ),
    ] = None,
) -> None:
    """Options given before the command name apply to it as if given after."""
    ctx.obj = {"artifacts": artifacts, "config": config or [], "set": set_ or []}
    # `kill` (SIGTERM) then unwinds like Ctrl-C, so a build in progress removes its staging.
    signal.signal(signal.SIGTERM, _interrupt)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def _user_errors() -> Iterator[None]:
    """One sentence and an exit code for a user's mistake; no traceback."""
    try:
        yield
    except UserError as exc:
        typer.secho(f"error: {exc}", err=True, fg="red")
        raise typer.Exit(exc.exit_code) from None
    except KeyboardInterrupt:
        typer.secho("interrupted: nothing was written to the store.", err=True, fg="yellow")
        raise typer.Exit(130) from None


def _make_run(
    ctx: typer.Context,
    artifacts: Path | None,
    config: list[Path] | None,
    sets: list[str] | None,
    seed: int | None,
    quick: bool,
    no_progress: bool,
    verbose: bool,
    force: bool = False,
    build_missing: bool = False,
):
    from perp_cli.config import resolve_config
    from perp_cli.runtime import EXPERIMENTS_DIR, Run
    from perp_cli.store import ArtifactStore

    parent = ctx.obj or {"artifacts": None, "config": [], "set": []}
    files: list[Path] = []
    if quick:
        files.append(EXPERIMENTS_DIR / "quick.toml")
    files += [*parent["config"], *(config or [])]
    cfg = resolve_config(files, [*parent["set"], *(sets or [])], seed)
    root = artifacts or parent["artifacts"] or Path(os.environ.get("PERP_ARTIFACTS", "artifacts"))
    store = ArtifactStore(root)
    return Run(
        cfg=cfg,
        store=store,
        progress=not no_progress and sys.stderr.isatty(),
        verbose=verbose,
        force=force,
        build_missing=build_missing,
    )


def _not_built(stage: str) -> None:
    raise UserError(f"`perp {stage}` is not built yet in perp {__version__}.")


def _stage(name: str):
    """Import a stage module, or say it is not built yet."""
    import importlib

    try:
        return importlib.import_module(f"perp_cli.stages.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"perp_cli.stages.{name}":
            _not_built(name.replace("_", "-"))
        raise


def _parse_int_list(raw: str, option: str) -> list[int]:
    values = []
    for part in raw.split(","):
        part = part.strip()
        if not part.isdigit() or int(part) < 1:
            raise UserError(
                f"{option} {raw!r}: each value must be a positive integer, e.g. {option} 10,20."
            )
        values.append(int(part))
    return values


def _parse_names(raw: str, option: str, valid: tuple[str, ...]) -> list[str]:
    names = [n.strip().lower() for n in raw.split(",") if n.strip()]
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise UserError(
            f"{option}: unknown name(s) {', '.join(unknown)}; valid: {', '.join(valid)}."
        )
    return names


def _one_of(raw: str, option: str, valid: tuple[str, ...]) -> str:
    value = raw.strip().lower()
    if value not in valid:
        raise UserError(f"{option} {raw!r} is not one of: {', '.join(valid)}.")
    return value


DeltaOpt = Annotated[
    int,
    typer.Option("--delta", min=1, help="Hold length δ in sim steps (the paper: 1,10,20,50,100)."),
]

# ------------------------------------------------------------------ stages


@app.command("train-pcp")
def train_pcp(
    ctx: typer.Context,
    delta: DeltaOpt = 20,
    iterations: Annotated[int | None, typer.Option(min=1, help="TRPO iterations.")] = None,
    n_envs: Annotated[int | None, typer.Option("--n-envs", min=1, help="SUMO processes.")] = None,
    trials: Annotated[
        int | None, typer.Option(min=1, help="Seeds to train; keep the best.")
    ] = None,
    artifacts: ArtifactsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    quick: QuickOpt = False,
    no_progress: NoProgressOpt = False,
    verbose: VerboseOpt = False,
    force: ForceOpt = False,
) -> None:
    """Train the piecewise-constant policy (PCP) for one hold length with TRPO."""
    extra = _flag_sets(
        ("pcp.iterations", iterations), ("pcp.n_envs", n_envs), ("pcp.trials", trials)
    )
    with _user_errors():
        run = _make_run(
            ctx,
            artifacts,
            config,
            [*(set_ or []), *extra],
            seed,
            quick,
            no_progress,
            verbose,
            force=force,
        )
        artifact = _stage("train_pcp").run(run, delta)
        typer.echo(artifact.id)


@app.command("collect")
def collect(
    ctx: typer.Context,
    delta: DeltaOpt = 20,
    rollouts: Annotated[int | None, typer.Option(min=1, help="Rollouts, traits balanced.")] = None,
    artifacts: ArtifactsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    quick: QuickOpt = False,
    no_progress: NoProgressOpt = False,
    verbose: VerboseOpt = False,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Collect the DTI dataset: windows of ego states under the PCP's advice, five traits."""
    extra = _flag_sets(("collect.rollouts", rollouts))
    with _user_errors():
        run = _make_run(
            ctx,
            artifacts,
            config,
            [*(set_ or []), *extra],
            seed,
            quick,
            no_progress,
            verbose,
            force=force,
            build_missing=build_missing,
        )
        artifact = _stage("collect").run(run, delta)
        typer.echo(artifact.id)


@app.command("train-dti")
def train_dti(
    ctx: typer.Context,
    datasets: Annotated[
        str | None, typer.Option(help="Dataset ids, comma-separated [every dataset in the store].")
    ] = None,
    epochs: Annotated[int | None, typer.Option(min=1, help="Maximum epochs.")] = None,
    artifacts: ArtifactsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    quick: QuickOpt = False,
    no_progress: NoProgressOpt = False,
    verbose: VerboseOpt = False,
    force: ForceOpt = False,
) -> None:
    """Train the driver-trait-inference LSTM-VAE on collected datasets."""
    extra = _flag_sets(("dti.epochs", epochs))
    ids = [d.strip() for d in datasets.split(",") if d.strip()] if datasets else None
    with _user_errors():
        run = _make_run(
            ctx,
            artifacts,
            config,
            [*(set_ or []), *extra],
            seed,
            quick,
            no_progress,
            verbose,
            force=force,
        )
        artifact = _stage("train_dti").run(run, ids)
        typer.echo(artifact.id)


@app.command("train-perp")
def train_perp(
    ctx: typer.Context,
    delta: DeltaOpt = 20,
    variant: Annotated[str, typer.Option(help="perp | vrp | tarp")] = "perp",
    iterations: Annotated[int | None, typer.Option(min=1, help="TRPO iterations.")] = None,
    reward: Annotated[str | None, typer.Option(help="paper | speed")] = None,
    n_envs: Annotated[int | None, typer.Option("--n-envs", min=1, help="SUMO processes.")] = None,
    artifacts: ArtifactsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    quick: QuickOpt = False,
    no_progress: NoProgressOpt = False,
    verbose: VerboseOpt = False,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Train a residual policy (PeRP, V-RP or TA-RP) on the frozen PCP of a hold length."""
    extra = _flag_sets(
        ("residual.iterations", iterations),
        ("residual.reward", reward),
        ("residual.n_envs", n_envs),
    )
    with _user_errors():
        variant = _one_of(variant, "--variant", ("perp", "vrp", "tarp"))
        run = _make_run(
            ctx,
            artifacts,
            config,
            [*(set_ or []), *extra],
            seed,
            quick,
            no_progress,
            verbose,
            force=force,
            build_missing=build_missing,
        )
        artifact = _stage("train_perp").run(run, delta, variant)
        typer.echo(artifact.id)


POLICIES = ("osl", "pcp", "vrp", "tarp", "perp")


@app.command("eval")
def evaluate(
    ctx: typer.Context,
    delta: Annotated[
        str | None,
        typer.Option("--delta", help="Hold lengths, comma-separated [every δ with a PCP]."),
    ] = None,
    policy: Annotated[str, typer.Option(help="The policy under test.")] = "perp",
    baselines: Annotated[
        str, typer.Option(help="Baselines, comma-separated.")
    ] = "osl,pcp,vrp,tarp",
    rollouts: Annotated[int | None, typer.Option(min=1, help="Rollouts per policy and δ.")] = None,
    jobs: Annotated[int | None, typer.Option(min=1, help="Processes running rollouts.")] = None,
    artifacts: ArtifactsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    quick: QuickOpt = False,
    no_progress: NoProgressOpt = False,
    verbose: VerboseOpt = False,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Evaluate policies with paired rollouts and print the paper's tables."""
    extra = _flag_sets(("eval.rollouts", rollouts), ("eval.jobs", jobs))
    with _user_errors():
        deltas = _parse_int_list(delta, "--delta") if delta else None
        names = _parse_names(policy, "--policy", POLICIES)
        names += [b for b in _parse_names(baselines, "--baselines", POLICIES) if b not in names]
        run = _make_run(
            ctx,
            artifacts,
            config,
            [*(set_ or []), *extra],
            seed,
            quick,
            no_progress,
            verbose,
            force=force,
            build_missing=build_missing or quick,
        )
        _stage("evaluate").run(run, deltas, names, quick=quick)


@app.command("report")
def report(
    ctx: typer.Context,
    eval_ids: Annotated[list[str] | None, typer.Argument(help="Eval artifact ids.")] = None,
    latest: Annotated[bool, typer.Option(help="Use the newest eval of each δ.")] = False,
    fmt: Annotated[
        str, typer.Option("--format", help="rich | markdown | latex | csv | json")
    ] = "rich",
    out: Annotated[Path | None, typer.Option(help="Also write tables and figures here.")] = None,
    compare_paper: Annotated[
        bool, typer.Option("--compare-paper", help="Print the paper's numbers beside ours.")
    ] = False,
    artifacts: ArtifactsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    quick: QuickOpt = False,
    no_progress: NoProgressOpt = False,
    verbose: VerboseOpt = False,
    force: ForceOpt = False,
) -> None:
    """Render the tables and figures of evaluated policies (reads artifacts, never simulates)."""
    with _user_errors():
        fmt = _one_of(fmt, "--format", ("rich", "markdown", "latex", "csv", "json"))
        run = _make_run(
            ctx, artifacts, config, set_, seed, quick, no_progress, verbose, force=force
        )
        _stage("report").run(
            run, eval_ids or [], latest=latest, fmt=fmt, out=out, compare_paper=compare_paper
        )


def _flag_sets(*pairs: tuple[str, object]) -> list[str]:
    """Dedicated flags are shorthands for ``--set``; they win over files and earlier --set."""
    return [f"{key}={value}" for key, value in pairs if value is not None]


# ------------------------------------------------------------------ artifacts


def _store(ctx: typer.Context, artifacts: Path | None):
    from perp_cli.store import ArtifactStore

    parent = (ctx.parent.obj if ctx.parent else None) or {}
    root = (
        artifacts or parent.get("artifacts") or Path(os.environ.get("PERP_ARTIFACTS", "artifacts"))
    )
    return ArtifactStore(root)


@artifacts_app.callback()
def _artifacts_main(ctx: typer.Context) -> None:
    ctx.obj = (ctx.parent.obj if ctx.parent else None) or {}


@artifacts_app.command("list")
def artifacts_list(
    ctx: typer.Context,
    kind: Annotated[str | None, typer.Option(help="Only this kind.")] = None,
    artifacts: ArtifactsOpt = None,
) -> None:
    """A table of the artifacts: id, kind, created, inputs, size."""
    from rich.console import Console
    from rich.table import Table

    from perp_cli.store import KINDS

    with _user_errors():
        if kind is not None:
            kind = _one_of(kind, "--kind", KINDS)
        store = _store(ctx, artifacts)
        table = Table(title=f"artifacts in {store.root}")
        for column in ("id", "kind", "created (UTC)", "inputs", "size"):
            table.add_column(column)
        for manifest in store.manifests(kind):
            table.add_row(
                manifest.id,
                manifest.kind,
                manifest.created_utc.replace("+00:00", ""),
                ", ".join(i.id for i in manifest.inputs) or "—",
                _human_bytes(store.size_bytes(manifest)),
            )
        Console().print(table)


@artifacts_app.command("show")
def artifacts_show(
    ctx: typer.Context,
    artifact_id: Annotated[str, typer.Argument(help="Artifact id.")],
    artifacts: ArtifactsOpt = None,
) -> None:
    """The manifest of one artifact, pretty-printed."""
    from rich.console import Console
    from rich.json import JSON

    with _user_errors():
        artifact = _store(ctx, artifacts).get(artifact_id, verify=False)
        Console().print(JSON(artifact.manifest.model_dump_json()))


@artifacts_app.command("verify")
def artifacts_verify(
    ctx: typer.Context,
    artifact_id: Annotated[str | None, typer.Argument(help="One artifact [all].")] = None,
    artifacts: ArtifactsOpt = None,
) -> None:
    """Check every file against its manifest's sha256; exit 1 naming each failure."""
    with _user_errors():
        checked, problems = _store(ctx, artifacts).verify(artifact_id)
    for problem in problems:
        typer.secho(f"FAIL {problem}", err=True, fg="red")
    if problems:
        typer.echo(f"{len(problems)} problem(s) in {checked} artifact(s).")
        raise typer.Exit(1)
    typer.echo(f"ok: {checked} artifact(s) verified.")


def _human_bytes(size: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size} B"
