"""``perp drive``: a person drives the advised car in the browser (design §12).

Typer only: the checks, the server and the recording are ``perp_cli.stages.drive``'s.
"""

from __future__ import annotations

from typing import Annotated

import typer

from perp_cli.cli.common import (
    BuildMissingOpt,
    Common,
    DeltaOpt,
    _make_run,
    _one_of,
    _user_errors,
    stage_command,
)
from perp_cli.errors import UserError

#: ``--policy`` choices (``perp_cli.drive.advice.DRIVE_POLICIES``, not imported at start-up).
_POLICIES = ("pcp", "perp", "osl", "none")


@stage_command("drive")
def drive(
    ctx: typer.Context,
    common: Common,
    policy: Annotated[
        str, typer.Option(help="Whose advice the page shows: " + " | ".join(_POLICIES) + ".")
    ] = "osl",
    delta: DeltaOpt = 20,
    port: Annotated[int, typer.Option(min=1, max=65535, help="The page's port.")] = 8765,
    host: Annotated[
        str, typer.Option(help="Where to listen; other than loopback needs --allow-remote.")
    ] = "127.0.0.1",
    allow_remote: Annotated[
        bool,
        typer.Option("--allow-remote", help="Let --host be other than this machine's loopback."),
    ] = False,
    speed: Annotated[
        float, typer.Option(min=0.05, max=100.0, help="Sim time per wall time (1: real time).")
    ] = 1.0,
    duration: Annotated[
        float, typer.Option(min=0.1, help="The longest drive, in seconds of sim time.")
    ] = 300.0,
    no_browser: Annotated[
        bool, typer.Option("--no-browser", help="Print the page's address; open no browser.")
    ] = False,
    recover: Annotated[
        bool,
        typer.Option(
            "--recover", help="Only publish, unfinished, the drives a killed server left."
        ),
    ] = False,
    build_missing: BuildMissingOpt = False,
) -> None:
    """Drive the advised car yourself in the browser, with a policy's advice; the drive is
    stored as a `drive` artifact (finished, or unfinished with what was driven)."""
    from perp_cli.stages import drive as stage
    from perp_cli.stages import plan

    with _user_errors():
        policy = _one_of(policy, "--policy", _POLICIES)
        run = _make_run(ctx, common, build_missing=build_missing)
        if recover:
            for artifact in stage.recover(run):
                typer.echo(artifact.id)
            return
        _needs_server()
        options = stage.DriveOptions(
            policy=policy, delta=delta, host=host, port=port, speed=speed,
            duration_s=duration, open_browser=not no_browser, allow_remote=allow_remote,
        )  # fmt: skip
        outcome = stage.drive(run, options, plan.need(run))
    if outcome.artifact is not None:
        metrics = outcome.artifact.manifest.metrics
        state = "finished" if metrics["finished"] else "unfinished"
        typer.echo(outcome.artifact.id)
        typer.secho(
            f"saved {outcome.artifact.id}: {state} ({metrics['end']}), "
            f"{metrics['duration_s']:.1f} s of sim time in {metrics['steps']} steps",
            err=True,
        )
    else:
        typer.secho("no drive was saved: nobody drove a step.", err=True)
    if outcome.error is not None:
        typer.secho(f"error: the drive stopped early: {outcome.error}", err=True, fg="red")
        raise typer.Exit(getattr(outcome.error, "exit_code", 1))
    if outcome.interrupted:
        raise typer.Exit(130)


def _needs_server() -> None:
    import importlib.util

    missing = [m for m in ("starlette", "uvicorn") if importlib.util.find_spec(m) is None]
    if missing:
        raise UserError(
            f"perp drive serves its page with {' and '.join(missing)}, which are not "
            "installed: pip install 'perp[drive]'."
        )
