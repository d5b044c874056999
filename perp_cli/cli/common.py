"""What every ``perp`` command shares: the Typer app and its sub-apps, the app's callback,
the options (``Common``, ``stage_command``), the run a command resolves (``_make_run``), the
parsers of list options and the error handling (``_user_errors``).

Its own module, below the command modules that import it and the package that gathers
them (``perp_cli.cli``), so that no two modules import each other. The names with a leading
underscore are the CLI's own, not the package's API.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import re
import signal
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperCommand

from perp_cli import __version__
from perp_cli.errors import UserError

app = typer.Typer(
    name="perp",
    help="Reproduce and extend PeRP (personalized residual policies for traffic advisory) on SUMO.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
    # Plain help: rich markup would eat the "[default: ...]" brackets of the help texts and
    # print a "<bool>" placeholder after every flag.
    rich_markup_mode=None,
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


#: ``[pcp.iterations]`` in an option's help: that config key, its default filled in.
_CONFIG_KEY = re.compile(r"\[([a-z]+\.[a-z_]+)\]")


def config_default(dotted: str) -> str:
    """The default of a config key as a help text shows it (``dti.deltas``: 1,10,20,50,100)."""
    from perp_cli.config import PerpConfig

    value: object = PerpConfig()
    for part in dotted.split("."):
        value = getattr(value, part)
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


class _StageCommand(TyperCommand):
    """A stage command whose options' help names config keys as ``[pcp.iterations]``: their
    defaults are read from the config when the help is shown, never typed twice, and a
    command that runs without ``--help`` does not import the config for them."""

    def format_help(self, ctx, formatter) -> None:
        for param in self.params:
            help_text = getattr(param, "help", None)
            if help_text:
                param.help = _CONFIG_KEY.sub(
                    lambda m: f"[{m[1]}: {config_default(m[1])}]", help_text
                )
        super().format_help(ctx, formatter)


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
        return app.command(name, cls=_StageCommand)(wrapper)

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
    from perp_cli.pipeline.runtime import QUICK_CONFIG, Run, open_store

    parent = _parent(ctx)
    files: list[Path] = []
    if common.quick:
        files.append(QUICK_CONFIG)
    files += [*parent["config"], *(common.config or [])]
    cfg = resolve_config(files, [*parent["set"], *(common.set_ or []), *extra_sets], common.seed)
    if cfg.runtime.portable:
        _run_portable()
    store = open_store(_store_root(ctx, common.artifacts), shipped=not common.no_shipped)
    return Run(
        cfg=cfg,
        store=store,
        progress=not common.no_progress,
        verbose=common.verbose,
        force=force,
        build_missing=build_missing,
        flags=_given_flags(parent, common),
    )


def _given_flags(parent: dict, common: Common) -> tuple[str, ...]:
    """The shared options this command was given (those before its name too), shell-quoted
    in the order that resolves to the same config: what a hint adds to the command it names."""
    import shlex

    flags: list[str] = []
    for path in [*parent["config"], *(common.config or [])]:
        flags += ["--config", str(path)]
    for item in [*parent["set"], *(common.set_ or [])]:
        flags += ["--set", item]
    if common.seed is not None:
        flags += ["--seed", str(common.seed)]
    flags += ["--quick"] * common.quick
    artifacts = common.artifacts or parent["artifacts"]
    if artifacts is not None:
        flags += ["--artifacts", str(artifacts)]
    flags += ["--no-shipped"] * common.no_shipped
    return tuple(shlex.quote(flag) for flag in flags)


def _run_portable() -> None:
    """In portable mode, run this very command again in a child process whose environment
    pins every float kernel (``perp_cli.config.portable``), and exit with its code; in the child
    itself, carry on."""
    import sys

    from perp_cli.config import portable

    if portable.active():
        return
    program = Path(sys.argv[0])
    if not (program.name == "perp" or program.parent.name == "perp_cli"):
        raise UserError(
            "runtime.portable runs a stage in a fresh process whose libraries load pinned: "
            "run it from the perp command line, not from inside another Python program."
        )
    raise typer.Exit(portable.relaunch(sys.argv[1:]))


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


def _study_plan(run, spec):
    """The jobs of a study: a headroom study's (driver cells), a robustness study's
    (scenario cells) or any other's."""
    from perp_cli.runs import headroom, robustness, study

    if spec.scenarios:
        return robustness.plan(run, spec)
    return headroom.plan(run, spec) if spec.drivers else study.plan(run, spec)


def _study_report(run, spec, jobs, fmt: str) -> str:
    """What a built study prints: its headroom, robustness, penetration or claims tables."""
    from perp_cli.runs import headroom, robustness, study

    if spec.scenarios:
        return robustness.report(run, spec, jobs, fmt)
    if spec.drivers:
        return headroom.report(run, spec, jobs, fmt)
    return study.claims_report(run, spec, jobs, fmt)


def _flag_sets(*pairs: tuple[str, object]) -> list[str]:
    """Dedicated flags are shorthands for ``--set``; they win over files and earlier --set."""
    return [f"{key}={value}" for key, value in pairs if value is not None]
