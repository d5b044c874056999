"""Training the trait VAE (design §5.2) and scoring how well its latent separates the traits.

``train_vae`` fits on the train windows, stops early on the validation loss, keeps the
best epoch's weights and reports the validation reconstruction MSE and KL, plus what the
paper only showed as a picture: a k-NN trait accuracy (fit on train latents, scored on
validation latents) and the silhouette score of the validation latents by trait.

Training is deterministic on CPU for a given seed and data: the seed drives torch's
generator (inside a forked RNG state, so the caller's stream is untouched), batches are
drawn by a seeded ``torch.Generator``, and deterministic algorithms are enforced for the
duration of training only. Nothing here reads or writes files except ``plot_latent``.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch

from perp_cli.config import DTIConfig
from perp_cli.dti.figures import plot_latent
from perp_cli.dti.vae import TraitVAE, vae_loss

__all__ = ["CURVE_COLUMNS", "TrainResult", "encode_mu", "plot_latent", "train_vae"]

CURVE_COLUMNS: tuple[str, ...] = (
    "epoch",
    "train_loss",
    "train_recon",
    "train_kl",
    "val_loss",
    "val_recon",
    "val_kl",
)
# Windows per forward pass when only evaluating; memory, not results, depends on it.
_EVAL_BATCH = 4096


@dataclass
class TrainResult:
    """What one training run produced; the best validation epoch's weights are kept."""

    state_dict: dict[str, torch.Tensor]
    model_config: dict[str, int]  # TraitVAE's constructor arguments
    curves: pd.DataFrame  # one row per epoch run, columns CURVE_COLUMNS
    best_epoch: int  # 1-based epoch whose weights are kept
    stopped_early: bool
    val_latents: np.ndarray  # (n_val, latent_dim) float32, z = mu
    val_labels: np.ndarray  # (n_val,) trait index
    train_latents: np.ndarray  # (n_train, latent_dim) float32, z = mu
    train_labels: np.ndarray  # (n_train,) trait index
    metrics: dict[str, float | int | None] = field(default_factory=dict)


def train_vae(
    train_x: np.ndarray,
    train_y: np.ndarray,
    val_x: np.ndarray,
    val_y: np.ndarray,
    cfg: DTIConfig,
    seed: int,
    on_epoch: Callable[[int, dict[str, float]], None] | None = None,
) -> TrainResult:
    """Train a TraitVAE on ``train_x`` (n, T, d) with early stopping on ``val_x``.

    ``train_y`` / ``val_y`` (trait indices) are used only to score the latent, never in
    training: the VAE is unsupervised. ``on_epoch(epoch, row)`` is called after every
    epoch with that epoch's row of the loss curves (for progress bars).
    """
    train_x = _as_windows(train_x, "train_x")
    val_x = _as_windows(val_x, "val_x", like=train_x)
    train_y = np.asarray(train_y, dtype=np.int64).reshape(-1)
    val_y = np.asarray(val_y, dtype=np.int64).reshape(-1)
    if len(train_y) != len(train_x) or len(val_y) != len(val_x):
        raise ValueError("every window needs exactly one trait label")
    _, window, input_dim = train_x.shape

    # One thread, as TRPO: a 32-unit LSTM gains nothing from intra-op threads, and beside
    # SUMO on every core two of them made an epoch four times slower (14 s against 55 s on
    # this 2-core machine); one thread also fixes the float reductions, so the weights.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _train(train_x, train_y, val_x, val_y, cfg, seed, on_epoch, window, input_dim)
    finally:
        torch.set_num_threads(threads)


def _train(train_x, train_y, val_x, val_y, cfg, seed, on_epoch, window, input_dim):
    with torch.random.fork_rng(devices=[]), _deterministic_algorithms():
        torch.manual_seed(seed)
        model = TraitVAE(input_dim, cfg.hidden_size, cfg.latent_dim, window)
        # One multi-tensor update of all ten parameters per step instead of a Python loop over
        # them (torch's default on the CPU): the same arithmetic, so the same weights to the
        # bit (bench/dti_training.py checks), and a few per cent less time.
        optimiser = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate, foreach=True)
        batches = torch.Generator().manual_seed(seed)
        train_t = torch.from_numpy(train_x)
        val_t = torch.from_numpy(val_x)

        rows: list[dict[str, float]] = []
        best_loss = math.inf
        best_state: dict[str, torch.Tensor] | None = None
        best_epoch = 0
        epochs_without_gain = 0
        stopped_early = False
        for epoch in range(1, cfg.epochs + 1):
            train_loss, train_recon, train_kl = _train_epoch(
                model, optimiser, train_t, cfg, batches
            )
            val_loss, val_recon, val_kl = _evaluate(model, val_t, cfg)
            row = {
                "epoch": epoch,
                "train_loss": train_loss,
                "train_recon": train_recon,
                "train_kl": train_kl,
                "val_loss": val_loss,
                "val_recon": val_recon,
                "val_kl": val_kl,
            }
            rows.append(row)
            if on_epoch is not None:
                on_epoch(epoch, dict(row))
            if best_state is None or val_loss < best_loss:
                best_loss = val_loss
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
                best_epoch = epoch
                epochs_without_gain = 0
            else:
                epochs_without_gain += 1
                if epochs_without_gain >= cfg.patience:
                    stopped_early = epoch < cfg.epochs
                    break

        assert best_state is not None  # cfg.epochs ≥ 1 runs at least one epoch
        model.load_state_dict(best_state)
        train_latents = encode_mu(model, train_x)
        val_latents = encode_mu(model, val_x)

    curves = pd.DataFrame(rows, columns=list(CURVE_COLUMNS)).astype({"epoch": "int64"})
    best_row = rows[best_epoch - 1]
    metrics: dict[str, float | int | None] = {
        "val_recon_mse": float(best_row["val_recon"]),
        "val_kl": float(best_row["val_kl"]),
        **separability(train_latents, train_y, val_latents, val_y, cfg.knn_k),
        "epochs_run": len(rows),
        "best_epoch": best_epoch,
    }
    return TrainResult(
        state_dict=best_state,
        model_config=model.model_config,
        curves=curves,
        best_epoch=best_epoch,
        stopped_early=stopped_early,
        val_latents=val_latents,
        val_labels=val_y,
        train_latents=train_latents,
        train_labels=train_y,
        metrics=metrics,
    )


def separability(
    train_latents: np.ndarray,
    train_labels: np.ndarray,
    val_latents: np.ndarray,
    val_labels: np.ndarray,
    knn_k: int,
) -> dict[str, float | int | None]:
    """k-NN trait accuracy (fit on train, scored on val) and the val silhouette score.

    k is capped at the number of train latents; the silhouette is None when the val
    latents hold fewer than two traits (or every window is its own trait), where it is
    undefined.
    """
    from sklearn.metrics import silhouette_score
    from sklearn.neighbors import KNeighborsClassifier

    k = min(knn_k, len(train_latents))
    knn = KNeighborsClassifier(n_neighbors=k).fit(train_latents, train_labels)
    accuracy = float(knn.score(val_latents, val_labels))
    n_traits = len(np.unique(val_labels))
    silhouette = (
        float(silhouette_score(val_latents, val_labels))
        if 2 <= n_traits <= len(val_labels) - 1
        else None
    )
    return {"knn_accuracy": accuracy, "knn_k": k, "silhouette": silhouette}


def infer_traits(
    train_latents: np.ndarray,
    train_labels: np.ndarray,
    latents: np.ndarray,
    traits: Sequence[float],
    knn_k: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The trait a window's latent says (a driver the DTI was not trained on: a person's
    drive): the k-NN of ``separability`` fit on the train latents, per window its share of
    each trait and the mean trait by those shares (m/s). Returns (shares (n, traits),
    inferred (n,))."""
    from sklearn.neighbors import KNeighborsClassifier

    k = min(knn_k, len(train_latents))
    knn = KNeighborsClassifier(n_neighbors=k).fit(train_latents, train_labels)
    shares = np.zeros((len(latents), len(traits)))
    if len(latents):
        shares[:, knn.classes_] = knn.predict_proba(latents)
    return shares, shares @ np.asarray(traits, dtype=np.float64)


def encode_mu(model: TraitVAE, x: np.ndarray) -> np.ndarray:
    """``mu`` of every window in ``x`` (n, T, d) as float32 (n, latent_dim)."""
    was_training = model.training
    model.eval()
    out = []
    with torch.inference_mode():
        for start in range(0, len(x), _EVAL_BATCH):
            chunk = torch.from_numpy(np.ascontiguousarray(x[start : start + _EVAL_BATCH]))
            out.append(model.encode(chunk)[0].numpy())
    model.train(was_training)
    if not out:
        return np.empty((0, model.latent_dim), np.float32)
    return np.concatenate(out).astype(np.float32, copy=False)


# --------------------------------------------------------------------------- internals


def _train_epoch(
    model: TraitVAE,
    optimiser: torch.optim.Optimizer,
    x: torch.Tensor,
    cfg: DTIConfig,
    batches: torch.Generator,
) -> tuple[float, float, float]:
    """One pass over ``x`` in shuffled batches; window-weighted mean (loss, recon, kl)."""
    model.train()
    order = torch.randperm(len(x), generator=batches)
    sums = np.zeros(3)
    for start in range(0, len(x), cfg.batch_size):
        batch = x[order[start : start + cfg.batch_size]]
        x_hat, mu, logvar = model(batch)
        total, recon, kl = vae_loss(batch, x_hat, mu, logvar, cfg.beta_recon, cfg.beta_kl)
        optimiser.zero_grad(set_to_none=True)
        total.backward()
        optimiser.step()
        sums += len(batch) * np.array([total.item(), recon.item(), kl.item()])
    loss, recon_mean, kl_mean = sums / len(x)
    return float(loss), float(recon_mean), float(kl_mean)


def _evaluate(model: TraitVAE, x: torch.Tensor, cfg: DTIConfig) -> tuple[float, float, float]:
    """Validation (loss, recon, kl) with z = mu, so that it does not depend on noise."""
    model.eval()
    sums = np.zeros(3)
    with torch.inference_mode():
        for start in range(0, len(x), _EVAL_BATCH):
            batch = x[start : start + _EVAL_BATCH]
            x_hat, mu, logvar = model(batch)
            total, recon, kl = vae_loss(batch, x_hat, mu, logvar, cfg.beta_recon, cfg.beta_kl)
            sums += len(batch) * np.array([total.item(), recon.item(), kl.item()])
    model.train()
    loss, recon_mean, kl_mean = sums / len(x)
    return float(loss), float(recon_mean), float(kl_mean)


def _as_windows(x: np.ndarray, name: str, like: np.ndarray | None = None) -> np.ndarray:
    # A copy: torch needs writable memory, and Arrow-backed arrays are read-only.
    x = np.array(x, dtype=np.float32, order="C")
    if x.ndim != 3 or len(x) == 0:
        raise ValueError(f"{name} must be a non-empty (n, T, d) array, got shape {x.shape}")
    if like is not None and x.shape[1:] != like.shape[1:]:
        raise ValueError(f"{name} windows are {x.shape[1:]}, train windows {like.shape[1:]}")
    return x


@contextlib.contextmanager
def _deterministic_algorithms() -> Iterator[None]:
    """Enforce deterministic kernels while training, then restore the caller's setting."""
    previous = torch.are_deterministic_algorithms_enabled()
    previous_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous, warn_only=previous_warn)
