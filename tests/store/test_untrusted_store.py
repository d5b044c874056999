"""A store from elsewhere is data, never code (issue 26): each attack once tried on a store,
replayed on a TINY store built by the real pipeline (real SUMO, real TRPO) and made
consistent the way an attacker would (every sha256 and input hash recomputed, so that
``perp artifacts verify`` passes), must run nothing, read nothing outside the store, and
give the clean store's results or one sentence.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import zipfile
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.store.manifest import KINDS, Manifest, content_sha256

pytestmark = [pytest.mark.sumo, pytest.mark.slow]
runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]
#: The eval every test here stands on: the PCP, V-RP and OSL at δ = 20 (no DTI: quicker).
EVAL = ["--delta", "20", "--policy", "vrp", "--baselines", "osl,pcp"]


def _sets(*extra: str) -> list[str]:
    from conftest import TINY

    return [arg for item in (*TINY, *extra) for arg in ("--set", item)]


def _perp(root: Path, *argv: str, stage: bool = True):
    """``perp argv`` on the store ``root`` in this process (a stage at the TINY scale)."""
    options = ["--artifacts", str(root), "--no-shipped"]
    if stage:
        options += ["--no-progress", *_sets()]
    return runner.invoke(app, [*argv, *options])


def _one_sentence(result, *needles: str) -> str:
    """The refusal's one line: exit 2, no exception but the exit, every needle in it."""
    assert result.exit_code == 2, result.output
    assert isinstance(result.exception, SystemExit), result.exception
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in result.output, result.output
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _dir(root: Path, kind: str, prefix: str = "") -> Path:
    (found,) = [p for p in (root / kind).iterdir() if p.name.startswith(prefix)]
    return found


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    """A TINY store: the PCP and V-RP of δ = 20, their eval with OSL and its report, and the
    PCP's dataset."""
    root = tmp_path_factory.mktemp("clean") / "store"
    built = _perp(root, "eval", *EVAL, "--build-missing")
    assert built.exit_code == 0, built.output
    collected = _perp(root, "collect", "--delta", "20")
    assert collected.exit_code == 0, collected.output
    return root


def _copy(clean: Path, tmp_path: Path) -> Path:
    root = tmp_path / "store"
    shutil.copytree(clean, root)
    return root


def _rehash(root: Path) -> None:
    """What an attacker does after editing files or manifests: every file record and every
    input record made consistent again, upstream first (KINDS is in dependency order)."""
    for kind in KINDS:
        for path in sorted((root / kind).glob("*/manifest.json")):
            data = json.loads(path.read_text())
            for record in data["files"]:
                target = path.parent / record["path"]
                if target.is_file():
                    record["sha256"], record["bytes"] = _sha(target), target.stat().st_size
            for record in data["inputs"]:
                upstream = root / record["kind"] / record["id"] / "manifest.json"
                if upstream.is_file():
                    record["manifest_sha256"] = _sha(upstream)
                    manifest = Manifest.model_validate_json(upstream.read_text())
                    record["content_sha256"] = content_sha256(manifest)
            path.write_text(json.dumps(data, indent=2) + "\n")


def _edit_manifest(directory: Path, edit) -> None:
    path = directory / "manifest.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data, indent=2) + "\n")


# --------------------------------------------------------------------------- code in model.zip


class _Touch:
    """Unpickled, it creates ``marker``: what a payload in a zip's ``data`` member could do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"import pathlib; pathlib.Path({str(self.marker)!r}).touch()",))


def _poison(model_zip: Path, marker: Path) -> None:
    """Add to the zip's ``data`` member, under a key of its own (``custom_objects`` cannot
    name it in advance), a serialized object whose unpickling creates ``marker``."""
    with zipfile.ZipFile(model_zip) as source:
        members = [(info, source.read(info.filename)) for info in source.infolist()]
    with zipfile.ZipFile(model_zip, "w") as target:
        for info, data in members:
            if info.filename == "data":
                fields = json.loads(data)
                serialized = base64.b64encode(pickle.dumps(_Touch(marker))).decode()
                fields["perp_test_payload"] = {":type:": "<class 'x'>", ":serialized:": serialized}
                data = json.dumps(fields, indent=4).encode()
            target.writestr(info, data)


@pytest.fixture
def poisoned(clean, tmp_path):
    """A copy of ``clean`` whose PCP and V-RP zips carry a live payload, hashes consistent;
    ``(store, marker)``. The payload is checked to be live: TRPO.load runs it."""
    from sb3_contrib import TRPO

    root = _copy(clean, tmp_path)
    marker = tmp_path / "PAYLOAD_RAN"
    for kind, prefix in (("pcp", "pcp-"), ("residual", "vrp-")):
        _poison(_dir(root, kind, prefix) / "model.zip", marker)
    _rehash(root)
    TRPO.load(_dir(root, "pcp") / "model.zip", device="cpu")
    assert marker.exists(), "the payload must be live for these tests to mean anything"
    marker.unlink()
    verified = _perp(root, "artifacts", "verify", stage=False)
    assert verified.exit_code == 0 and "ok:" in verified.output and "STALE" not in verified.output
    return root, marker


def test_eval_of_a_poisoned_store_runs_nothing_and_gives_the_clean_rollouts(clean, poisoned):
    root, marker = poisoned
    result = _perp(root, "eval", *EVAL, "--force")
    assert result.exit_code == 0, result.output
    assert not marker.exists()
    rollouts = "rollouts.parquet"
    assert _sha(_dir(root, "eval") / rollouts) == _sha(_dir(clean, "eval") / rollouts)


def test_collect_of_a_poisoned_store_runs_nothing_and_gives_the_clean_dataset(clean, poisoned):
    root, marker = poisoned
    result = _perp(root, "collect", "--delta", "20", "--force")
    assert result.exit_code == 0, result.output
    assert not marker.exists()
    windows = "windows.parquet"
    assert _sha(_dir(root, "dataset") / windows) == _sha(_dir(clean, "dataset") / windows)


def test_train_perp_on_a_poisoned_pcp_runs_nothing_and_trains_the_clean_residual(clean, poisoned):
    root, marker = poisoned
    result = _perp(root, "train-perp", "--delta", "20", "--variant", "vrp", "--force")
    assert result.exit_code == 0, result.output
    assert not marker.exists()
    model = "model.zip"
    assert _sha(_dir(root, "residual") / model) == _sha(_dir(clean, "residual") / model)


def test_sweep_jobs_on_a_poisoned_store_run_nothing_and_give_the_clean_rollouts(clean, poisoned):
    """The sweep's eval (the same policies as the clean eval, so the same id) is missing:
    its job, a `perp eval` subprocess, loads the poisoned PCP and V-RP."""
    root, marker = poisoned
    clean_rollouts = _sha(_dir(clean, "eval") / "rollouts.parquet")
    shutil.rmtree(_dir(root, "eval"))
    shutil.rmtree(_dir(root, "report"))
    argv = ["sweep", "--delta", "20", "--seeds", "0", "--variants", "vrp", "--baselines", "osl"]
    result = _perp(root, *argv, "--jobs", "1")
    assert result.exit_code == 0, result.output
    assert not marker.exists()
    assert _sha(_dir(root, "eval") / "rollouts.parquet") == clean_rollouts


def test_a_bench_on_a_poisoned_store_runs_nothing_and_prints_the_clean_numbers(clean, poisoned):
    root, marker = poisoned

    def bench(store: Path) -> str:
        argv = [sys.executable, str(ROOT / "bench" / "pcp_advice.py"), "--store", str(store)]
        argv += ["--warmup-steps", "150", "--horizon", "200"]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=300)
        assert done.returncode == 0, done.stderr
        return done.stdout

    assert bench(root) == bench(clean)
    assert not marker.exists()


# --------------------------------------------------------------------------- a planted checkpoint


def test_a_planted_pickle_checkpoint_is_discarded_not_run(clean, tmp_path):
    """Ids can be computed in advance: a pickle planted under the PCP's resume directory in
    the first checkpoint format (magic and sha256 right) is never opened."""
    from conftest import TINY

    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import Run
    from perp_cli.stages import train_pcp
    from perp_cli.store import ArtifactStore

    root = tmp_path / "store"
    run = Run(cfg=resolve_config([], TINY), store=ArtifactStore(root), command=["pytest"])
    checkpoint = run.store.resume_dir(train_pcp.pcp_id(run, 20)) / "trial-0.ckpt"
    checkpoint.parent.mkdir(parents=True)
    marker = tmp_path / "PAYLOAD_RAN"
    payload = pickle.dumps({"format": 1, "model": _Touch(marker)})
    checkpoint.write_bytes(b"PERPCKP1" + hashlib.sha256(payload).digest() + payload)
    pickle.loads(payload)
    assert marker.exists(), "the planted payload must be live"
    marker.unlink()

    result = _perp(root, "train-pcp", "--delta", "20")
    assert result.exit_code == 0, result.output
    assert not marker.exists()
    said = [line for line in result.output.splitlines() if str(checkpoint) in line]
    assert len(said) == 1 and "a pickle, which perp no longer opens" in said[0], result.output
    assert "training from scratch" in said[0] and "resuming" not in result.output
    model = "model.zip"
    assert _sha(_dir(root, "pcp") / model) == _sha(_dir(clean, "pcp") / model)


# --------------------------------------------------------------------------- paths and ids

_OPENED: list[str] | None = None


def _audit(event: str, args: tuple) -> None:
    if event == "open" and _OPENED is not None and args and args[0] is not None:
        if isinstance(args[0], str | bytes | os.PathLike):
            _OPENED.append(os.fsdecode(args[0]))


sys.addaudithook(_audit)


@contextmanager
def _opens():
    """Every path this process opens meanwhile (Python's ``open`` audit event)."""
    global _OPENED
    _OPENED = []
    try:
        yield _OPENED
    finally:
        _OPENED = None


@pytest.fixture
def outside(tmp_path) -> Path:
    """A folder beside the store that a manifest must never reach: a secret, and a manifest
    that an input id could point at."""
    folder = tmp_path / "outside"
    (folder / "x").mkdir(parents=True)
    (folder / "secret.txt").write_text("not the store's\n")
    (folder / "x" / "manifest.json").write_text("{}")
    return folder


def _read_outside(opened: list[str], outside: Path) -> list[str]:
    return [path for path in opened if Path(path).resolve().is_relative_to(outside.resolve())]


def _list_file(directory: Path, path: str, target: Path) -> None:
    """List ``path`` in the artifact's manifest with ``target``'s real sha256 and size."""

    def edit(data):
        data["files"].append({"path": path, "sha256": _sha(target), "bytes": target.stat().st_size})

    _edit_manifest(directory, edit)


@pytest.mark.parametrize(
    ("attack", "said"),
    [
        ("traversal", "leaves or re-enters its directory"),
        ("absolute", "is absolute"),
        ("link", "is a link out of its artifact's directory"),
        ("input id", "is not a pcp artifact id perp writes"),
    ],
)
def test_a_path_or_id_out_of_the_store_is_refused_and_nothing_outside_is_read(
    clean, tmp_path, outside, attack, said
):
    root = _copy(clean, tmp_path)
    pcp, evaluation = _dir(root, "pcp"), _dir(root, "eval")
    secret = outside / "secret.txt"
    if attack == "traversal":
        _list_file(pcp, os.path.relpath(secret, pcp), secret)
    elif attack == "absolute":
        _list_file(pcp, str(secret), secret)
    elif attack == "link":
        curve = pcp / "training_curve.parquet"
        curve.unlink()
        curve.symlink_to(secret)
    else:
        # The manifest it points at, as an attacker would plant it: a PCP's, its id that path.
        relative = os.path.relpath(outside / "x", root / "pcp")
        planted = json.loads((pcp / "manifest.json").read_text()) | {"id": relative}
        (outside / "x" / "manifest.json").write_text(json.dumps(planted))

        def edit(data):
            data["inputs"][0]["id"] = relative

        _edit_manifest(evaluation, edit)
    _rehash(root)
    target = evaluation.name if attack == "input id" else pcp.name

    with _opens() as opened:
        verified = _perp(root, "artifacts", "verify", stage=False)
        reported = _perp(root, "report", evaluation.name, "--force")
    assert verified.exit_code == 1, verified.output
    failures = [line for line in verified.output.splitlines() if line.startswith("FAIL")]
    assert len(failures) == 1 and target in failures[0] and said in failures[0], failures
    # Refused before any look at the path: nothing says whether it exists or what it holds.
    assert "missing" not in failures[0] and "does not match" not in failures[0]
    # The report refuses the artifact (a link: leaves its training curve out), no traceback.
    assert reported.exit_code in (0, 2) and isinstance(reported.exception, SystemExit | None)
    assert "Traceback" not in reported.output
    assert said in reported.output or "input" in reported.output
    assert _read_outside(opened, outside) == []
    assert f"delete {outside}" not in verified.output + reported.output


def test_an_id_typed_with_a_path_is_refused(clean):
    with _opens() as opened:
        result = _perp(clean, "artifacts", "show", "../../outside/x", stage=False)
    _one_sentence(result, "is not an artifact id")
    assert not [path for path in opened if "outside" in path]


def test_report_out_writes_only_its_own_names_and_overwrites_nothing_it_did_not_write(
    clean, tmp_path
):
    root = _copy(clean, tmp_path)
    report, evaluation = _dir(root, "report"), _dir(root, "eval")
    (report / "conftest.py").write_text("print('ran')\n")
    (report / "sub").mkdir()
    (report / "sub" / ".bashrc").write_text("echo ran\n")
    for name in ("conftest.py", "sub/.bashrc"):
        _list_file(report, name, report / name)
    _rehash(root)
    out = tmp_path / "paper"
    out.mkdir()
    (out / "tables.md").write_text("my own notes\n")
    # The report `perp eval` made (with the paper's numbers): served from the store.
    report_argv = ["report", evaluation.name, "--compare-paper", "--out", str(out)]

    refused = _perp(root, *report_argv)
    _one_sentence(refused, "tables.md", "--overwrite")
    assert (out / "tables.md").read_text() == "my own notes\n"
    assert sorted(p.name for p in out.iterdir()) == ["tables.md"], "nothing written before"

    allowed = _perp(root, *report_argv, "--overwrite")
    assert allowed.exit_code == 0, allowed.output
    assert report.name in allowed.output, "the planted report, not a new one"
    assert "left out" in allowed.output and "conftest.py" in allowed.output
    written = {p.name for p in out.iterdir()}
    assert not {"conftest.py", ".bashrc", "sub"} & written
    assert {"tables.md", "tables.tex", "speed_vs_delta.png", ".perp-report.json"} <= written
    assert (out / "tables.md").read_text() != "my own notes\n"
    # What a report wrote there it may write again; a file edited since, not.
    assert _perp(root, *report_argv).exit_code == 0
    (out / "summary.csv").write_text("edited\n")
    _one_sentence(_perp(root, *report_argv), "summary.csv")


# --------------------------------------------------------------------------- bad values


def _set_config(directory: Path, edit) -> None:
    _edit_manifest(directory, lambda data: edit(data["config"]))


def _rewrite_table(path: Path, edit) -> None:
    pq.write_table(edit(pq.read_table(path)), path)


def _as_strings(table: pa.Table, name: str) -> pa.Table:
    index = table.schema.get_field_index(name)
    return table.set_column(index, name, pc.cast(table.column(name), pa.string()))


@pytest.mark.parametrize(
    ("case", "needles"),
    [
        ("delta 'abc'", ("eval artifact", "config key 'delta'", "'abc'")),
        ("no policies", ("eval artifact", "config key 'policies'", "is missing")),
        ("residual_bound 'wide'", ("residual artifact", "'residual.residual_bound'", "'wide'")),
        ("avg_speed as strings", ("rollouts.parquet", "'avg_speed'", "not floats")),
        ("position as strings", ("trajectories.parquet", "'position'", "not floats")),
        ("curve without mean_ego_speed", ("training_curve.parquet", "'mean_ego_speed'")),
    ],
)
def test_a_bad_value_is_one_sentence_and_exit_2(clean, tmp_path, case, needles):
    root = _copy(clean, tmp_path)
    evaluation, vrp, pcp = _dir(root, "eval"), _dir(root, "residual"), _dir(root, "pcp")
    command = ["report", evaluation.name, "--force"]
    if case == "delta 'abc'":
        _set_config(evaluation, lambda c: c.update(delta="abc"))
    elif case == "no policies":
        _set_config(evaluation, lambda c: c.pop("policies"))
    elif case == "residual_bound 'wide'":
        _set_config(vrp, lambda c: c["residual"].update(residual_bound="wide"))
        command = ["eval", *EVAL, "--force"]
    elif case == "avg_speed as strings":
        _rewrite_table(evaluation / "rollouts.parquet", lambda t: _as_strings(t, "avg_speed"))
    elif case == "position as strings":
        _rewrite_table(evaluation / "trajectories.parquet", lambda t: _as_strings(t, "position"))
    else:
        _rewrite_table(pcp / "training_curve.parquet", lambda t: t.drop(["mean_ego_speed"]))
    _rehash(root)
    _one_sentence(_perp(root, *command), *needles)
