"""The ``perp`` command line: Typer only, no science.

Each command resolves the config, opens the store (the user's, with the shipped store as a
read-only layer under it) and calls one stage in ``perp_cli.stages``. Stages (and torch,
libsumo, stable-baselines3 behind them) are imported inside the commands so that
``perp --help`` answers at once. A ``UserError`` becomes one sentence on stderr and a
non-zero exit; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import signal
import sys
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import typer

from perp_cli import __version__
from perp_cli.errors import UserError
from perp_cli.names import FORMATS, POLICIES, VARIANTS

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
config_app = typer.Typer(help="Show the config: every key, its value and what it means.")
app.add_typer(config_app, name="config")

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
        "--set",
        metavar="KEY=VALUE",
        help="Override one config value, e.g. pcp.iterations=5 (`perp config show` lists keys).",
    ),
]
NoShippedOpt = Annotated[
    bool,
    typer.Option(
        "--no-shipped",
        help="Leave out the shipped store of paper-scale artifacts (a read-only layer).",
    ),
]
ForceOpt = Annotated[bool, typer.Option("--force", help="Rebuild even if the artifact exists.")]
BuildMissingOpt = Annotated[
    bool,
    typer.Option(
        "--build-missing", help="Build missing or stale input artifacts instead of failing."
    ),
]
DeltaOpt = Annotated[
    int,
    typer.Option("--delta", min=1, help="Hold length δ in sim steps (the paper: 1,10,20,50,100)."),
]

#: Options every stage command takes, gathered into ``Common`` by ``stage_command``.
_COMMON: dict[str, tuple[object, object]] = {
    "artifacts": (ArtifactsOpt, None),
    "config": (ConfigOpt, None),
    "set_": (SetOpt, None),
    "seed": (Annotated[int | None, typer.Option("--seed", min=0, help="Root seed.")], None),
    "quick": (
        Annotated[bool, typer.Option("--quick", help="Tiny scale for CI: experiments/quick.toml.")],
        False,
    ),
    "no_progress": (
        Annotated[bool, typer.Option("--no-progress", help="No progress bars or lines.")],
        False,
    ),
    "verbose": (Annotated[bool, typer.Option("--verbose", "-v", help="Say more.")], False),
    "no_shipped": (NoShippedOpt, False),
}


@dataclass
class Common:
    """The options shared by every stage command."""

    artifacts: Path | None = None
    config: list[Path] | None = None
    set_: list[str] | None = None
    seed: int | None = None
    quick: bool = False
    no_progress: bool = False
    verbose: bool = False
    no_shipped: bool = False
    extra_sets: list[str] = field(default_factory=list)


def stage_command(name: str) -> Callable:
    """``app.command(name)`` for a function taking ``common: Common``: adds the shared options
    to its signature once, instead of eight copies per command."""

    def decorate(func: Callable) -> Callable:
        hints = typing.get_type_hints(func, include_extras=True)
        signature = inspect.signature(func)
        own = [
            p.replace(annotation=hints[p.name])
            for p in signature.parameters.values()
            if p.name != "common"
        ]
        shared = [
            inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, default=d, annotation=a)
            for n, (a, d) in _COMMON.items()
        ]

        @functools.wraps(func)
        def wrapper(*args, **kwargs):
            common = Common(**{n: kwargs.pop(n) for n in _COMMON})
            return func(*args, common=common, **kwargs)

        wrapper.__signature__ = signature.replace(parameters=[*own, *shared])
        wrapper.__annotations__ = {p.name: p.annotation for p in [*own, *shared]}
        del wrapper.__wrapped__  # Typer must read the new signature, not the function's
        return app.command(name)(wrapper)

    return decorate


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"perp {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    ctx: typer.Context,
    artifacts: ArtifactsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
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
        typer.secho(
            "interrupted: the artifact being built was discarded; the ones finished before "
            "stay in the store and are reused when you rerun the command.",
            err=True,
            fg="yellow",
        )
        raise typer.Exit(130) from None


def _parent(ctx: typer.Context) -> dict:
    node: typer.Context | None = ctx
    while node is not None:
        if isinstance(node.obj, dict) and "set" in node.obj:
            return node.obj
        node = node.parent
    return {"artifacts": None, "config": [], "set": []}


def _store_root(ctx: typer.Context, artifacts: Path | None) -> Path:
    return (
        artifacts
        or _parent(ctx)["artifacts"]
        or Path(os.environ.get("PERP_ARTIFACTS", "artifacts"))
    )


def _make_run(
    ctx: typer.Context,
    common: Common,
    extra_sets: list[str] = (),  # type: ignore[assignment]
    force: bool = False,
    build_missing: bool = False,
):
    from perp_cli.config import resolve_config
    from perp_cli.runtime import EXPERIMENTS_DIR, Run, open_store

    parent = _parent(ctx)
    files: list[Path] = []
    if common.quick:
        files.append(EXPERIMENTS_DIR / "quick.toml")
    files += [*parent["config"], *(common.config or [])]
    cfg = resolve_config(files, [*parent["set"], *(common.set_ or []), *extra_sets], common.seed)
    store = open_store(_store_root(ctx, common.artifacts), shipped=not common.no_shipped)
    return Run(
        cfg=cfg,
        store=store,
        progress=not common.no_progress,
        verbose=common.verbose,
        force=force,
        build_missing=build_missing,
    )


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


def _flag_sets(*pairs: tuple[str, object]) -> list[str]:
    """Dedicated flags are shorthands for ``--set``; they win over files and earlier --set."""
    return [f"{key}={value}" for key, value in pairs if value is not None]


# ------------------------------------------------------------------ stages


@stage_command("train-pcp")
def train_pcp(
    ctx: typer.Context,
    common: Common,
    delta: DeltaOpt = 20,
    iterations: Annotated[
        int | None, typer.Option(min=1, help="TRPO iterations [pcp.iterations: 1000].")
    ] = None,
    n_envs: Annotated[
        int | None, typer.Option("--n-envs", min=1, help="SUMO processes [pcp.n_envs: 1].")
    ] = None,
    trials: Annotated[
        int | None, typer.Option(min=1, help="Seeds to train; keep the best [pcp.trials: 1].")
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
        typer.echo(stage.run(run, delta).id)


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
        for artifact in stage.run(run, directory, deltas):
            typer.echo(artifact.id)


@stage_command("collect")
def collect(
    ctx: typer.Context,
    common: Common,
    delta: DeltaOpt = 20,
    rollouts: Annotated[
        int | None,
        typer.Option(min=1, help="Rollouts, traits balanced [collect.rollouts: 50]."),
    ] = None,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Collect the DTI dataset: windows of ego states under the PCP's advice, five traits."""
    from perp_cli.stages import collect as stage

    with _user_errors():
        run = _make_run(
            ctx,
            common,
            _flag_sets(("collect.rollouts", rollouts)),
            force=force,
            build_missing=build_missing,
        )
        typer.echo(stage.run(run, delta).id)


@stage_command("train-dti")
def train_dti(
    ctx: typer.Context,
    common: Common,
    deltas: Annotated[
        str | None,
        typer.Option(
            "--deltas",
            help="Hold lengths whose datasets it trains on, comma-separated "
            "[dti.deltas: 1,10,20,50,100].",
        ),
    ] = None,
    epochs: Annotated[
        int | None, typer.Option(min=1, help="Maximum epochs [dti.epochs: 100].")
    ] = None,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Train the driver-trait-inference LSTM-VAE on the datasets of the config's hold lengths."""
    from perp_cli.stages import train_dti as stage

    with _user_errors():
        extra = _flag_sets(("dti.epochs", epochs))
        if deltas:
            extra.append(f"dti.deltas={_parse_int_list(deltas, '--deltas')}")
        run = _make_run(ctx, common, extra, force=force, build_missing=build_missing)
        if build_missing:
            from perp_cli.stages import plan

            plan.announce(run, plan.dti(run)[:-1])
        typer.echo(stage.run(run).id)


@stage_command("train-perp")
def train_perp(
    ctx: typer.Context,
    common: Common,
    delta: DeltaOpt = 20,
    variant: Annotated[str, typer.Option(help=" | ".join(VARIANTS))] = "perp",
    iterations: Annotated[
        int | None, typer.Option(min=1, help="TRPO iterations [residual.iterations: 200].")
    ] = None,
    reward: Annotated[
        str | None, typer.Option(help="paper | speed [residual.reward: paper].")
    ] = None,
    n_envs: Annotated[
        int | None, typer.Option("--n-envs", min=1, help="SUMO processes [residual.n_envs: 1].")
    ] = None,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Train a residual policy (PeRP, V-RP or TA-RP) on the frozen PCP of a hold length."""
    from perp_cli.stages import train_perp as stage

    extra = _flag_sets(
        ("residual.iterations", iterations),
        ("residual.reward", reward),
        ("residual.n_envs", n_envs),
    )
    with _user_errors():
        variant = _one_of(variant, "--variant", VARIANTS)
        run = _make_run(ctx, common, extra, force=force, build_missing=build_missing)
        if build_missing:
            from perp_cli.stages import plan

            plan.announce(run, plan.residual(run, delta, variant)[:-1])
        typer.echo(stage.run(run, delta, variant).id)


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
        int | None, typer.Option(min=1, help="Rollouts per policy and δ [eval.rollouts: 100].")
    ] = None,
    jobs: Annotated[
        int | None, typer.Option(min=1, help="Processes running rollouts [eval.jobs: 1].")
    ] = None,
    force: ForceOpt = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Evaluate policies with paired rollouts and print the paper's tables."""
    from perp_cli.stages import evaluate as stage
    from perp_cli.stages import report

    with _user_errors():
        deltas = _parse_int_list(delta, "--delta") if delta else None
        names = _parse_names(policy, "--policy", POLICIES)
        names += [b for b in _parse_names(baselines, "--baselines", POLICIES) if b not in names]
        run = _make_run(
            ctx,
            common,
            _flag_sets(("eval.rollouts", rollouts), ("eval.jobs", jobs)),
            force=force,
            build_missing=build_missing or common.quick,
        )
        if run.build_missing:
            from perp_cli.stages import plan

            for d in deltas or list(run.cfg.eval.deltas or []):
                plan.announce(run, plan.evaluation(run, d, names))
        evals = stage.run(run, deltas, names)
        # The report of what was just evaluated: its own artifact, never forced.
        report.run(dataclasses_replace(run, force=False), evals, fmt="rich", compare_paper=True)


def dataclasses_replace(run, **changes):
    import dataclasses

    return dataclasses.replace(run, **changes)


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
    compare_paper: Annotated[
        bool, typer.Option("--compare-paper", help="Print the paper's numbers beside ours.")
    ] = False,
    mixed: Annotated[
        bool,
        typer.Option("--mixed", help="Allow evals of different configs or seeds in one report."),
    ] = False,
    force: ForceOpt = False,
) -> None:
    """Render the tables and figures of evaluated policies (reads artifacts, never simulates)."""
    from perp_cli.stages import report as stage

    with _user_errors():
        fmt = _one_of(fmt, "--format", FORMATS)
        run = _make_run(ctx, common, force=force)
        evals = stage.select_evals(run, eval_ids or [], latest=latest, mixed=mixed)
        stage.run(run, evals, fmt=fmt, out=out, compare_paper=compare_paper)


# ------------------------------------------------------------------ config


@config_app.command("show")
def config_show(
    ctx: typer.Context,
    defaults: Annotated[
        bool, typer.Option("--defaults", help="The built-in defaults, ignoring files and --set.")
    ] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    quick: Annotated[bool, typer.Option("--quick", help="Apply experiments/quick.toml.")] = False,
) -> None:
    """Every config key with its value and what it means (the keys `--set` takes)."""
    from perp_cli.config import describe, resolve_config
    from perp_cli.runtime import EXPERIMENTS_DIR

    with _user_errors():
        parent = _parent(ctx)
        files = (
            []
            if defaults
            else [
                *([EXPERIMENTS_DIR / "quick.toml"] if quick else []),
                *parent["config"],
                *(config or []),
            ]
        )
        sets = [] if defaults else [*parent["set"], *(set_ or [])]
        for key, value, description in describe(resolve_config(files, sets)):
            typer.echo(f"{key} = {value}" + (f"    # {description}" if description else ""))


# ------------------------------------------------------------------ artifacts


def _open_store(ctx: typer.Context, artifacts: Path | None, no_shipped: bool):
    from perp_cli.runtime import open_store

    root = _store_root(ctx, artifacts)
    if root.exists() and not root.is_dir():
        raise UserError(f"artifact store {root} is a file, not a directory.")
    if not root.exists():
        raise UserError(
            f"artifact store {root} does not exist: check the path given to --artifacts or "
            "PERP_ARTIFACTS (a command that builds something creates it)."
        )
    return open_store(root, shipped=not no_shipped)


@artifacts_app.command("list")
def artifacts_list(
    ctx: typer.Context,
    kind: Annotated[str | None, typer.Option(help="Only this kind.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="JSON lines instead of a table.")] = (
        False
    ),
    artifacts: ArtifactsOpt = None,
    no_shipped: NoShippedOpt = False,
) -> None:
    """The artifacts: full id, kind, created, where (yours or shipped), inputs, size."""
    import json

    from rich.console import Console
    from rich.table import Table

    from perp_cli.store import KINDS

    with _user_errors():
        if kind is not None:
            kind = _one_of(kind, "--kind", KINDS)
        store = _open_store(ctx, artifacts, no_shipped)
        rows = []
        for manifest in store.manifests(kind):
            path = store._dir(manifest.kind, manifest.id)
            rows.append(
                {
                    "id": manifest.id,
                    "kind": manifest.kind,
                    "created_utc": manifest.created_utc,
                    "store": "shipped" if store.layer_of(path) else "yours",
                    "inputs": [i.id for i in manifest.inputs],
                    "bytes": store.size_bytes(manifest),
                }
            )
        if as_json:
            for row in rows:
                typer.echo(json.dumps(row))
            return
        table = Table(title=f"artifacts in {store.root}")
        for column in ("id", "kind", "created (UTC)", "store", "inputs", "size"):
            table.add_column(column, no_wrap=column == "id", overflow="fold")
        for row in rows:
            table.add_row(
                row["id"],
                row["kind"],
                row["created_utc"].replace("+00:00", ""),
                row["store"],
                ", ".join(row["inputs"]) or "—",
                _human_bytes(row["bytes"]),
            )
        # Ids are never cut, whatever the terminal's width or a pipe.
        Console(width=max(200, Console().width)).print(table)


@artifacts_app.command("show")
def artifacts_show(
    ctx: typer.Context,
    artifact_id: Annotated[str, typer.Argument(help="Artifact id (or a unique prefix).")],
    as_json: Annotated[bool, typer.Option("--json", help="Plain JSON.")] = False,
    artifacts: ArtifactsOpt = None,
    no_shipped: NoShippedOpt = False,
) -> None:
    """The manifest of one artifact, pretty-printed."""
    from rich.console import Console
    from rich.json import JSON

    with _user_errors():
        artifact = _open_store(ctx, artifacts, no_shipped).get(artifact_id, verify=False)
        text = artifact.manifest.model_dump_json(indent=2)
        if as_json:
            typer.echo(text)
        else:
            Console().print(JSON(text))


@artifacts_app.command("verify")
def artifacts_verify(
    ctx: typer.Context,
    artifact_id: Annotated[str | None, typer.Argument(help="One artifact [all].")] = None,
    artifacts: ArtifactsOpt = None,
    no_shipped: NoShippedOpt = False,
) -> None:
    """Check every file against its manifest's sha256; exit 1 naming each failure. Stale
    artifacts (an input rebuilt since) are listed too: intact, but never served."""
    with _user_errors():
        store = _open_store(ctx, artifacts, no_shipped)
        checked, problems = store.verify(artifact_id)
        stale = store.stale() if artifact_id is None else []
    for problem in problems:
        typer.secho(f"FAIL {problem}", err=True, fg="red")
    for line in stale:
        typer.secho(f"STALE {line}", err=True, fg="yellow")
    if problems:
        typer.echo(f"{len(problems)} problem(s) in {checked} artifact(s).")
        raise typer.Exit(1)
    note = (
        f"; {len(stale)} stale (never served; rebuilt when a command next asks for them)"
        if stale
        else ""
    )
    typer.echo(f"ok: {checked} artifact(s) verified{note}.")


def _human_bytes(size: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size} B"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
