"""An interrupted ``perp train-pcp`` / ``train-perp`` resumes from its last checkpoint and
makes the same artifact as an uninterrupted run (design §8.3): real SUMO, real TRPO, TINY.

The interruption is a KeyboardInterrupt raised from the training's per-iteration callback,
as a Ctrl-C there would: the store discards the staging directory, the checkpoint stays.
The curve is compared less its ``wall_seconds`` (wall-clock time, which differs between any
two runs); the TensorBoard event files (wall-clock times too) are not compared.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from perp_cli import pipeline
from perp_cli.config import resolve_config, stage_config
from perp_cli.policies import trpo
from perp_cli.policies.resume import read as read_checkpoint
from perp_cli.stages import plan, train_pcp, train_perp

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

PCP = ("pcp.iterations=6", "pcp.checkpoint_every=2")
RESIDUAL = ("residual.iterations=6", "residual.checkpoint_every=2")


def _interrupt_in(monkeypatch, iteration: int) -> None:
    """Ctrl-C during ``iteration``: its rollout is done and recorded, its update is not."""
    train = trpo.train_trpo

    def interrupted(*args, on_iteration=None, **kwargs):
        def hook(row):
            if on_iteration is not None:
                on_iteration(row)
            if row["iteration"] == iteration:
                raise KeyboardInterrupt

        return train(*args, on_iteration=hook, **kwargs)

    monkeypatch.setattr(trpo, "train_trpo", interrupted)


def _curve(artifact) -> list[dict]:
    table = pq.read_table(artifact.file(train_pcp.CURVE_FILE))
    return table.drop(["wall_seconds"]).to_pylist()


def _assert_same(resumed, reference) -> None:
    assert resumed.id == reference.id
    assert resumed.file("model.zip").read_bytes() == reference.file("model.zip").read_bytes()
    assert _curve(resumed) == _curve(reference)
    rows = pq.read_table(resumed.file(train_pcp.CURVE_FILE)).to_pylist()
    for trial in {row.get("trial") for row in rows}:
        walls = [row["wall_seconds"] for row in rows if row.get("trial") == trial]
        assert walls == sorted(walls), "a resumed curve's wall_seconds go on from the checkpoint's"


def _interrupted_then_resumed(monkeypatch, capsys, make, iteration: int):
    """Train with ``make`` interrupted during ``iteration``, then rerun it; the artifact and
    what the rerun said."""
    with monkeypatch.context() as patch:
        _interrupt_in(patch, iteration)
        with pytest.raises(KeyboardInterrupt):
            make()
    capsys.readouterr()
    artifact = make()
    return artifact, capsys.readouterr().err


def test_interrupted_pcp_resumes_to_the_same_bytes(make_run, tmp_path, monkeypatch, capsys):
    reference = train_pcp.train_pcp(make_run(*PCP, root=tmp_path / "a"), 20)
    run = make_run(*PCP, root=tmp_path / "b")
    aid = train_pcp.pcp_id(run, 20)
    resume = run.store.resume_dir(aid)

    with monkeypatch.context() as patch:
        _interrupt_in(patch, 5)
        with pytest.raises(KeyboardInterrupt):
            train_pcp.train_pcp(run, 20)
    # Ctrl-C left no artifact and no staging directory, but the checkpoint of iteration 4.
    assert not run.store.exists("pcp", aid)
    assert list((run.store.root / ".tmp").iterdir()) == []
    assert [p.name for p in resume.iterdir()] == ["trial-0.ckpt"]
    payload, _ = read_checkpoint(resume / "trial-0.ckpt")
    assert payload["iteration"] == 4
    capsys.readouterr()

    resumed = train_pcp.train_pcp(run, 20)
    err = capsys.readouterr().err
    assert f"resuming pcp {aid} from iteration 4 of 6 (checkpoint in {resume})" in err
    _assert_same(resumed, reference)
    assert not resume.exists(), "publishing removes the resume directory"


#: `perp` in a child process, killed (SIGKILL: no cleanup at all) during iteration 5.
_KILLED_IN_5 = """
import os, signal, sys
from perp_cli.cli import app
from perp_cli.policies import trpo
train = trpo.train_trpo
def killed(*args, on_iteration=None, **kwargs):
    def hook(row):
        if row["iteration"] == 5:
            os.kill(os.getpid(), signal.SIGKILL)
    return train(*args, on_iteration=hook, **kwargs)
trpo.train_trpo = killed
app(sys.argv[1:])
"""


def test_a_killed_cli_resumes_in_a_new_process_to_the_same_bytes(tmp_path):
    """The real case: the run that trains, the one killed and the one that resumes are three
    processes (a model.zip written by another process must still be the same bytes)."""
    from conftest import TINY

    argv = ["train-pcp", "--delta", "20", "--no-progress"]
    argv += [arg for item in (*TINY, *PCP) for arg in ("--set", item)]

    def perp(store, *prefix):
        env = {**os.environ, "PERP_ARTIFACTS": str(tmp_path / store)}
        command = [sys.executable, *prefix, *argv]
        return subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)

    reference = perp("a", "-m", "perp_cli")
    assert reference.returncode == 0, reference.stderr
    killed = perp("b", "-c", _KILLED_IN_5)
    assert killed.returncode == -9, killed.stderr
    resumed = perp("b", "-m", "perp_cli")
    assert resumed.returncode == 0, resumed.stderr
    assert "from iteration 4 of 6" in resumed.stderr
    (a,) = (tmp_path / "a" / "pcp").iterdir()
    (b,) = (tmp_path / "b" / "pcp").iterdir()
    assert (a / "model.zip").read_bytes() == (b / "model.zip").read_bytes()
    curve = [pq.read_table(d / train_pcp.CURVE_FILE).drop(["wall_seconds"]) for d in (a, b)]
    assert curve[0].equals(curve[1])
    assert not (tmp_path / "b" / ".resume" / b.name).exists()
    assert list((tmp_path / "b" / ".tmp").iterdir()) == [], "the killed run's staging is gone"


def test_interrupted_residual_resumes_to_the_same_bytes(make_run, tmp_path, monkeypatch, capsys):
    reference = plan.build(
        make_run(*RESIDUAL, root=tmp_path / "a", build_missing=True), pipeline.residual(20, "vrp")
    )
    run = make_run(*RESIDUAL, root=tmp_path / "b", build_missing=True)
    train_pcp.train_pcp(run, 20)  # the PCP first: the interruption is the residual's
    aid = train_perp.residual_id(run, 20, "vrp")
    # Interrupted in iteration 4: the rerun goes on from the checkpoint of iteration 2.
    resumed, err = _interrupted_then_resumed(
        monkeypatch, capsys, lambda: plan.build(run, pipeline.residual(20, "vrp")), 4
    )
    assert f"resuming residual {aid} from iteration 2 of 6" in err
    _assert_same(resumed, reference)
    assert not run.store.resume_dir(aid).exists()


def test_a_checkpoint_mid_episode_is_resumed_by_replaying_it(
    make_run, tmp_path, monkeypatch, capsys
):
    """With the ego's exact speed (mode 32) and random gaps the ego collides in most episodes,
    so the boundary after iteration 5 falls mid-episode: the rerun replays its actions."""
    overrides = ("pcp.iterations=6", "pcp.checkpoint_every=5", "scenario.ego_safety=off")
    overrides = (*overrides, "scenario.initial_state=random")
    reference = train_pcp.train_pcp(make_run(*overrides, root=tmp_path / "a"), 20)
    run = make_run(*overrides, root=tmp_path / "b")
    checkpoint = run.store.resume_dir(train_pcp.pcp_id(run, 20)) / "trial-0.ckpt"
    with monkeypatch.context() as patch:
        _interrupt_in(patch, 6)
        with pytest.raises(KeyboardInterrupt):
            train_pcp.train_pcp(run, 20)
    payload, _ = read_checkpoint(checkpoint)
    assert payload["iteration"] == 5 and len(payload["env"]["actions"]) > 0
    capsys.readouterr()
    resumed = train_pcp.train_pcp(run, 20)
    assert "from iteration 5 of 6" in capsys.readouterr().err
    _assert_same(resumed, reference)


def test_trials_resume_the_interrupted_one_and_reload_the_finished(
    make_run, tmp_path, monkeypatch, capsys
):
    overrides = ("pcp.iterations=3", "pcp.checkpoint_every=2", "pcp.trials=2")
    overrides = (*overrides, "pcp.trial_rollouts=1")
    reference = train_pcp.train_pcp(make_run(*overrides, root=tmp_path / "a"), 20)
    run = make_run(*overrides, root=tmp_path / "b")
    aid = train_pcp.pcp_id(run, 20)
    calls = []
    train = trpo.train_trpo

    def second_interrupted(*args, on_iteration=None, **kwargs):
        calls.append(1)

        def hook(row):
            if len(calls) == 2 and row["iteration"] == 3:
                raise KeyboardInterrupt

        return train(*args, on_iteration=hook, **kwargs)

    with monkeypatch.context() as patch:
        patch.setattr(trpo, "train_trpo", second_interrupted)
        with pytest.raises(KeyboardInterrupt):
            train_pcp.train_pcp(run, 20)
    capsys.readouterr()
    resumed = train_pcp.train_pcp(run, 20)
    err = capsys.readouterr().err
    assert f"resuming pcp {aid} trial 1/2 from iteration 3 of 3" in err
    assert f"resuming pcp {aid} trial 2/2 from iteration 2 of 3" in err
    _assert_same(resumed, reference)
    assert resumed.manifest.metrics["best_trial"] == reference.manifest.metrics["best_trial"]


def test_a_corrupted_checkpoint_is_one_line_and_a_fresh_start(
    make_run, tmp_path, monkeypatch, capsys
):
    reference = train_pcp.train_pcp(make_run(*PCP, root=tmp_path / "a"), 20)
    run = make_run(*PCP, root=tmp_path / "b")
    checkpoint = run.store.resume_dir(train_pcp.pcp_id(run, 20)) / "trial-0.ckpt"
    with monkeypatch.context() as patch:
        _interrupt_in(patch, 5)
        with pytest.raises(KeyboardInterrupt):
            train_pcp.train_pcp(run, 20)
    data = bytearray(checkpoint.read_bytes())
    data[len(data) // 2] ^= 0xFF
    checkpoint.write_bytes(bytes(data))
    capsys.readouterr()
    resumed = train_pcp.train_pcp(run, 20)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if str(checkpoint) in line]
    assert len(lines) == 1 and "corrupted" in lines[0] and "training from scratch" in lines[0]
    assert "resuming" not in err
    _assert_same(resumed, reference)


def test_more_than_one_env_trains_from_scratch_and_says_so(make_run, capsys):
    run = make_run("pcp.iterations=2", "pcp.n_envs=2", "pcp.checkpoint_every=1")
    artifact = train_pcp.train_pcp(run, 20)
    assert "no resume checkpoints with n_envs = 2" in capsys.readouterr().err
    assert not run.store.resume_dir(artifact.id).exists()


def test_a_residual_on_a_sampling_pcp_trains_from_scratch_and_says_so(make_run, capsys):
    run = make_run("residual.pcp_action=sample", "residual.checkpoint_every=1", build_missing=True)
    artifact = plan.build(run, pipeline.residual(20, "vrp"))
    assert "no resume checkpoints while the frozen PCP samples" in capsys.readouterr().err
    assert not run.store.resume_dir(artifact.id).exists()


def test_checkpoint_every_is_not_part_of_the_ids():
    default, other = resolve_config(), resolve_config([], ["pcp.checkpoint_every=7"])
    assert other.pcp.checkpoint_every == 7
    for section in ("pcp", "residual"):
        assert stage_config(default, section) == stage_config(other, section)
        assert "checkpoint_every" not in stage_config(other, section)[section]
