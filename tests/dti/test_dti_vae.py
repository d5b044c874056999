"""The trait VAE: network, loss, deterministic training, separability, figure and encoder."""

from __future__ import annotations

import hashlib
import pickle
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from perp_cli.config import TRAITS, DTIConfig
from perp_cli.dti import MODEL_CONFIG_FILE, MODEL_FILE, TraitEncoder, load, save_model
from perp_cli.dti.training import CURVE_COLUMNS, TrainResult, plot_latent, train_vae
from perp_cli.dti.vae import TraitVAE, vae_loss
from perp_cli.dti.windows import RolloutStates, arrays, windows_table
from perp_cli.errors import ArtifactError

# Training settings for seconds-long tests: the paper's lr 1e-4 and batch 16 need far more
# epochs than a unit test can afford; the network itself is the paper's.
FAST = DTIConfig(learning_rate=1e-2, batch_size=64, epochs=25, patience=5)


def standin_ego_states(trait_mu: float, steps: int, rng: np.random.Generator) -> np.ndarray:
    """Stand-in for a recorded rollout under PCP advice (no SUMO): the leader drives a slow
    wave, the advice copies the leader's speed and is held 20 steps, and the ego drives
    ``advice + N(trait_mu, 1)`` as the driver model does; the headway integrates the speed
    difference. States are scaled as design §3 (v/35, headway/640)."""
    period = rng.uniform(250, 400)
    phase = rng.uniform(0, 2 * np.pi)
    base = rng.uniform(6.5, 7.5)
    t = np.arange(steps)
    v_leader = base + np.sin(2 * np.pi * t / period + phase) + rng.normal(0, 0.2, steps)
    v_leader = np.clip(v_leader, 0, 35)
    advised = np.repeat(v_leader[::20], 20)[:steps]
    v_ego = np.clip(advised + rng.normal(trait_mu, 1.0, steps), 0, 35)
    headway = np.clip(rng.uniform(10, 20) + 0.1 * np.cumsum(v_leader - v_ego), 0.1, 60)
    return np.stack([v_ego / 35, v_leader / 35, headway / 640], axis=1)


def standin_dataset(per_trait: int, steps: int, stride: int, seed: int):
    rng = np.random.default_rng(seed)
    rollouts = [
        RolloutStates(
            r, TRAITS[r % 5], r % 5, 20, seed + r, standin_ego_states(TRAITS[r % 5], steps, rng)
        )
        for r in range(5 * per_trait)
    ]
    table = windows_table(rollouts, 20, stride, 0.2, seed, "dataset-standin")
    return (*arrays(table, "train"), *arrays(table, "val"))


@pytest.fixture(scope="module")
def small_data():
    return standin_dataset(per_trait=4, steps=60, stride=4, seed=1)


@pytest.fixture(scope="module")
def trained(small_data) -> TrainResult:
    return train_vae(
        *small_data, cfg=DTIConfig(learning_rate=1e-2, batch_size=64, epochs=6), seed=0
    )


class ArtifactStandIn:
    """Stand-in for a store artifact (pure logic): an id and files in a directory."""

    def __init__(self, artifact_id: str, directory: Path) -> None:
        self.id = artifact_id
        self.directory = directory

    def file(self, name: str) -> Path:
        return self.directory / name


# --------------------------------------------------------------------------- network


def test_shapes_and_z_is_mu_in_eval_mode() -> None:
    torch.manual_seed(0)
    model = TraitVAE(input_dim=3, hidden_size=32, latent_dim=2, window=20)
    x = torch.rand(7, 20, 3)
    mu, logvar = model.encode(x)
    assert mu.shape == logvar.shape == (7, 2)
    x_hat, mu2, _ = model(x)
    assert x_hat.shape == (7, 20, 3)
    torch.testing.assert_close(mu, mu2)
    model.eval()
    first, _, _ = model(x)
    second, _, _ = model(x)
    torch.testing.assert_close(first, second)  # z = mu: no noise in eval mode
    torch.testing.assert_close(first, model.decode(mu, 20))
    model.train()
    sampled, _, _ = model(x)
    assert not torch.allclose(sampled, first)  # z is sampled while training


def test_loss_terms() -> None:
    x = torch.zeros(4, 20, 3)
    x_hat = torch.full((4, 20, 3), 0.5)
    zero = torch.zeros(4, 2)
    total, recon, kl = vae_loss(x, x_hat, zero, zero, beta_recon=1.0, beta_kl=1e-4)
    assert recon.item() == pytest.approx(0.25)
    assert kl.item() == pytest.approx(0.0)  # N(0, 1) is the prior
    mu = torch.ones(4, 2)
    total, _, kl = vae_loss(x, x_hat, mu, zero, beta_recon=2.0, beta_kl=0.5)
    assert kl.item() == pytest.approx(1.0)  # ½·Σ mu² over 2 dims
    assert total.item() == pytest.approx(2.0 * 0.25 + 0.5 * 1.0)
    assert torch.isfinite(total)


# --------------------------------------------------------------------------- training


def test_training_reduces_the_loss_and_reports_metrics(trained: TrainResult, small_data) -> None:
    curves = trained.curves
    assert list(curves.columns) == list(CURVE_COLUMNS)
    assert curves["epoch"].tolist() == list(range(1, len(curves) + 1))
    assert np.isfinite(curves.drop(columns="epoch").to_numpy()).all()
    assert curves["train_loss"].iloc[-1] < curves["train_loss"].iloc[0]
    assert curves["val_loss"].min() < curves["val_loss"].iloc[0]
    train_x, _, val_x, val_y = small_data
    assert trained.val_latents.shape == (len(val_x), 2)
    assert trained.train_latents.shape == (len(train_x), 2)
    np.testing.assert_array_equal(trained.val_labels, val_y)
    assert trained.model_config == {
        "input_dim": 3,
        "hidden_size": 32,
        "latent_dim": 2,
        "window": 20,
    }
    metrics = trained.metrics
    for key in (
        "val_recon_mse",
        "val_kl",
        "knn_accuracy",
        "silhouette",
        "epochs_run",
        "best_epoch",
    ):
        assert key in metrics
    assert 0.0 <= metrics["knn_accuracy"] <= 1.0
    assert -1.0 <= metrics["silhouette"] <= 1.0
    assert metrics["val_recon_mse"] == pytest.approx(
        curves["val_recon"].iloc[trained.best_epoch - 1]
    )


def test_same_seed_same_weights_and_rng_left_alone(trained: TrainResult, small_data) -> None:
    rng_before = torch.random.get_rng_state()
    deterministic_before = torch.are_deterministic_algorithms_enabled()
    threads_before = torch.get_num_threads()
    again = train_vae(
        *small_data, cfg=DTIConfig(learning_rate=1e-2, batch_size=64, epochs=6), seed=0
    )
    assert torch.equal(torch.random.get_rng_state(), rng_before)
    assert torch.are_deterministic_algorithms_enabled() == deterministic_before
    assert torch.get_num_threads() == threads_before
    assert again.state_dict.keys() == trained.state_dict.keys()
    for name, value in trained.state_dict.items():
        assert torch.equal(value, again.state_dict[name]), name
    assert again.curves.equals(trained.curves)
    other = train_vae(
        *small_data, cfg=DTIConfig(learning_rate=1e-2, batch_size=64, epochs=1), seed=1
    )
    first = trained.state_dict["f_mu.weight"]
    assert not torch.equal(first, other.state_dict["f_mu.weight"])


def test_early_stopping_keeps_the_best_epoch(small_data) -> None:
    # An lr this large makes the validation loss bounce, so patience 2 ends training early.
    cfg = DTIConfig(learning_rate=0.2, batch_size=64, epochs=30, patience=2)
    result = train_vae(*small_data, cfg=cfg, seed=0)
    val_loss = result.curves["val_loss"].to_numpy()
    assert result.stopped_early
    assert result.best_epoch == int(np.argmin(val_loss)) + 1
    assert len(val_loss) == result.best_epoch + cfg.patience < cfg.epochs
    assert result.metrics["epochs_run"] == len(val_loss)
    # The kept weights are the best epoch's: re-scoring them gives that epoch's val loss.
    model = TraitVAE(**result.model_config)
    model.load_state_dict(result.state_dict)
    model.eval()
    val_x = torch.from_numpy(small_data[2])
    with torch.no_grad():
        total, _, _ = vae_loss(val_x, *model(val_x), cfg.beta_recon, cfg.beta_kl)
    assert total.item() == pytest.approx(val_loss[result.best_epoch - 1], rel=1e-5)


def test_on_epoch_reports_every_epoch(small_data) -> None:
    seen: list[tuple[int, dict]] = []
    cfg = DTIConfig(learning_rate=1e-2, batch_size=64, epochs=3)
    result = train_vae(*small_data, cfg=cfg, seed=0, on_epoch=lambda e, row: seen.append((e, row)))
    assert [e for e, _ in seen] == [1, 2, 3]
    assert seen[-1][1]["val_loss"] == result.curves["val_loss"].iloc[-1]


def test_latent_separates_standin_traits_better_than_chance() -> None:
    # 10 rollouts per trait, as the real-rollout check in tests/stages/test_collect_dti.py;
    # chance is 0.2.
    data = standin_dataset(per_trait=10, steps=100, stride=4, seed=0)
    result = train_vae(*data, cfg=FAST, seed=0)
    assert result.metrics["knn_accuracy"] > 0.4
    assert result.metrics["silhouette"] > 0.0


def test_knn_k_is_capped_at_the_train_size(small_data) -> None:
    train_x, train_y, val_x, val_y = small_data
    cfg = DTIConfig(learning_rate=1e-2, batch_size=64, epochs=1, knn_k=15)
    result = train_vae(train_x[:9], train_y[:9], val_x, val_y, cfg=cfg, seed=0)
    assert result.metrics["knn_k"] == 9
    single = train_vae(train_x, train_y, val_x[:5], np.zeros(5), cfg=cfg, seed=0)
    assert single.metrics["silhouette"] is None  # one trait: undefined, not a crash


# --------------------------------------------------------------------------- figure


def test_latent_figure_is_a_deterministic_png(trained: TrainResult, tmp_path: Path) -> None:
    first, second = tmp_path / "a.png", tmp_path / "b.png"
    for path in (first, second):
        plot_latent(trained.val_latents, trained.val_labels, TRAITS, path, "validation latents")
    data = first.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 5000
    assert data == second.read_bytes()
    assert b"matplotlib" not in data.lower()
    one_dim = tmp_path / "l1.png"
    plot_latent(trained.val_latents[:, :1], trained.val_labels, TRAITS, one_dim, "l = 1")
    assert one_dim.read_bytes().startswith(b"\x89PNG")


# --------------------------------------------------------------------------- encoder


def test_encoder_round_trip_pickles_and_gives_mu(
    trained: TrainResult, small_data, tmp_path: Path
) -> None:
    written = save_model(trained, tmp_path)
    assert sorted(p.name for p in written) == sorted([MODEL_FILE, MODEL_CONFIG_FILE])
    encoder = load(ArtifactStandIn("dti-0123456789ab", tmp_path))
    val_x = small_data[2]
    z = encoder(val_x[0])
    assert z.shape == (2,) and z.dtype == np.float32
    np.testing.assert_allclose(z, trained.val_latents[0], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(encoder(val_x[0]), z)  # z = mu: deterministic
    np.testing.assert_allclose(
        encoder.encode_batch(val_x), trained.val_latents, rtol=1e-5, atol=1e-6
    )
    copy = pickle.loads(pickle.dumps(encoder))
    np.testing.assert_array_equal(copy(val_x[0]), z)
    fresh = pickle.loads(pickle.dumps(TraitEncoder(trained.state_dict, trained.model_config)))
    np.testing.assert_array_equal(fresh(val_x[0]), z)
    with pytest.raises(ValueError):
        encoder(val_x[0][:10])


def test_same_training_gives_the_same_model_bytes(
    trained: TrainResult, small_data, tmp_path: Path
) -> None:
    again = train_vae(
        *small_data, cfg=DTIConfig(learning_rate=1e-2, batch_size=64, epochs=6), seed=0
    )
    save_model(trained, tmp_path / "a")
    save_model(again, tmp_path / "b")
    for name in (MODEL_FILE, MODEL_CONFIG_FILE):
        digests = {hashlib.sha256((tmp_path / d / name).read_bytes()).hexdigest() for d in "ab"}
        assert len(digests) == 1, name


def test_unloadable_model_names_artifact_and_file(trained: TrainResult, tmp_path: Path) -> None:
    save_model(trained, tmp_path)
    (tmp_path / MODEL_FILE).write_bytes(b"not a torch file")
    with pytest.raises(ArtifactError) as caught:
        load(ArtifactStandIn("dti-badbadbadbad", tmp_path))
    message = str(caught.value)
    assert "dti-badbadbadbad" in message and MODEL_FILE in message and ". " not in message


def test_weights_that_do_not_fit_the_config_are_an_artifact_error(
    trained: TrainResult, tmp_path: Path
) -> None:
    save_model(replace(trained, model_config={**trained.model_config, "hidden_size": 16}), tmp_path)
    with pytest.raises(ArtifactError) as caught:
        load(ArtifactStandIn("dti-mismatch0000", tmp_path))
    assert "dti-mismatch0000" in str(caught.value) and MODEL_CONFIG_FILE in str(caught.value)
    (tmp_path / MODEL_CONFIG_FILE).write_text("{not json")
    with pytest.raises(ArtifactError) as caught:
        load(ArtifactStandIn("dti-mismatch0000", tmp_path))
    assert MODEL_CONFIG_FILE in str(caught.value)


def test_importing_the_package_does_not_import_torch() -> None:
    code = "import sys, perp_cli.dti; assert 'torch' not in sys.modules, 'torch imported'"
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)
