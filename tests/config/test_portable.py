"""Portable floats (`runtime.portable`): the same bytes whatever the host's instruction set.

The pair that shows it runs on one machine: the same trainings once as they come and once
with the host's wider instructions hidden from every library (numpy, torch, MKL, oneDNN,
OpenBLAS, numba, libm: ``HIDDEN``), as on an older x86-64 CPU. In native mode the two give
different weights (on a host with AVX2; without, there is nothing to hide and that test
skips); in portable mode the same bytes, and `perp artifacts reproduce` of a portable
artifact is identical both ways. Real processes, real SUMO and the twin, at the quick scale.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from perp_cli.config import portable, resolve_config
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run
from perp_cli.stages import evaluate, train_dti, train_pcp, train_perp
from perp_cli.store import ArtifactStore

#: What an older (x86-64-v2) host would show the libraries: every pin but the threads'.
HIDDEN = {
    key: value
    for key, value in portable.PINS.items()
    if not key.endswith("_NUM_THREADS") and key != "MKL_CBWR"
}
TWIN = [
    "--set", "pcp.backend=twin", "--set", "pcp.update=fast",
    "--set", "residual.backend=twin", "--set", "residual.update=fast",
]  # fmt: skip


def test_portable_is_in_the_id_only_when_set(tmp_path):
    store = ArtifactStore(tmp_path)
    native = Run(cfg=resolve_config([EXPERIMENTS_DIR / "quick.toml"]), store=store)
    pinned = Run(
        cfg=resolve_config([EXPERIMENTS_DIR / "quick.toml"], ["runtime.portable=true"]),
        store=store,
    )
    assert "runtime" not in train_pcp.pcp_config(native, 20)
    assert train_pcp.pcp_config(pinned, 20)["portable_level"] == portable.LEVEL
    for ids in (
        lambda r: train_pcp.pcp_id(r, 20),
        lambda r: train_dti.dti_id(r),
        lambda r: train_perp.residual_id(r, 20, "perp"),
        lambda r: evaluate.eval_id(r, 20, ["osl", "pcp"]),
    ):
        assert ids(native) != ids(pinned)


def _perp(argv: list[str], root: Path, extra_env: dict[str, str]) -> subprocess.Popen:
    env = dict(os.environ, **extra_env)
    command = [sys.executable, "-m", "perp_cli", *argv, "--artifacts", str(root)]
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _run_pair(argv: list[str], tmp_path: Path, label: str) -> tuple[Path, Path]:
    """``argv`` on this host and on the hidden one, side by side (two cores)."""
    host, hidden = tmp_path / f"{label}-host", tmp_path / f"{label}-hidden"
    jobs = [_perp(argv, host, {}), _perp(argv, hidden, HIDDEN)]
    for job in jobs:
        out, _ = job.communicate()
        assert job.returncode == 0, out.decode()[-2000:]
    return host, hidden


def _data_files(root: Path) -> dict[str, str]:
    out = {}
    for kind in ("pcp", "dataset", "dti", "residual"):
        for path in sorted((root / kind).glob("*/*")):
            if path.suffix in (".zip", ".pt", ".pth", ".npz") or path.name == "windows.parquet":
                out[f"{kind}/{path.parent.name}/{path.name}"] = hashlib.sha256(
                    path.read_bytes()
                ).hexdigest()
    return out


def _host_has_avx2() -> bool:
    """Whether numpy finds AVX2 here: the instructions ``HIDDEN`` hides (x86-64-v3's)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features
    return bool(features.get("AVX2"))


@pytest.mark.slow
@pytest.mark.sumo
@pytest.mark.skipif(
    not _host_has_avx2(),
    reason="this host has no AVX2: hiding the wider instructions hides nothing, so the two "
    "native trainings are one instruction set and cannot differ",
)
def test_native_weights_follow_the_host(tmp_path):
    pcp = ["train-pcp", "--delta", "20", "--quick", "--no-shipped", "--no-progress", *TWIN]
    host, hidden = _run_pair(pcp, tmp_path, "native")
    native = _data_files(host), _data_files(hidden)
    assert native[0].keys() == native[1].keys() and native[0] != native[1]


@pytest.mark.slow
@pytest.mark.sumo
def test_portable_weights_do_not_follow_the_host(tmp_path):
    chain = [
        "train-perp", "--delta", "20", "--variant", "perp", "--quick", "--build-missing",
        "--no-shipped", "--no-progress", "--set", "runtime.portable=true", *TWIN,
    ]  # fmt: skip
    host, hidden = _run_pair(chain, tmp_path, "portable")
    pinned = _data_files(host), _data_files(hidden)
    kinds = {name.split("/")[0] for name in pinned[0]}
    assert kinds == {"pcp", "dataset", "dti", "residual"}
    assert pinned[0] == pinned[1]  # the twin PCP, the dataset, the DTI and PeRP: same bytes


def test_portable_mode_refuses_to_run_inside_another_program(tmp_path):
    from typer.testing import CliRunner

    from perp_cli.cli import app

    argv = ["train-pcp", "--delta", "20", "--quick", "--artifacts", str(tmp_path)]
    result = CliRunner().invoke(app, [*argv, "--set", "runtime.portable=true"])
    assert result.exit_code == 2 and "fresh process" in result.output


@pytest.mark.slow
@pytest.mark.sumo
def test_a_portable_artifact_reproduces_identically_hidden_and_as_built(tmp_path):
    # `perp artifacts reproduce` rebuilds a portable artifact in portable mode: the same
    # bytes on this host as it comes and with its wider instructions hidden.
    root = tmp_path / "built"
    argv = ["train-pcp", "--delta", "20", "--quick", "--no-shipped", "--no-progress",
            "--set", "runtime.portable=true", *TWIN]  # fmt: skip
    out, _ = (job := _perp(argv, root, {})).communicate()
    assert job.returncode == 0, out.decode()[-2000:]
    (directory,) = (root / "pcp").iterdir()
    aid = directory.name
    for extra in ({}, HIDDEN):
        done = subprocess.run(
            [sys.executable, "-m", "perp_cli", "artifacts", "reproduce", aid,
             "--artifacts", str(root), "--no-shipped"],
            env=dict(os.environ, **extra), capture_output=True, text=True,
        )  # fmt: skip
        assert done.returncode == 0, done.stdout + done.stderr
        assert done.stdout.strip().endswith(f"{aid}: identical")
