"""The LSTM variational autoencoder of the driver trait inference (design §5.2, paper §III-C).

The encoder reads a window of T ego states and gives the mean and log-variance of a
latent ``z ∈ R^l``; the decoder gets ``z`` at every step and reconstructs the window.
PeRP uses only the encoder, with ``z = mu``. This module defines the network and its
loss; training lives in ``training.py``.
"""

from __future__ import annotations

import torch
from torch import nn


class TraitVAE(nn.Module):
    """Encoder LSTM → (f_mu, f_logvar) → z; decoder LSTM fed z at every step → Linear → x̂."""

    def __init__(
        self, input_dim: int = 3, hidden_size: int = 32, latent_dim: int = 2, window: int = 20
    ) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.hidden_size = hidden_size
        self.latent_dim = latent_dim
        self.window = window
        self.encoder = nn.LSTM(input_dim, hidden_size, num_layers=1, batch_first=True)
        self.f_mu = nn.Linear(hidden_size, latent_dim)
        self.f_logvar = nn.Linear(hidden_size, latent_dim)
        self.decoder = nn.LSTM(latent_dim, hidden_size, num_layers=1, batch_first=True)
        self.f_dec = nn.Linear(hidden_size, input_dim)

    @property
    def model_config(self) -> dict[str, int]:
        """The constructor's arguments: what ``model.json`` stores beside the state_dict."""
        return {
            "input_dim": self.input_dim,
            "hidden_size": self.hidden_size,
            "latent_dim": self.latent_dim,
            "window": self.window,
        }

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` (B, T, input_dim) → ``(mu, logvar)``, each (B, latent_dim)."""
        _, (hidden, _) = self.encoder(x)
        last = hidden[-1]  # the final step's hidden state of the (only) layer
        return self.f_mu(last), self.f_logvar(last)

    def decode(self, z: torch.Tensor, steps: int) -> torch.Tensor:
        """``z`` (B, latent_dim) → ``x̂`` (B, steps, input_dim)."""
        repeated = z.unsqueeze(1).expand(-1, steps, -1)
        hidden, _ = self.decoder(repeated)
        return self.f_dec(hidden)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(x̂, mu, logvar)``; z is sampled while training and is ``mu`` in eval mode."""
        mu, logvar = self.encode(x)
        if self.training:
            # The paper writes z = mu + ε·exp(z_σ) with z_σ the log-variance; the standard
            # deviation is exp(logvar / 2), which is what the KL term below assumes.
            z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        else:
            z = mu
        return self.decode(z, x.shape[1]), mu, logvar


def vae_loss(
    x: torch.Tensor,
    x_hat: torch.Tensor,
    mu: torch.Tensor,
    logvar: torch.Tensor,
    beta_recon: float,
    beta_kl: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(total, recon_mse, kl)``: MSE over every value; KL(N(mu, σ²) ‖ N(0, 1)) summed over
    latent dimensions and averaged over the batch."""
    recon = torch.mean((x_hat - x) ** 2)
    kl = torch.mean(-0.5 * torch.sum(1.0 + logvar - mu**2 - torch.exp(logvar), dim=1))
    return beta_recon * recon + beta_kl * kl, recon, kl
