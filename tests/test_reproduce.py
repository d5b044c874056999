"""`perp artifacts reproduce ID`: rebuilt from its manifest on the host that made it, an
artifact is identical; one whose weights were edited (hashes made consistent, so `verify`
passes) is reported as diverged, with the size of the difference. Real trainings and SUMO
evals at the quick scale, in fresh processes."""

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

from perp_cli import reproduce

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


def test_a_pcp_and_an_eval_rebuild_identical(quick_store):
    root, _ = quick_store
    for kind in ("pcp", "eval"):
        aid = _only(root, kind)
        done = _perp("artifacts", "reproduce", aid, "--artifacts", str(root), "--no-shipped")
        assert done.returncode == reproduce.EXIT_CODES[reproduce.IDENTICAL], done.stderr
        assert done.stdout.strip().endswith(f"{aid}: identical")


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


def test_edited_weights_are_reported_as_diverged(quick_store, tmp_path):
    root, _ = quick_store
    edited = tmp_path / "edited"
    shutil.copytree(root, edited, ignore=shutil.ignore_patterns("eval", "report"))
    aid = _only(edited, "pcp")
    key = _edit_weights(edited / "pcp" / aid)
    verify = _perp("artifacts", "verify", aid, "--artifacts", str(edited), "--no-shipped")
    assert verify.returncode == 0  # integrity, not authorship: the hashes are consistent
    done = _perp("artifacts", "reproduce", aid, "--artifacts", str(edited), "--no-shipped")
    assert done.returncode == reproduce.EXIT_CODES[reproduce.DIVERGED], done.stderr
    assert f"{aid}: diverged" in done.stdout
    assert key.split(".")[-1] in done.stdout and "max |Δ| 0.001" in done.stdout
