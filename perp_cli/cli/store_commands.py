"""``perp artifacts`` (list, show, verify) and ``perp config show``: they read, never build.

The artifact commands open an existing store (``_open_store`` refuses a missing one rather
than create it); ``config show`` resolves the config as a stage command would. No science here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from perp_cli.cli.common import (
    ArtifactsOpt,
    ConfigOpt,
    NoShippedOpt,
    SetOpt,
    _one_of,
    _parent,
    _store_root,
    _user_errors,
    app,
    artifacts_app,
    config_app,
)
from perp_cli.errors import UserError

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
    env: Annotated[
        bool,
        typer.Option("--env", help="The arguments of gymnasium.make('perp/Ring-v0') instead."),
    ] = False,
) -> None:
    """Every config key with its value and what it means (the keys `--set` takes)."""
    from perp_cli.config import resolve_config
    from perp_cli.config.text import describe
    from perp_cli.pipeline.runtime import QUICK_CONFIG

    if env:
        _env_arguments()
        return
    with _user_errors():
        parent = _parent(ctx)
        files = (
            []
            if defaults
            else [
                *([QUICK_CONFIG] if quick else []),
                *parent["config"],
                *(config or []),
            ]
        )
        sets = [] if defaults else [*parent["set"], *(set_ or [])]
        for key, value, description in describe(resolve_config(files, sets)):
            typer.echo(f"{key} = {value}" + (f"    # {description}" if description else ""))


def _env_arguments() -> None:
    """``RingEnv``'s keyword arguments with their defaults and meanings, read from its options
    model (``sim.options.EnvOptions``), so the list never drifts from the env."""
    from pydantic import BaseModel

    from perp_cli.sim.options import EnvOptions

    for name, info in EnvOptions.model_fields.items():
        default = info.get_default(call_default_factory=True)
        shown = f"{type(default).__name__}()" if isinstance(default, BaseModel) else repr(default)
        typer.echo(f"{name}={shown}" + (f"    # {info.description}" if info.description else ""))
    typer.echo(
        "render_mode=None    # 'rgb_array': render() draws the ring headless; 'human': "
        "sumo-gui, which needs a display"
    )


# ------------------------------------------------------------------ artifacts


def _open_store(ctx: typer.Context, artifacts: Path | None, no_shipped: bool):
    from perp_cli.pipeline.runtime import open_store
    from perp_cli.store.reader import missing_store

    root = _store_root(ctx, artifacts)
    if root.exists() and not root.is_dir():
        raise UserError(f"artifact store {root} is a file, not a directory.")
    if not root.exists():
        raise UserError(f"{missing_store(root)}.")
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
            path = store.path_of(manifest.kind, manifest.id)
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
    """The manifest of one artifact, pretty-printed, then which mode built it (native, at
    which SIMD level, or portable) and where it rebuilds bit for bit."""
    from rich.console import Console
    from rich.json import JSON

    from perp_cli.runs.reproduce import why

    with _user_errors():
        artifact = _open_store(ctx, artifacts, no_shipped).get(artifact_id, verify=False)
        text = artifact.manifest.model_dump_json(indent=2)
        if as_json:
            typer.echo(text)
        else:
            Console().print(JSON(text))
            if artifact.kind != "report":  # a rendering: `reproduce` does not rebuild it
                typer.echo(f"built: {why.mode(artifact.manifest)}")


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


@artifacts_app.command("reproduce")
def artifacts_reproduce(
    ctx: typer.Context,
    artifact_id: Annotated[str, typer.Argument(help="The artifact to rebuild (or a prefix).")],
    inputs_too: Annotated[
        bool,
        typer.Option(
            "--inputs-too", help="Rebuild its inputs too, none from the store, and compare each."
        ),
    ] = False,
    keep: Annotated[
        Path | None, typer.Option("--keep", metavar="DIR", help="Keep the rebuilt store here.")
    ] = None,
    behaviour: Annotated[
        bool,
        typer.Option(
            "--behaviour",
            help="Also judge whether the rebuild behaves as the stored artifact: a policy on "
            "the same SUMO episodes, an eval per policy, a DTI by its k-NN trait accuracy.",
        ),
    ] = False,
    rollouts: Annotated[
        int | None,
        typer.Option(
            "--rollouts",
            min=2,
            help="Episodes a policy is judged on (default: the protocol's eval.rollouts).",
        ),
    ] = None,
    quick: Annotated[
        bool,
        typer.Option("--quick", help="Judge a policy on experiments/quick.toml's episodes."),
    ] = False,
    set_: SetOpt = None,
    artifacts: ArtifactsOpt = None,
    no_shipped: NoShippedOpt = False,
) -> None:
    """Rebuild an artifact from its manifest in a scratch store and compare every data file:
    identical (exit 0), within float tolerance (exit 3) or diverged (exit 4), and why it
    differs. With --behaviour, "behaves differently" exits 5. The episodes of a policy are
    an eval's protocol: --quick and --set eval.KEY=VALUE choose it."""
    from perp_cli.runs import reproduce

    with _user_errors():
        episodes = _episodes(quick, set_ or [], rollouts) if behaviour else None
        store = _open_store(ctx, artifacts, no_shipped)
        outcome = reproduce.reproduce(
            store, artifact_id, inputs_too=inputs_too, keep=keep,
            log=lambda line: typer.echo(line, err=True),
            behaviour=behaviour, episodes=episodes,
        )  # fmt: skip
        typer.echo(outcome.report())
        raise typer.Exit(outcome.exit_code)


def _episodes(quick: bool, sets: list[str], rollouts: int | None):
    """The eval protocol a policy's behaviour is judged on: only its ``eval`` section is read
    (the policy's own scenario and config come from its manifest)."""
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import QUICK_CONFIG

    others = [item for item in sets if not item.startswith("eval.")]
    if others:
        raise UserError(
            f"--set {others[0]}: with reproduce, --set chooses the episodes a policy is "
            "judged on (eval.KEY=VALUE); the artifact's own config comes from its manifest."
        )
    files = [QUICK_CONFIG] if quick else []
    protocol = resolve_config(files, sets).eval
    if rollouts is not None:
        protocol = protocol.model_copy(update={"rollouts": rollouts})
    return protocol


@app.command("versions")
def versions(
    action: Annotated[str, typer.Argument(help="check | bump | accept")],
    component: Annotated[
        str | None, typer.Argument(help="the component to bump or accept (env, eval, …)")
    ] = None,
) -> None:
    """The code versions in artifact ids: check that the code matches them, bump a
    component whose change can change results, or accept a change that cannot."""
    from perp_cli.store import versions as code_versions

    raise typer.Exit(code_versions.main([action, *([component] if component else [])]))
