"""`perp artifacts reproduce ID`: rebuilt from its manifest on the host that made it, an
artifact is identical and behaves the same; one whose weights were edited (hashes made
consistent, so `verify` passes) is reported as diverged, with the size of the difference
and why (nothing recorded differs, or the recorded SIMD level); `--behaviour` judges a
PCP and an eval on paired SUMO rollouts and a DTI by its k-NN trait accuracy. Real
trainings and SUMO evals at the quick scale, in fresh processes."""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import subprocess
import sys
import zipfile

import pytest
import torch

from perp_cli.runs import reproduce

pytestmark = [pytest.mark.slow, pytest.mark.sumo]
TWIN = ["--set", "pcp.backend=twin", "--set", "pcp.update=fast"]


def _perp(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "perp_cli", *argv], capture_output=True, text=True)


@pytest.fixture(scope="module")
def quick_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("reproduce")
    common = ["--quick", "--no-shipped", "--no-progress", "--artifacts", str(root), *TWIN]
    done = _perp("eval", "--delta", "20", "--policy", "pcp", "--baselines", "osl", *common)
    assert done.returncode == 0, done.stderr
    return root, common


def _only(root, kind):
    (directory,) = (root / kind).iterdir()
    return directory.name


def test_a_pcp_and_an_eval_rebuild_identical_and_behave_the_same(quick_store):
    root, _ = quick_store
    behave = ["--behaviour", "--quick", "--rollouts", "2"]
    for kind in ("pcp", "eval"):
        aid = _only(root, kind)
        argv = ["artifacts", "reproduce", aid, "--artifacts", str(root), "--no-shipped"]
        done = _perp(*argv, *behave)
        assert done.returncode == reproduce.EXIT_CODES[reproduce.IDENTICAL], done.stderr
        assert done.stdout.strip().endswith(f"{aid}: identical; behaves the same")
        assert "why it differs" not in done.stdout
        # Paired, with an interval each: the identical rebuild's are all [+0, +0].
        for metric in ("avg_speed: stored", "speed_std: stored", "collisions: stored"):
            assert metric in done.stdout
        assert done.stdout.count("[+0, +0] includes 0") == (3 if kind == "pcp" else 6)
        if kind == "pcp":
            assert "the stored and the rebuilt pcp on the same 2 SUMO episodes" in done.stdout
        else:  # per policy of the eval, on its own episodes
            assert "\n    pcp:\n" in done.stdout and "\n    osl:\n" in done.stdout


def test_inputs_too_rebuilds_an_artifact_without_inputs(quick_store):
    # A PCP has no inputs: --inputs-too has nothing to build first (its command has no
    # --build-missing, which it once was given and refused).
    root, _ = quick_store
    aid = _only(root, "pcp")
    argv = ["artifacts", "reproduce", aid, "--inputs-too", "--artifacts", str(root)]
    done = _perp(*argv, "--no-shipped")
    assert done.returncode == reproduce.EXIT_CODES[reproduce.IDENTICAL], done.stderr
    assert done.stdout.strip().endswith(f"{aid}: identical")


def test_inputs_too_compares_each_rebuilt_input(quick_store):
    # The eval's PCP is rebuilt first (none is taken from the store) and compared as well.
    root, _ = quick_store
    aid, pcp = _only(root, "eval"), _only(root, "pcp")
    argv = ["artifacts", "reproduce", aid, "--inputs-too", "--artifacts", str(root)]
    done = _perp(*argv, "--no-shipped")
    assert done.returncode == reproduce.EXIT_CODES[reproduce.IDENTICAL], done.stderr
    assert f"pcp {pcp} (an input, rebuilt):" in done.stdout
    assert f"  {pcp}: identical" in done.stdout
    assert done.stdout.strip().endswith(f"{aid} (with its 1 rebuilt input(s)): identical")


def test_a_report_is_not_a_computation(quick_store):
    root, _ = quick_store
    done = _perp("artifacts", "reproduce", _only(root, "report"), "--artifacts", str(root))
    assert done.returncode == 2 and "rendering" in done.stderr


def test_behaviour_of_what_is_not_a_policy_eval_or_dti_is_one_sentence(quick_store):
    root, _ = quick_store
    argv = ["artifacts", "reproduce", _only(root, "report"), "--artifacts", str(root)]
    done = _perp(*argv, "--behaviour")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert "--behaviour judges a policy (PCP, residual), an eval or a DTI" in line
    # --set chooses the episodes, never the artifact's own config (its manifest's).
    done = _perp(*argv, "--behaviour", "--set", "pcp.iterations=3")
    assert done.returncode == 2 and "(eval.KEY=VALUE)" in done.stderr


def _edit_weights(artifact_dir):
    """Nudge one actor weight inside model.zip and rewrite the manifest's hashes of it."""
    path = artifact_dir / "model.zip"
    with zipfile.ZipFile(path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    state = torch.load(io.BytesIO(members["policy.pth"]), weights_only=True)
    key = next(k for k in state if k.endswith("weight"))
    state[key] = state[key] + 1e-3
    buffer = io.BytesIO()
    torch.save(state, buffer)
    members["policy.pth"] = buffer.getvalue()
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    manifest_path = artifact_dir / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    for record in manifest["files"]:
        if record["path"] == "model.zip":
            record["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
            record["bytes"] = path.stat().st_size
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    return key


def _edited_store(root, tmp_path):
    edited = tmp_path / "edited"
    kinds = ("eval", "report", "dataset", "dti")  # what stands on the PCP would be stale
    shutil.copytree(root, edited, ignore=shutil.ignore_patterns(*kinds))
    aid = _only(edited, "pcp")
    return edited, aid, _edit_weights(edited / "pcp" / aid)


def test_edited_weights_are_reported_as_diverged(quick_store, tmp_path):
    root, _ = quick_store
    edited, aid, key = _edited_store(root, tmp_path)
    verify = _perp("artifacts", "verify", aid, "--artifacts", str(edited), "--no-shipped")
    assert verify.returncode == 0  # integrity, not authorship: the hashes are consistent
    done = _perp("artifacts", "reproduce", aid, "--artifacts", str(edited), "--no-shipped")
    assert done.returncode == reproduce.EXIT_CODES[reproduce.DIVERGED], done.stderr
    assert f"{aid}: diverged" in done.stdout
    assert key.split(".")[-1] in done.stdout and "max |Δ| 0.001" in done.stdout
    # Built and rebuilt here: no recorded fact differs, which points at the files.
    assert "why it differs:\n    nothing the manifest records (built natively" in done.stdout
    assert "in the artifact's files, changed after it was built" in done.stdout


def test_another_recorded_simd_level_is_named(quick_store, tmp_path):
    # The manifest says another level than this host's (its hash is no input's record: what
    # stood on the PCP was left out of the copy); whichever host runs it, both are printed.
    from perp_cli.runs.reproduce.why import simd_level
    from perp_cli.store.manifest import environment

    root, _ = quick_store
    edited, aid, _ = _edited_store(root, tmp_path)
    here = simd_level(environment().cpu)
    other = "X86_V4" if here != "X86_V4" else "X86_V3"
    path = edited / "pcp" / aid / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["environment"]["cpu"] = f"Some CPU; numpy SIMD X86_V2 {other}"
    path.write_text(json.dumps(manifest, indent=2) + "\n")
    done = _perp("artifacts", "reproduce", aid, "--artifacts", str(edited), "--no-shipped")
    assert done.returncode == reproduce.EXIT_CODES[reproduce.DIVERGED], done.stderr
    assert (
        f"built natively at {other}, this host is {here}: native floats differ across "
        "instruction sets; an artifact built with runtime.portable = true rebuilds bit for bit"
    ) in done.stdout
    assert "built natively on Some CPU, this host is" in done.stdout


@pytest.fixture(scope="module")
def quick_dti(quick_store):
    root, common = quick_store
    done = _perp("train-dti", "--build-missing", *common)
    assert done.returncode == 0, done.stderr
    return root, common, _only(root, "dti")


def test_behaviour_of_a_rebuilt_dti_is_its_knn_accuracy_on_the_same_windows(quick_dti):
    root, _, aid = quick_dti
    argv = ["artifacts", "reproduce", aid, "--artifacts", str(root), "--no-shipped"]
    done = _perp(*argv, "--behaviour")
    assert done.returncode == reproduce.EXIT_CODES[reproduce.IDENTICAL], done.stderr
    assert done.stdout.strip().endswith(f"{aid}: identical; behaves the same")
    assert f"on the windows of {_only(root, 'dataset')}" in done.stdout
    assert "k-NN trait accuracy: stored" in done.stdout and "[+0, +0] includes 0" in done.stdout


def test_behaviour_of_a_rebuilt_perp_is_judged_on_paired_episodes(quick_dti):
    # A residual drives on its PCP and reads its DTI: each side's from its own store.
    root, common, _ = quick_dti
    residual = ["--set", "residual.backend=twin", "--set", "residual.update=fast"]
    done = _perp("train-perp", "--delta", "20", "--variant", "perp", *common, *residual)
    assert done.returncode == 0, done.stderr
    aid = _only(root, "residual")
    argv = ["artifacts", "reproduce", aid, "--artifacts", str(root), "--no-shipped"]
    done = _perp(*argv, "--behaviour", "--quick", "--rollouts", "2")
    assert done.returncode == reproduce.EXIT_CODES[reproduce.IDENTICAL], done.stderr
    assert "the stored and the rebuilt perp on the same 2 SUMO episodes" in done.stdout
    assert done.stdout.strip().endswith(f"{aid}: identical; behaves the same")
