"""What every stage is handed: the resolved config, the store and how to behave.

Stages take a ``Run`` instead of CLI arguments so that they can be called from Python (tests,
notebooks, benchmarks) exactly as the CLI calls them.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from perp_cli.config import PerpConfig
from perp_cli.store import ArtifactStore

#: Where the presets live: ``experiments/`` at the top of the source tree.
EXPERIMENTS_DIR = Path(__file__).resolve().parents[2] / "experiments"
#: The tiny scale every ``--quick`` layers in (CI's whole pipeline in minutes).
QUICK_CONFIG = EXPERIMENTS_DIR / "quick.toml"
#: The trained artifacts of the paper-scale run, shipped with the repository.
SHIPPED_STORE = EXPERIMENTS_DIR / "results" / "paper"
#: The claims study's artifacts (``perp study experiments/claims.toml``), shipped beside it.
SHIPPED_CLAIMS_STORE = EXPERIMENTS_DIR / "results" / "claims"
#: The penetration study's (``perp study experiments/penetration.toml``): several advised cars.
SHIPPED_PENETRATION_STORE = EXPERIMENTS_DIR / "results" / "penetration"
#: The headroom study's (``perp study experiments/headroom.toml``): what advice could do.
SHIPPED_HEADROOM_STORE = EXPERIMENTS_DIR / "results" / "headroom"
#: The tuned recipe's searches and SUMO judging, the claims study under it, and the
#: robustness study's evals (``experiments/results/{tune,tuned,claims-tuned,robustness}``).
SHIPPED_LATER_STORES = tuple(
    EXPERIMENTS_DIR / "results" / name for name in ("tune", "tuned", "claims-tuned", "robustness")
)


def shipped_stores() -> list[Path]:
    """The shipped stores, or others from ``PERP_SHIPPED_STORE`` (paths joined by the OS's
    path separator; empty: none at all)."""
    override = os.environ.get("PERP_SHIPPED_STORE")
    if override is not None:
        return [Path(p) for p in override.split(os.pathsep) if p]
    return [
        SHIPPED_STORE,
        SHIPPED_CLAIMS_STORE,
        SHIPPED_PENETRATION_STORE,
        SHIPPED_HEADROOM_STORE,
        *SHIPPED_LATER_STORES,
    ]


def open_store(root: Path, shipped: bool = True) -> ArtifactStore:
    """The user's store at ``root`` with the shipped store as a read-only layer under it
    (unless ``shipped`` is False): every lookup finds a shipped artifact by its id, what is
    built goes to ``root``, and the first read from the layer is said once on stderr."""
    layers = [layer for layer in shipped_stores() if layer.is_dir()] if shipped else []

    def said_once(used: Path) -> None:
        print(
            f"reading artifacts from the shipped store {used} (read-only; --no-shipped "
            "leaves it out)",
            file=sys.stderr,
            flush=True,
        )

    return ArtifactStore(root, read_only=layers, on_read_only=said_once)


@dataclass
class Run:
    cfg: PerpConfig
    store: ArtifactStore
    progress: bool = False
    verbose: bool = False
    force: bool = False
    build_missing: bool = False
    command: list[str] = field(default_factory=lambda: ["perp", *sys.argv[1:]])
    #: The options that made this config and store, as the user gave them (``--config``,
    #: ``--set``, ``--seed``, ``--quick``, ``--artifacts``, ``--no-shipped``), shell-quoted:
    #: a hint naming another command adds them, so that the command pasted builds the
    #: artifact of *this* config (``pipeline.command``). A command's own flags (``--rollouts``)
    #: are not among them: each sets its command's own section, which no input's id reads.
    flags: tuple[str, ...] = ()
    #: Called with each training-curve row and the model before that iteration's update
    #: (``perp tune``'s pruner scores it); it changes nothing trained.
    observe_training: Callable[[dict, Any], None] | None = None

    def log(self, message: str) -> None:
        """A line for the user on stderr (stdout is for tables and ids)."""
        print(message, file=sys.stderr, flush=True)

    def debug(self, message: str) -> None:
        if self.verbose:
            self.log(message)
