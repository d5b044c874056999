"""The shipped recipe searches (``experiments/results/tune/``) and the SUMO judging of the
recipe they found (``experiments/results/tuned/``): both stores verify, each search's id is
the one its shipped tune file gives, and both READMEs are what the script writes from them."""

from __future__ import annotations

import subprocess
import sys

import pytest

from perp_cli.pipeline.runtime import EXPERIMENTS_DIR
from perp_cli.store import ArtifactStore

RESULTS = EXPERIMENTS_DIR / "results"


@pytest.mark.parametrize("name", ["tune", "tuned"])
def test_the_shipped_store_verifies(name):
    store = ArtifactStore(RESULTS / name)
    manifests = list(store.manifests())
    assert manifests
    for manifest in manifests:
        store.open(manifest.kind, manifest.id)  # hash-checks every file
        assert manifest.git.dirty is False, manifest.id


def test_the_readmes_are_what_the_script_writes_from_the_stores():
    script = RESULTS / "make_tuned_readme.py"
    done = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_the_tuned_judging_holds_both_drivers_and_three_seeds():
    evals = list(ArtifactStore(RESULTS / "tuned").manifests("eval"))
    perfect = {(m.config["scenario"].get("advised", 1), m.seed) for m in evals
               if (m.config.get("eval") or {}).get("driver") == "perfect"}  # fmt: skip
    assert perfect == {(k, s) for k in (1, 8) for s in range(3)}
    trait = [m for m in evals if (m.config.get("eval") or {}).get("driver") != "perfect"]
    assert sorted(m.config["scenario"].get("advised", 1) for m in trait) == [1, 4, 8]
    assert all("osl-oracle" in m.config["policies"] for m in trait)
