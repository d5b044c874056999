"""``perp replay``: the quick eval's stored trajectories drawn as a GIF (and an MP4 where ffmpeg
is installed), one frame per stored sample, never re-simulated; and its one-sentence refusals."""

from __future__ import annotations

import shutil
import subprocess

import pyarrow.parquet as pq
import pytest
from PIL import Image
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.viz import replay as replay_module
from perp_cli.viz.ring import FRAME_SHAPE

runner = CliRunner()


def _eval_dir(root):
    (directory,) = (root / "eval").iterdir()
    return directory


def _samples(directory, policy: str) -> int:
    frame = pq.read_table(directory / "trajectories.parquet").to_pandas()
    return frame.loc[frame["policy"] == policy, "step"].nunique()


def _replay(root, *args: str):
    argv = ["replay", *args, "--artifacts", str(root), "--no-shipped"]
    return runner.invoke(app, argv)


@pytest.mark.sumo
def test_replay_writes_a_gif_of_one_frame_per_stored_sample(quick_eval, tmp_path, monkeypatch):
    root, _ = quick_eval
    directory = _eval_dir(root)
    # Drawn from the store: a replay that started SUMO would fail here.
    monkeypatch.setattr("perp_cli.sim.sumo.Simulation.start", lambda *a: pytest.fail("SUMO"))
    out = tmp_path / "ring.gif"
    result = _replay(root, directory.name, "--policy", "perp", "--rollout", "0", "--out", str(out))
    assert result.exit_code == 0, result.output
    samples = _samples(directory, "perp")
    assert samples > 10
    assert f"wrote {out}: {samples} frames" in result.stdout
    # The progress bar, as plain lines where stderr is not a terminal.
    assert f"replay perp δ=20: {samples}/{samples} (100%)" in result.stderr
    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.n_frames == samples
        assert gif.size == (FRAME_SHAPE[1], FRAME_SHAPE[0])
        gif.seek(samples // 2)
        middle = gif.convert("RGB")
        gif.seek(samples - 1)
        assert middle.tobytes() != gif.convert("RGB").tobytes()  # the cars moved


@pytest.mark.sumo
@pytest.mark.skipif(
    shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None,
    reason="no ffmpeg here: an MP4 replay is refused in one sentence (tested below)",
)
def test_replay_writes_an_mp4_with_ffmpeg(quick_eval, tmp_path):
    root, _ = quick_eval
    directory = _eval_dir(root)
    out = tmp_path / "ring.mp4"
    prefix = directory.name[:12]  # a unique prefix of the id works too
    result = _replay(root, prefix, "--policy", "osl", "--out", str(out), "--no-progress")
    assert result.exit_code == 0, result.output
    frames = subprocess.run(
        ["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0",
         "-show_entries", "stream=nb_read_frames", "-of", "csv=p=0", str(out)],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    assert int(frames) == _samples(directory, "osl")


@pytest.mark.sumo
def test_replay_refusals_are_one_sentence(quick_eval, tmp_path, monkeypatch):
    root, _ = quick_eval
    eval_id = _eval_dir(root).name
    gif = str(tmp_path / "ring.gif")
    said = _replay(root, eval_id, "--rollout", "3", "--out", gif)
    assert said.exit_code != 0 and "kept the trajectories of rollout 0 only" in said.output
    said = _replay(root, eval_id, "--policy", "pcp", "--out", gif)
    assert "has no trajectory of policy 'pcp': it has human, osl, fs, pi, perp" in said.output
    said = _replay(root, eval_id, "--out", str(tmp_path / "ring.avi"))
    assert "a .gif or an .mp4" in said.output
    monkeypatch.setattr(replay_module, "ffmpeg_binary", lambda: None)
    said = _replay(root, eval_id, "--out", str(tmp_path / "ring.mp4"))
    assert said.exit_code != 0 and "needs ffmpeg" in said.output and "--out ring.gif" in said.output
    assert not (tmp_path / "ring.mp4").exists()
    said = _replay(root, "pcp-d20", "--out", gif)
    assert "is a pcp artifact: pass an eval id" in said.output
