"""Shared fixtures. Every test works in its own ``tmp_path`` store; nothing touches ./artifacts."""

from __future__ import annotations

import pytest


@pytest.fixture
def store_root(tmp_path, monkeypatch):
    root = tmp_path / "store"
    monkeypatch.setenv("PERP_ARTIFACTS", str(root))
    return root


#: A scale small enough for tests: seconds per stage on 2 cores, real SUMO and real TRPO.
TINY = [
    "pcp.iterations=2",
    "pcp.warmup_steps=150",
    "pcp.horizon=200",
    "collect.rollouts=5",
    "collect.warmup_steps=150",
    "collect.horizon=60",
    "dti.epochs=2",
    "dti.deltas=[20]",
    "dti.batch_size=64",
    "residual.iterations=2",
    "residual.warmup_steps=150",
    "residual.horizon=200",
    "eval.rollouts=5",
    "eval.warmup_steps=150",
    "eval.horizon=200",
    "eval.bootstrap_resamples=200",
]


@pytest.fixture
def make_run(tmp_path):
    """``make_run(*overrides, build_missing=False)`` → a ``Run`` on a fresh store at TINY scale."""
    from perp_cli.config import resolve_config
    from perp_cli.runtime import Run
    from perp_cli.store import ArtifactStore

    def make(*overrides: str, build_missing: bool = False, root=None, force: bool = False):
        cfg = resolve_config([], [*TINY, *overrides])
        return Run(
            cfg=cfg,
            store=ArtifactStore(root or tmp_path / "store"),
            build_missing=build_missing,
            force=force,
            command=["pytest"],
        )

    return make
