"""What a researcher hits in the first hour, replayed: progress in logs, plan lines, errors
that are one sentence, full ids, optional settings that can be unset (mostly pure CLI logic;
the progress and plan tests run the real pipeline at the quick scale)."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.progress import progress_bar
from perp_cli.store import ArtifactStore

runner = CliRunner()


def _stand_in(store: ArtifactStore, aid: str, kind: str = "pcp") -> None:
    """A stand-in artifact (a placeholder file, no training) for pure store logic."""

    def make(directory):
        (directory / "model.zip").write_text("stand-in")
        return {}

    # The smallest config a pcp manifest holds (an imported PCP's): the store parses it.
    store.build(kind, aid, config={"delta": 20, "source": "authors"}, seed=0, inputs=[], make=make)


def test_progress_prints_plain_lines_when_not_at_a_terminal(capsys, monkeypatch):
    import perp_cli.progress as progress

    monkeypatch.setattr(progress, "LOG_EVERY_S", 0.0)
    with progress_bar(True, "pcp δ=20", 3, fields="ego {v:.1f} m/s") as advance:
        for _ in range(3):
            advance(v=8.0)
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("pcp δ=20: 3/3 (100%)") and "ego 8.0 m/s" in lines[-1]
    assert "elapsed" in lines[0] and "left" in lines[0]


def test_none_unsets_an_optional_setting():
    cfg = resolve_config([], ["scenario.perturbation_step=100"])
    assert cfg.scenario.perturbation_step == 100
    for spelling in ("none", "null", "None"):
        cfg = resolve_config(
            [], ["scenario.perturbation_step=100", f"scenario.perturbation_step={spelling}"]
        )
        assert cfg.scenario.perturbation_step is None


def test_artifacts_list_of_a_mistyped_store_is_an_error(tmp_path):
    result = runner.invoke(app, ["artifacts", "list", "--artifacts", str(tmp_path / "typo")])
    assert result.exit_code == 2 and "does not exist" in result.output


def test_a_store_that_does_not_exist_is_one_sentence_and_exit_2_everywhere(tmp_path):
    """Once: `artifacts list` said so (exit 2), `report --latest` spoke of the shipped
    stores' 61 evals of other configs, and `replay` exited 1."""
    missing = tmp_path / "artefacts"  # a typo
    said = f"artifact store {missing} does not exist: check the path given to --artifacts"
    for argv in (
        ["artifacts", "list"],
        ["report", "--latest"],
        ["replay", "eval-d20-e0f1388d45e6", "--policy", "perp", "--out", str(tmp_path / "r.gif")],
    ):
        result = runner.invoke(app, [*argv, "--artifacts", str(missing)])
        assert result.exit_code == 2, (argv, result.output)
        assert said in result.stderr and "Traceback" not in result.output, argv
    assert not missing.exists()


def test_a_sweep_into_a_new_store_says_so_once(make_run, tmp_path):
    """The sweep's and study's jobs run in their own processes, which find the store made
    (their logs are in it): the grid says "new store at …" itself, once."""
    import concurrent.futures as cf

    from perp_cli.runs import sweep

    run = make_run(root=tmp_path / "new")
    jobs = sweep.plan(run, [20], [0], ["vrp"], [])

    def submit(job, argv, log):
        done: cf.Future[int] = cf.Future()
        done.set_result(0)
        run.store.root.mkdir(exist_ok=True)  # what the job's process would have done
        return done

    said: list[str] = []
    sweep.execute(run, jobs, [], submit, 2, tmp_path / "logs", said.append)
    notes = [line for line in said if line.startswith("new store at ")]
    assert notes == [
        f"new store at {(tmp_path / 'new').resolve()} (it did not exist: if you "
        "meant another, check --artifacts or PERP_ARTIFACTS)"
    ]
    said.clear()
    sweep.execute(run, jobs, [], submit, 2, tmp_path / "logs", said.append)
    assert not [line for line in said if line.startswith("new store at ")]


def test_list_shows_full_ids_even_in_a_narrow_pipe_and_as_json(tmp_path):
    store = ArtifactStore(tmp_path)
    aid = "pcp-d100-authors-0123456789ab"  # the longest kind of id perp writes
    _stand_in(store, aid)
    env = {**os.environ, "COLUMNS": "40"}
    out = subprocess.run(
        [sys.executable, "-m", "perp_cli.cli", "artifacts", "list", "--artifacts", str(tmp_path),
         "--no-shipped"],
        capture_output=True, text=True, env=env, check=True,
    ).stdout  # fmt: skip
    assert aid in out
    result = runner.invoke(app, ["artifacts", "list", "--json", "--artifacts", str(tmp_path)])
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert [r["id"] for r in rows if r["store"] == "yours"] == [aid]


def test_show_takes_a_unique_prefix_and_refuses_an_ambiguous_one(tmp_path):
    store = ArtifactStore(tmp_path)
    _stand_in(store, "pcp-d20-aaaa11112222")
    _stand_in(store, "pcp-d20-aaaa33334444")
    base = ["--artifacts", str(tmp_path), "--no-shipped"]
    shown = runner.invoke(app, ["artifacts", "show", "pcp-d20-aaaa1", "--json", *base])
    assert shown.exit_code == 0 and json.loads(shown.stdout)["id"] == "pcp-d20-aaaa11112222"
    both = runner.invoke(app, ["artifacts", "show", "pcp-d20-aaaa", *base])
    assert both.exit_code == 2 and "give more of the id" in both.output


def test_a_store_on_a_read_only_filesystem_is_one_sentence(tmp_path, monkeypatch):
    """Root ignores permissions, so the read-only filesystem is simulated at the probe."""
    import tempfile

    def refuse(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", refuse)
    from perp_cli.errors import UserError

    with pytest.raises(UserError, match=r"not writable .*Read-only file system"):
        ArtifactStore(tmp_path / "store")._ensure_writable()


def test_report_out_through_a_file_is_one_sentence(tmp_path):
    from perp_cli.pipeline.runtime import Run
    from perp_cli.stages import report

    blocker = tmp_path / "file"
    blocker.write_text("x")
    run = Run(cfg=resolve_config(), store=ArtifactStore(tmp_path / "s"), command=["pytest"])
    from perp_cli.errors import UserError

    with pytest.raises(UserError, match="is a file"):
        report.run(run, [object()], out=blocker)  # refused before any eval is read


def test_rollout_workers_ignore_ctrl_c():
    parent = signal.getsignal(signal.SIGINT)  # SIG_IGN already where pytest runs in a job
    code = (
        "import signal\nfrom perp_cli.pipeline.rollouts import _ignore_interrupts\n"
        "_ignore_interrupts()\nprint(signal.getsignal(signal.SIGINT) == signal.SIG_IGN)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
    assert signal.getsignal(signal.SIGINT) == parent  # the parent is interrupted as before


def test_interrupt_message_does_not_claim_nothing_was_written(capsys):
    """Once, Ctrl-C said "nothing was written" after four artifacts had been."""
    import typer

    from perp_cli import cli

    with pytest.raises(typer.Exit) as info, cli._user_errors():
        raise KeyboardInterrupt
    said = capsys.readouterr().err
    assert info.value.exit_code == 130
    assert "nothing was written" not in said and "finished before stay" in said


@pytest.mark.sumo
@pytest.mark.slow
def test_a_build_missing_chain_says_its_plan(tmp_path):
    result = runner.invoke(
        app, ["eval", "--quick", "--no-progress", "--artifacts", str(tmp_path), "--no-shipped"]
    )
    assert result.exit_code == 0, result.output
    (plan,) = [line for line in result.stderr.splitlines() if line.startswith("plan:")]
    assert "7 artifact(s)" in plan and "perp train-pcp --delta 20" in plan and "eval-d20-" in plan
    again = runner.invoke(
        app, ["eval", "--quick", "--no-progress", "--artifacts", str(tmp_path), "--no-shipped"]
    )
    assert "plan:" not in again.stderr and "cached: eval" in again.stderr


@pytest.mark.sumo
@pytest.mark.slow
def test_a_refusals_command_run_as_printed_builds_the_missing_artifact_of_this_config(tmp_path):
    """Once, the hint dropped the user's flags: pasted, it trained the default config's PCP
    and the command refused again. Every option that shapes the config or the store is kept,
    those given before the command name too."""
    settings = tmp_path / "my ring.toml"  # a space: the hint quotes what the shell would split
    settings.write_text("[pcp]\nhorizon = 200\n")
    store = tmp_path / "store"
    argv = ["--set", "pcp.iterations=1", "collect", "--delta", "20", "--quick", "--config",
            str(settings), "--seed", "5", "--artifacts", str(store), "--no-shipped",
            "--no-progress"]  # fmt: skip
    refused = runner.invoke(app, argv)
    assert refused.exit_code == 2, refused.output
    missing = re.search(r"\(id (pcp-d20-[0-9a-f]+)\): run `([^`]+)` \(or pass", refused.stderr)
    assert missing, refused.stderr
    pcp_id, command = missing.groups()
    words = shlex.split(command)
    assert words[:2] == ["perp", "train-pcp"] and str(settings) in words
    built = runner.invoke(app, [*words[1:], "--no-progress"])
    assert built.exit_code == 0, built.output
    assert built.stdout.split()[0] == pcp_id
    assert built.stderr.count(f"new store at {store.resolve()}") == 1  # it made the store
    assert (store / "pcp" / pcp_id / "manifest.json").is_file()
    # The default config's PCP is another artifact: the hint did name this config's.
    default = runner.invoke(app, ["collect", "--artifacts", str(store), "--no-shipped"])
    assert pcp_id not in default.stderr


@pytest.mark.sumo
@pytest.mark.slow
def test_latest_names_the_newer_evals_of_other_settings_it_passed_over(tmp_path):
    """Once, after `perp eval --quick --rollouts 30`, `perp report --latest --quick` took
    the older 5-rollout eval without a word (the flag is part of the config)."""
    shared = ["--quick", "--artifacts", str(tmp_path), "--no-shipped", "--no-progress"]
    ids = []
    for rollouts in ("5", "6"):  # the quick scale's 5, then a newer eval of other settings
        argv = ["eval", "--policy", "osl", "--baselines", "human", "--rollouts", rollouts]
        made = runner.invoke(app, [*argv, *shared])
        assert made.exit_code == 0, made.output
        ids += re.findall(r"\b(eval-d20-[0-9a-f]+)\b", made.stderr)[-1:]
    older, newer = ids
    latest = runner.invoke(app, ["report", "--latest", *shared])
    assert latest.exit_code == 0, latest.output
    (said,) = [line for line in latest.stderr.splitlines() if "passed over" in line]
    assert f"took {older}" in said and newer in said
    assert "eval.rollouts = 6 there, 5 here" in said
    flags = re.search(r"add (.+?) or pass its id", said).group(1)
    assert flags == "--set eval.rollouts=6"
    # The flags it names select the one it passed over (which passes over nothing).
    chosen = runner.invoke(app, ["report", "--latest", *shlex.split(flags), *shared])
    assert chosen.exit_code == 0, chosen.output
    assert newer in chosen.stdout and older not in chosen.stdout
    assert "passed over" not in chosen.stderr


@pytest.mark.parametrize("command", ["eval", "train-pcp", "train-dti", "report", "collect"])
def test_help_shows_defaults_and_no_bool_placeholders(command):
    """Once, rich markup ate "[eval.deltas, ...]" ("comma-separated .") and every flag
    read "<bool>"."""
    text = runner.invoke(app, [command, "--help"]).output
    assert "<bool>" not in text and not re.search(r"\S \.(\s|$)", text)
    if command in ("eval", "train-pcp", "train-dti"):
        assert "[" in text and "]" in text  # the defaults in brackets survive


def test_reproduce_inputs_too_compares_each_rebuilt_input(tmp_path, monkeypatch):
    """`--inputs-too` rebuilt the chain but compared only the top artifact's files: each
    input it rebuilt is compared too, and a diverged input makes the verdict diverged."""
    import shutil

    from perp_cli.runs import reproduce

    store = ArtifactStore(tmp_path / "store")

    def make(directory):
        (directory / "weights.txt").write_text("stand-in")  # compared byte for byte
        return {}

    pcp = "pcp-d20-authors-0123456789ab"
    upstream, _ = store.build(
        "pcp", pcp, config={"delta": 20, "source": "authors"}, seed=0, inputs=[], make=make
    )
    top = "pcp-d50-authors-0123456789ab"  # an artifact with one input, as pure store logic
    config = {"delta": 50, "source": "authors"}
    store.build("pcp", top, config=config, seed=0, inputs=[upstream], make=make)

    def rebuild(store_, artifact, scratch, inputs_too, env, log):
        shutil.copytree(store_.root, scratch, dirs_exist_ok=True)  # the same bytes, rebuilt
        (scratch / "pcp" / pcp / "weights.txt").write_text("another PCP")  # but its input
        return scratch / artifact.kind / artifact.id

    monkeypatch.setattr(reproduce, "rebuild", rebuild)
    outcome = reproduce.reproduce(store, top, inputs_too=True)
    assert [(i.artifact_id, i.verdict) for i in outcome.inputs] == [(pcp, reproduce.DIVERGED)]
    assert outcome.verdict == reproduce.DIVERGED
    text = outcome.report()
    assert f"pcp {pcp} (an input, rebuilt):" in text and "bytes differ" in text
    assert f"{top} itself: identical" in text
    assert text.endswith(f"{top} (with its 1 rebuilt input(s)): diverged")
    # Without --inputs-too the inputs are the store's own: only the artifact is compared.
    alone = reproduce.reproduce(store, top)
    assert alone.inputs == [] and alone.verdict == reproduce.IDENTICAL
