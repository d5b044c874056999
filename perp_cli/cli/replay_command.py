"""``perp replay``: an eval's stored trajectories as a GIF or an MP4 (reads, never simulates).

Typer only: the frames and the files are ``perp_cli.viz.replay``'s. No science here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from perp_cli.cli.common import ArtifactsOpt, NoShippedOpt, _store_root, _user_errors, app
from perp_cli.names import POLICIES


@app.command("replay")
def replay(
    ctx: typer.Context,
    eval_id: Annotated[str, typer.Argument(help="Eval artifact id (or a unique prefix).")],
    policy: Annotated[
        str, typer.Option(help=f"Whose rollout to draw: {' | '.join(POLICIES)}.")
    ] = "perp",
    rollout: Annotated[
        int | None,
        typer.Option(min=0, help="The rollout (an eval keeps one: eval.trajectory_rollout)."),
    ] = None,
    out: Annotated[
        Path, typer.Option(help="The file to write: .gif, or .mp4 where ffmpeg is installed.")
    ] = Path("ring.gif"),
    fps: Annotated[
        float, typer.Option(min=0.1, help="Frames per second (a frame is one stored sample).")
    ] = 10.0,
    artifacts: ArtifactsOpt = None,
    no_shipped: NoShippedOpt = False,
    no_progress: Annotated[
        bool, typer.Option("--no-progress", help="No progress bar or lines.")
    ] = False,
) -> None:
    """Draw a stored eval rollout on the ring, frame by frame, as a GIF or an MP4."""
    from perp_cli.pipeline.runtime import open_store
    from perp_cli.viz.replay import replay as write_replay

    with _user_errors():
        store = open_store(_store_root(ctx, artifacts), shipped=not no_shipped)
        path, count = write_replay(
            store, eval_id, policy.strip().lower(), out, rollout, fps, progress=not no_progress
        )
        typer.echo(f"wrote {path}: {count} frames")
