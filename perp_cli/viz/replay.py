"""``perp replay``: a stored eval's trajectories drawn as a GIF or an MP4, never re-simulated.

An eval keeps, for one rollout per policy (``eval.trajectory_rollout``), every car's position
and speed every ``eval.trajectory_stride`` sim steps (``trajectories.parquet``). A replay is one
``viz.ring`` frame per sample of one policy's trajectory, so the frame count is the sample
count. The trajectories hold no advice (an eval keeps positions and speeds only), so the
advised car is ringed with its speed, and the frame says that the advice was not stored.

GIFs are written with Pillow, one frame at a time; MP4s through an ``ffmpeg`` on the PATH (or
matplotlib's ``animation.ffmpeg_path``), a sentence where there is none. Reads the store, never
writes it.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perp_cli.errors import UserError
from perp_cli.names import DISPLAY_NAMES
from perp_cli.progress import progress_bar
from perp_cli.store import Artifact, ArtifactStore

#: What ``--out`` may end in.
REPLAY_SUFFIXES: tuple[str, ...] = (".gif", ".mp4")
NO_ADVICE_NOTE = "An eval stores positions and speeds only: no advice."


@dataclass(frozen=True)
class Trajectory:
    """One policy's stored rollout: ``positions`` and ``speeds`` are (samples, cars), the
    advised car at ``ego_index``; ``steps`` the sim step after warm-up of each sample."""

    eval_id: str
    policy: str
    delta: int
    rollout: int
    steps: np.ndarray
    positions: np.ndarray
    speeds: np.ndarray
    ego_index: int
    circumference: float
    step_length: float
    #: Each sample's lane per car (steps, cars) on a ring of several lanes, else None.
    lanes: np.ndarray | None = None


def load_trajectory(artifact: Artifact, policy: str, rollout: int | None = None) -> Trajectory:
    """``policy``'s stored trajectory in the eval ``artifact``; a ``UserError`` naming what is
    there when it holds none for that policy or rollout."""
    import pyarrow.parquet as pq

    from perp_cli.stages.evaluate import TRAJECTORIES_FILE

    if artifact.kind != "eval":
        raise UserError(f"{artifact.id} is a {artifact.kind} artifact: pass an eval id.")
    config = artifact.config
    kept = int((config.get("eval") or {}).get("trajectory_rollout", 0))
    if rollout is not None and rollout != kept:
        raise UserError(
            f"eval {artifact.id} kept the trajectories of rollout {kept} only "
            f"(eval.trajectory_rollout): pass --rollout {kept}, or evaluate again with "
            f"--set eval.trajectory_rollout={rollout}."
        )
    if not any(record.path == TRAJECTORIES_FILE for record in artifact.manifest.files):
        raise UserError(f"eval {artifact.id} kept no trajectories: there is nothing to replay.")
    frame = pq.read_table(artifact.file(TRAJECTORIES_FILE)).to_pandas()
    stored = [p for p in DISPLAY_NAMES if p in set(frame["policy"])]
    part = frame.loc[frame["policy"] == policy]
    if part.empty:
        raise UserError(
            f"eval {artifact.id} has no trajectory of policy {policy!r}: it has "
            f"{', '.join(stored)} (pass one with --policy)."
        )
    part = part.sort_values(["step", "vehicle"])
    steps = np.unique(part["step"].to_numpy())
    cars = int(part["vehicle"].nunique())
    if len(part) != len(steps) * cars:
        raise UserError(f"eval {artifact.id}: the trajectory of {policy} has missing samples.")
    shape = (len(steps), cars)
    ego = part.loc[part["is_ego"].astype(bool), "vehicle"].unique()
    scenario = config.get("scenario") or {}
    return Trajectory(
        eval_id=artifact.id,
        policy=policy,
        delta=int(config["delta"]),
        rollout=kept,
        steps=steps,
        positions=part["position"].to_numpy(dtype=float).reshape(shape),
        speeds=part["speed"].to_numpy(dtype=float).reshape(shape),
        ego_index=int(ego[0]) if len(ego) else 0,
        circumference=float(scenario.get("circumference", 640.0)),
        step_length=float(scenario.get("step_length", 0.1)),
        lanes=part["lane"].to_numpy().reshape(shape) if "lane" in part.columns else None,
    )


def frames(trajectory: Trajectory) -> Iterator:
    """One ``viz.ring`` frame (an RGB ``PIL.Image``) per stored sample, in time order."""
    from perp_cli.viz.ring import RingFrame, draw_ring_image

    name = DISPLAY_NAMES.get(trajectory.policy, trajectory.policy)
    title = f"{name}, δ = {trajectory.delta}, rollout {trajectory.rollout} of {trajectory.eval_id}"
    # The time–space diagram's scale: the fastest speed of the rollout is green.
    fastest = float(np.nanmax(trajectory.speeds)) if trajectory.speeds.size else 0.0
    scale = fastest if fastest > 0 else 1.0
    for index, step in enumerate(trajectory.steps):
        yield draw_ring_image(
            RingFrame(
                positions=trajectory.positions[index],
                speeds=trajectory.speeds[index],
                ego_index=trajectory.ego_index,
                circumference=trajectory.circumference,
                speed_scale=scale,
                scale_label="(the rollout's fastest)",
                time_s=float(step) * trajectory.step_length,
                title=title,
                note=NO_ADVICE_NOTE,
                advice_recorded=False,
                lanes=None if trajectory.lanes is None else trajectory.lanes[index],
            )
        )


def ffmpeg_binary() -> str | None:
    """The ffmpeg an MP4 is written with: matplotlib's ``animation.ffmpeg_path`` (``ffmpeg``
    unless configured), found on the PATH; None where there is none."""
    import matplotlib

    return shutil.which(str(matplotlib.rcParams.get("animation.ffmpeg_path", "ffmpeg")))


def replay(
    store: ArtifactStore,
    eval_id: str,
    policy: str,
    out: Path,
    rollout: int | None = None,
    fps: float = 10.0,
    progress: bool = False,
) -> tuple[Path, int]:
    """Write ``policy``'s stored rollout of eval ``eval_id`` to ``out`` (.gif or .mp4), one
    frame per trajectory sample shown ``1/fps`` s each; returns the path and the frame count."""
    suffix = out.suffix.lower()
    if suffix not in REPLAY_SUFFIXES:
        raise UserError(f"--out {out}: a replay is a .gif or an .mp4 file.")
    if not fps > 0:
        raise UserError(f"--fps {fps}: frames per second must be positive.")
    ffmpeg = ffmpeg_binary() if suffix == ".mp4" else None
    if suffix == ".mp4" and ffmpeg is None:
        raise UserError(
            "writing an MP4 needs ffmpeg, and none is on the PATH: install it (e.g. "
            "`apt-get install ffmpeg`), or write a GIF with --out ring.gif."
        )
    if out.is_dir():
        raise UserError(f"--out {out} is a directory: give a file name ending in {suffix}.")
    trajectory = load_trajectory(store.get(eval_id), policy, rollout)
    count = len(trajectory.steps)
    out.parent.mkdir(parents=True, exist_ok=True)
    label = f"replay {trajectory.policy} δ={trajectory.delta}"
    with progress_bar(progress, label, count) as advance:
        shown = _counted(frames(trajectory), advance)
        try:
            if suffix == ".gif":
                _write_gif(shown, out, fps)
            else:
                _write_mp4(shown, out, fps, str(ffmpeg))
        except OSError as exc:
            raise UserError(
                f"cannot write {out} ({exc.strerror or exc}): pass another --out."
            ) from None
    return out, count


def _counted(images: Iterator, advance: Callable[..., None]) -> Iterator:
    for image in images:
        yield image
        advance()


def _gif_palette():
    """One palette for every frame: 32 greys (the text's anti-aliasing) and 224 steps of the
    speed colormap. Mapping onto a fixed palette is a table lookup; an adaptive palette per
    frame cost more than drawing the frame."""
    from PIL import Image

    from perp_cli.viz.ring import _palette

    greys = [(v, v, v) for v in np.linspace(0, 255, 32).round().astype(int)]
    steps = np.linspace(0, 255, 224).round().astype(int)
    colours = [tuple(int(c) for c in rgb) for rgb in _palette()[steps]]
    palette = Image.new("P", (1, 1))
    palette.putpalette([c for rgb in [*greys, *colours] for c in rgb][:768])
    return palette


def _write_gif(images: Iterator, out: Path, fps: float) -> None:
    from PIL import Image

    palette = _gif_palette()
    pictures = (image.quantize(palette=palette, dither=Image.Dither.NONE) for image in images)
    first = next(pictures)
    first.save(
        out, save_all=True, append_images=pictures, duration=round(1000 / fps), loop=0,
        optimize=False,
    )  # fmt: skip


def _write_mp4(images: Iterator[np.ndarray], out: Path, fps: float, ffmpeg: str) -> None:
    from perp_cli.viz.ring import FRAME_SHAPE

    height, width, _ = FRAME_SHAPE
    command = [
        ffmpeg, "-loglevel", "error", "-y",
        "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}", "-r", f"{fps:g}",
        "-i", "-",
        "-pix_fmt", "yuv420p", "-vcodec", "libx264", str(out),
    ]  # fmt: skip
    process = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    assert process.stdin is not None
    try:
        for image in images:
            process.stdin.write(image.tobytes())  # rgb24, row by row
    except BrokenPipeError:
        pass  # ffmpeg stopped early: its own message follows
    finally:
        process.stdin.close()
    error = process.stderr.read().decode(errors="replace") if process.stderr else ""
    if process.wait() != 0:
        detail = error.strip().splitlines()[-1] if error.strip() else f"exit {process.returncode}"
        raise UserError(f"ffmpeg could not write {out} ({detail}): try --out ring.gif.")
