"""Every shipped PCP and residual, loaded without unpickling (the manifest's config and the
zip's weights), advises bit for bit what the old ``TRPO.load`` path advised: the same numpy
actor tensor for tensor, the same outputs, the same ``model.predict`` actions. The old path
unpickles, which is safe here only because these are the repository's own stores."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perp_cli.policies import pcp, residual
from perp_cli.policies.mlp import MLPActor
from perp_cli.store import ArtifactStore

pytestmark = pytest.mark.slow  # about 30 TRPO.loads, no SUMO
RESULTS = Path(__file__).resolve().parents[2] / "experiments" / "results"


def _shipped():
    for name in ("paper", "twin"):
        store = ArtifactStore(RESULTS / name)
        for kind in ("pcp", "residual"):
            for manifest in store.manifests(kind):
                yield pytest.param(store, kind, manifest.id, id=f"{name}/{manifest.id}")


@pytest.mark.parametrize(("store", "kind", "artifact_id"), list(_shipped()))
def test_a_shipped_policy_advises_what_trpo_load_advised(store, kind, artifact_id):
    from sb3_contrib import TRPO

    artifact = store.open(kind, artifact_id)
    policy = pcp if kind == "pcp" else residual
    old_model = TRPO.load(artifact.file("model.zip"), device="cpu")
    old = MLPActor.from_sb3(old_model)
    new = policy.load(artifact).actor
    assert new.activation == old.activation and len(new.layers) == len(old.layers)
    for (w_new, b_new), (w_old, b_old) in zip(new.layers, old.layers, strict=True):
        assert w_new.dtype == w_old.dtype == np.float32
        assert np.array_equal(w_new, w_old) and np.array_equal(b_new, b_old)
    size = old_model.observation_space.shape[0]
    obs = np.random.default_rng(0).uniform(-0.2, 1.2, (256, size)).astype(np.float32)
    assert np.array_equal(new(obs), old(obs))
    # The full SB3 model, built from the config and given the weights, predicts the same.
    model = policy.load_model(artifact)
    assert model.observation_space.shape == (size,)
    assert model.action_space == old_model.action_space
    assert np.array_equal(model.predict(obs, deterministic=True)[0],
                          old_model.predict(obs, deterministic=True)[0])  # fmt: skip


def test_every_shipped_policy_is_checked():
    assert len(list(_shipped())) >= 30


def test_a_saved_model_is_the_same_bytes_after_its_classes_were_copied(tmp_path):
    """copyreg leaves ``__slotnames__`` on a class the first time one of its instances is
    copied in a process; a model saved after that (inside ``perp tune``, a test session, a
    notebook) must be the bytes a fresh process saves."""
    import copy

    from perp_cli.policies.trpo_model import save_model

    artifact = ArtifactStore(RESULTS / "claims").open("pcp", "pcp-d20-96fcf445fb3c")
    model = pcp.load_model(artifact)
    classes = [c for obj in (model.policy, model.rollout_buffer) for c in type(obj).__mro__]
    for cls in classes:
        if "__slotnames__" in cls.__dict__:
            delattr(cls, "__slotnames__")
    save_model(model, tmp_path / "fresh.zip")
    copy.deepcopy(model.policy), copy.deepcopy(model.rollout_buffer)
    assert any("__slotnames__" in c.__dict__ for c in classes)  # the copy left its mark
    save_model(model, tmp_path / "after_copies.zip")
    assert (tmp_path / "fresh.zip").read_bytes() == (tmp_path / "after_copies.zip").read_bytes()
