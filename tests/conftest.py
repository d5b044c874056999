"""Shared fixtures. Every test works in its own ``tmp_path`` store; nothing touches ./artifacts."""

from __future__ import annotations

import pytest


@pytest.fixture
def store_root(tmp_path, monkeypatch):
    root = tmp_path / "store"
    monkeypatch.setenv("PERP_ARTIFACTS", str(root))
    return root
