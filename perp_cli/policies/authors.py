"""The authors' released PCPs (GitHub ``thehcalab-uiuc/PeRP``) as frozen advisors on perp's ring.

What it is for: checking perp's ring against the policies the paper's numbers came from
(design §1.5 and §10), and letting ``perp import-pcp`` keep one in the store as a ``pcp``
artifact. A release is ``DIR/hc_<δ>/model-<N>.pth`` (+ ``config.yaml``); each
checkpoint is a dict ``{"step", "net", "opt"}`` whose ``net["p_head.*"]`` is the policy:
Linear(3, 64)–Tanh–Linear(64, 64)–Tanh–Linear(64, 18), logits over 18 advised speeds
``i · 35/17`` m/s, trained on the observation ``clip([v_ego/35, v_leader/35, gap/654], 0, 1)
· 2 − 1`` with ``gap`` libsumo's ``getLeader`` distance (the bumper-to-bumper headway less the
ego's minGap) and actions sampled from ``softmax(logits)``.

What it must not do: ship or copy the weights (the authors' code and weights carry no
licence, so perp never distributes them: a user brings their own copy of the release), or
unpickle code. A checkpoint is read only with ``torch.load(weights_only=True)``, which
restores tensors and plain containers and refuses anything else; perp's own copy inside an
artifact is a plain ``.npz`` read with ``allow_pickle=False``. The forward pass runs in
numpy (``MLPActor``), so advising costs microseconds and pickles cheaply into workers.
"""

from __future__ import annotations

import io
import math
import re
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from perp_cli.errors import ArtifactError, UserError
from perp_cli.names import PCP_LEVELS, pcp_speed
from perp_cli.policies.mlp import MLPActor

if TYPE_CHECKING:
    from perp_cli.config import ScenarioConfig
    from perp_cli.store import Artifact

#: The policy head's tensors and their shapes, in forward order (Linear layers 0, 2, 4).
LAYER_SHAPES: dict[str, tuple[int, ...]] = {
    "p_head.0.weight": (64, 3),
    "p_head.0.bias": (64,),
    "p_head.2.weight": (64, 64),
    "p_head.2.bias": (64,),
    "p_head.4.weight": (PCP_LEVELS, 64),
    "p_head.4.bias": (PCP_LEVELS,),
}
#: The scales of the authors' observation: their ``max_speed`` and ``circumference_max``
#: (the released config.yaml), fixed by their training whatever ring perp simulates.
SPEED_SCALE = 35.0
GAP_SCALE = 654.0
#: Their advice: action i is i · 35/17 m/s (``max_speed`` 35, ``n_actions`` 18).
MAX_ADVICE = 35.0
#: The file a ``pcp`` artifact of source "authors" keeps the policy head in.
WEIGHTS_FILE = "authors_pcp.npz"

_HOLD_DIR = re.compile(r"hc_(\d+)")
_CHECKPOINT = re.compile(r"model-(\d+)\.pth")
#: A fixed zip timestamp: the same weights always give the same bytes (and sha256).
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)

Weights = dict[str, np.ndarray]


# --------------------------------------------------------------------------- the release


def find_release(directory: Path | str) -> dict[int, Path]:
    """Hold length δ → its checkpoint (the highest ``model-<N>.pth`` in ``hc_<δ>``)."""
    directory = Path(directory)
    expected = "folders hc_<hold length> holding model-<N>.pth, as in the authors' release"
    if not directory.is_dir():
        raise UserError(f"{directory} is not a directory: expected {expected}.")
    found: dict[int, Path] = {}
    for folder in sorted(directory.iterdir()):
        match = _HOLD_DIR.fullmatch(folder.name)
        if match is None or not folder.is_dir():
            continue
        checkpoints = {
            int(m.group(1)): path
            for path in folder.iterdir()
            if (m := _CHECKPOINT.fullmatch(path.name)) and path.is_file()
        }
        if not checkpoints:
            raise UserError(f"{folder} holds no model-<N>.pth: expected {expected}.")
        found[int(match.group(1))] = checkpoints[max(checkpoints)]
    if not found:
        raise UserError(f"{directory} holds no hc_<hold length> folder: expected {expected}.")
    return dict(sorted(found.items()))


def read_checkpoint(path: Path | str) -> Weights:
    """The policy head of one of the authors' ``model-<N>.pth``, as float32 numpy arrays."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path} does not exist: expected one of the authors' model-<N>.pth.")
    try:
        checkpoint = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises pickle, zip, EOF or runtime errors for a bad file
        raise UserError(
            f"{path} is not a readable PyTorch checkpoint ({type(exc).__name__}): expected "
            "one of the authors' model-<N>.pth files."
        ) from None
    net = checkpoint.get("net") if isinstance(checkpoint, dict) else None
    if not isinstance(net, dict):
        raise UserError(
            f"{path} is not one of the authors' checkpoints: expected a dict with the "
            "network's tensors under 'net'."
        )
    weights = {
        name: value.detach().to(torch.float32).numpy().copy()
        if isinstance(value, torch.Tensor)
        else value
        for name, value in net.items()
        if name in LAYER_SHAPES
    }
    return _checked(weights, path)


def _checked(weights: dict[str, Any], source: Path | str) -> Weights:
    """``weights`` if it is the policy head (names, shapes, finite values), else UserError."""
    missing = [name for name in LAYER_SHAPES if name not in weights]
    if missing:
        raise UserError(
            f"{source} has no {', '.join(missing)}: expected the authors' policy head "
            f"({', '.join(LAYER_SHAPES)})."
        )
    checked = {}
    for name, shape in LAYER_SHAPES.items():
        value = weights[name]
        if not isinstance(value, np.ndarray) or value.dtype.kind != "f":
            raise UserError(f"{source}: {name} is not an array of floats.")
        if value.shape != shape:
            raise UserError(
                f"{source}: {name} has shape {tuple(value.shape)}, expected {shape} (the "
                "authors' Linear(3, 64)–Linear(64, 64)–Linear(64, 18) policy head)."
            )
        if not np.all(np.isfinite(value)):
            raise UserError(f"{source}: {name} holds non-finite values.")
        checked[name] = value.astype(np.float32)
    return checked


# --------------------------------------------------------------------------- perp's copy


def save_weights(weights: Weights, path: Path | str) -> None:
    """Write the policy head as an ``.npz`` (what a ``pcp`` artifact of the authors' keeps).

    An ``.npz``, not ``torch.save``: it reads back without torch, ``numpy.load`` with
    ``allow_pickle=False`` can never run code, and written with a fixed zip timestamp
    (``numpy.savez`` stamps the current time) the same weights always give the same bytes.
    """
    weights = _checked(dict(weights), Path(path))
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as archive:
        for name, value in weights.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.ascontiguousarray(value), allow_pickle=False)
            entry = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            archive.writestr(entry, buffer.getvalue())


def load_weights(path: Path | str) -> Weights:
    """The policy head written by ``save_weights``; a bad file is a UserError naming it."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            weights = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise UserError(
            f"{path} cannot be read as perp's copy of an authors' PCP ({type(exc).__name__}): "
            "import the release again."
        ) from None
    return _checked(weights, path)


# --------------------------------------------------------------------------- the advisor


class AuthorsPCPAdvisor:
    """``advisor(s) -> advised speed`` with one of the authors' PCPs; ``.action(s) -> i``.

    ``s`` is perp's normalised state ``(v_ego/v_max, v_leader/v_max, headway/circumference)``
    clipped to [0, 1] (``RingEnv``'s observation); it is turned back into metres and m/s and
    then into the authors' observation. Sampled from ``softmax(logits)`` as the authors ran
    it (seeded, ``numpy.random.default_rng(seed)``) unless ``sample=False`` (argmax). The
    advice is ``i · 35/17`` m/s, the authors' levels: with ``action="pcp"``, ``RingEnv``
    advises the same only when ``scenario.max_speed`` is 35 (the default); otherwise pass
    ``advisor(s)`` with ``action="speed"``.
    """

    def __init__(
        self,
        weights: Weights,
        *,
        v_max: float,
        circumference: float,
        ego_min_gap: float,
        sample: bool = True,
        seed: int | None = None,
    ) -> None:
        weights = _checked(dict(weights), "the weights given")
        for name, value in (("v_max", v_max), ("circumference", circumference)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        self.actor = MLPActor(
            [(weights[f"p_head.{i}.weight"], weights[f"p_head.{i}.bias"]) for i in (0, 2, 4)],
            "tanh",
        )
        self.v_max = float(v_max)
        self.circumference = float(circumference)
        self.ego_min_gap = float(ego_min_gap)
        self.sample = bool(sample)
        self._rng = np.random.default_rng(seed)

    @classmethod
    def for_scenario(
        cls,
        weights: Weights,
        scenario: ScenarioConfig,
        *,
        sample: bool = True,
        seed: int | None = None,
    ) -> AuthorsPCPAdvisor:
        """The advisor for observations of ``scenario``'s ring."""
        return cls(
            weights,
            v_max=scenario.max_speed,
            circumference=scenario.circumference,
            ego_min_gap=scenario.ego_min_gap,
            sample=sample,
            seed=seed,
        )

    def reseed(self, seed: int) -> None:
        """Restart the sampling stream: evaluation does so per rollout, so that a sampled
        policy's advice depends on the rollout's seed, never on which process ran it."""
        self._rng = np.random.default_rng(seed)

    def observation(self, state: np.ndarray) -> np.ndarray:
        """The authors' observation, in [-1, 1], of perp's normalised state."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)[:3]
        v_ego, v_leader = s[0] * self.v_max, s[1] * self.v_max
        # perp's headway is bumper to bumper; getLeader's distance also leaves out minGap.
        gap = s[2] * self.circumference - self.ego_min_gap
        raw = np.array([v_ego / SPEED_SCALE, v_leader / SPEED_SCALE, gap / GAP_SCALE])
        return (np.clip(raw, 0.0, 1.0) * 2.0 - 1.0).astype(np.float32)

    def logits(self, state: np.ndarray) -> np.ndarray:
        return self.actor(self.observation(state))

    def action(self, state: np.ndarray) -> int:
        logits = np.asarray(self.logits(state), dtype=np.float64)
        if not self.sample:
            return int(np.argmax(logits))
        p = np.exp(logits - logits.max())
        return int(self._rng.choice(len(p), p=p / p.sum()))

    def __call__(self, state: np.ndarray) -> float:
        return pcp_speed(self.action(state), MAX_ADVICE)


def load(
    artifact: Artifact,
    scenario: ScenarioConfig,
    *,
    sample: bool = True,
    seed: int | None = None,
) -> AuthorsPCPAdvisor:
    """The advisor of a ``pcp`` artifact imported from the authors' release."""
    try:
        weights = load_weights(artifact.file(WEIGHTS_FILE))
    except ArtifactError:
        raise
    except UserError as exc:
        raise ArtifactError(
            f"{artifact.kind} artifact {artifact.id}: {str(exc).rstrip('.')}; rebuild it with "
            f"`perp import-pcp DIR --delta {artifact.config.get('delta')} --force`."
        ) from None
    return AuthorsPCPAdvisor.for_scenario(weights, scenario, sample=sample, seed=seed)
