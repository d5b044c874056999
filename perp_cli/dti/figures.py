"""The latent-space figure of the trait VAE (the paper's Fig. "vae_latent").

Validation latents as a scatter coloured by the trait mean, one legend entry per trait.
It draws on a private Agg canvas, never pyplot, so it sets no global backend and leaves
no open figures; the PNG carries no software or date metadata, so the same latents give
the same bytes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def plot_latent(
    latents: np.ndarray,
    labels: np.ndarray,
    traits: Sequence[float],
    path: Path,
    title: str,
    drives: Mapping[str, tuple[np.ndarray, float]] | None = None,
) -> None:
    """Scatter ``latents`` (n, l) coloured by ``traits[labels]`` and save it as PNG at ``path``.

    With l > 2 the first two dimensions are drawn; with l = 1 the trait mean is the
    vertical axis. ``drives`` (a person's drives, ``dti.drives``): per label the latents of
    its windows and the trait inferred from them, drawn over the traits in black and grey.
    """
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    z = np.asarray(latents, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    if z.ndim != 2 or z.shape[1] < 1 or len(z) != len(labels):
        raise ValueError(f"latents {z.shape} and labels {labels.shape} do not match")
    trait_values = np.asarray(traits, dtype=np.float64)

    # A diverging map: slower-than-advised drivers blue, faster red, as a signed offset.
    cmap = colormaps["coolwarm"]
    palette = [cmap(i / max(len(trait_values) - 1, 1)) for i in range(len(trait_values))]
    colours = np.array([palette[i] for i in labels]).reshape(-1, 4)

    # A fixed shuffle draws the traits interleaved, so the last one plotted hides none.
    order = np.random.default_rng(0).permutation(len(z))
    x_values = z[order, 0]
    if z.shape[1] >= 2:
        y_values, y_label = z[order, 1], "$z_2$"
    else:
        y_values, y_label = trait_values[labels[order]], "driver trait (mean offset, m/s)"

    figure = Figure(figsize=(6.0, 5.0), dpi=120)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.scatter(x_values, y_values, c=colours[order], s=6, alpha=0.6, linewidths=0)
    handles = [
        Line2D([], [], marker="o", linestyle="", color=palette[i], label=f"{value:+g}")
        for i, value in enumerate(trait_values)
        if np.any(labels == i)
    ]
    if drives:
        handles += _drives(axes, drives, Line2D)
    axes.legend(
        handles=handles, title="driver trait (mean offset, m/s)", loc="best", fontsize="small"
    )
    suffix = f" (dims 1–2 of {z.shape[1]})" if z.shape[1] > 2 else ""
    axes.set_title(title + suffix)
    axes.set_xlabel("$z_1$")
    axes.set_ylabel(y_label)
    axes.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(Path(path), format="png", metadata={"Software": None})


def _drives(axes, drives: Mapping[str, tuple[np.ndarray, float]], line) -> list:
    """The drives' windows over the traits (a marker each, in greys) and their legend."""
    markers = ("X", "P", "D", "^", "s")
    handles = []
    for i, (label, (latents, inferred)) in enumerate(drives.items()):
        z = np.asarray(latents, dtype=np.float64)
        grey = str(0.45 * i / max(len(drives) - 1, 1))
        marker = markers[i % len(markers)]
        y = z[:, 1] if z.shape[1] >= 2 else np.full(len(z), inferred)
        axes.scatter(z[:, 0], y, marker=marker, s=22, color=grey, linewidths=0, alpha=0.8)
        handles.append(
            line(
                [],
                [],
                marker=marker,
                linestyle="",
                color=grey,
                label=f"{label} (inferred {inferred:+.1f})",
            )
        )
    return handles
