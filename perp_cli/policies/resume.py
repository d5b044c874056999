"""Resume checkpoints of a TRPO training (design §8.3): what one holds, how it is written
between two iterations, and how a rerun puts it back.

With ``Checkpoints`` (one env only) the training writes, every ``every`` iterations,
everything it needs to go on as if it had never stopped: the model's weights and optimizer
state, its counters, last observation and episode buffers, the python, numpy and torch RNG
states, the env's (the entropy its current episode was reset with, the state of its
``np_random`` and the actions of that episode so far: ``EpisodeTracker``), the curve rows
and the TensorBoard files. A rerun builds the model from the config as a fresh training
does, puts that state back, rebuilds the env's episode, and trains the remaining
iterations: the same ``model.zip`` bytes and curve as an uninterrupted run. The file holds
data only, never a pickle (``perp_cli.policies.checkpoint``): its ids are predictable, so
anyone able to write into the store could plant one. This module must not decide what is
trained: ``perp_cli.policies.trpo`` does, and calls it.
"""

from __future__ import annotations

import random
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from perp_cli.policies import checkpoint
from perp_cli.store.manifest_rules import file_path_problem, inside

if TYPE_CHECKING:
    from perp_cli.config import TRPOConfig

#: The payload's format; a checkpoint of any other is trained over, never resumed.
FORMAT = 2

Unusable = checkpoint.Unusable


@dataclass
class Checkpoints:
    """Resume checkpoints of one training: ``path`` is rewritten atomically every ``every``
    iterations (and once at the end); ``label`` names the training in log lines ("pcp
    pcp-d20-…"); ``code`` is a fingerprint of the code a checkpoint must have been written
    by to be resumed (``perp_cli.store.versions.fingerprint``)."""

    path: Path
    every: int
    label: str
    log: Callable[[str], None]
    code: dict[str, str] = field(default_factory=dict)


def writer_for(
    checkpoints: Checkpoints | None, settings: TRPOConfig, venv, *, n_steps: int, seed: int,
    tensorboard_dir: Path | None,
) -> CheckpointWriter | None:  # fmt: skip
    """The writer of a training's ``checkpoints``, or None (said in a log line) where the
    training cannot be resumed: on the twin, or with more than one env."""
    if checkpoints is None:
        return None
    n_envs = venv.num_envs
    if settings.backend == "twin":
        checkpoints.log(
            f"{checkpoints.label}: no resume checkpoints on the twin (a twin training takes "
            "minutes): if it is interrupted, it starts again from scratch."
        )
        return None
    if n_envs > 1:
        checkpoints.log(
            f"{checkpoints.label}: no resume checkpoints with n_envs = {n_envs} (only with 1): "
            "if this training is interrupted, it starts again from scratch."
        )
        return None
    # What a checkpoint must have been written for, besides the artifact id of its directory.
    identity = {"code": checkpoints.code, "n_steps": n_steps, "n_envs": n_envs,
                "iterations": settings.iterations, "seed": seed}  # fmt: skip
    return CheckpointWriter(checkpoints, identity, tensorboard_dir, venv.unwrapped.envs[0])


def read(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(payload, parameters)`` of a checkpoint file of this format; ``Unusable`` else."""
    payload, parameters = checkpoint.read(path)
    if payload.get("format") != FORMAT:
        raise Unusable("of another format")
    return payload, parameters


def _model_state(model) -> dict[str, Any]:
    """What of a TRPO changes while it trains, besides its weights (``get_parameters``):
    every other attribute the saved zip holds is the constructor's, or the env's."""
    return {
        "num_timesteps": int(model.num_timesteps),
        # Set by learn(): a finished trial that is only reloaded must still save it.
        "total_timesteps": int(model._total_timesteps),
        "episode_num": int(model._episode_num),
        "n_updates": int(model._n_updates),
        "progress_remaining": float(model._current_progress_remaining),
        "last_obs": np.asarray(model._last_obs),
        "last_episode_starts": np.asarray(model._last_episode_starts),
        # The curve's mean episode reward reads the buffer (an iteration may end no episode).
        "ep_info_buffer": list(model.ep_info_buffer),
        "ep_success_buffer": list(model.ep_success_buffer),
    }


class EpisodeTracker:
    """What the one env's current episode is, to rebuild it on resume: the entropy its reset
    drew, the state of ``np_random`` since, and the actions taken in it so far.

    A reset draws its entropy with ``np_random.integers(0, 2**63)`` (``RingEnv.reset``); the
    draw is replayed on a copy of the state before it, and checked against the state after.
    An env whose ``np_random`` moves any other way cannot be tracked: no checkpoint then.
    """

    def __init__(self, env, entropy: int | None = None, actions: list | None = None) -> None:
        self.env = env
        self.entropy = entropy
        self.actions: list[np.ndarray] = list(actions or [])
        self.rng_state = env.np_random.bit_generator.state
        self.trackable = True

    def step(self, action: np.ndarray, done: bool) -> None:
        if not done:
            self.actions.append(np.array(action, copy=True))
            return
        replay = np.random.Generator(type(self.env.np_random.bit_generator)())
        replay.bit_generator.state = self.rng_state
        entropy = int(replay.integers(0, 2**63))
        now = self.env.np_random.bit_generator.state
        if replay.bit_generator.state != now:
            self.trackable = False
        self.entropy, self.rng_state, self.actions = entropy, now, []

    def state(self) -> dict[str, Any] | None:
        if not self.trackable or self.entropy is None:
            return None
        return {"entropy": self.entropy, "np_random": self.rng_state, "actions": self.actions}


def _tensorboard_files(directory: Path | None) -> dict[str, bytes]:
    if directory is None or not directory.is_dir():
        return {}
    return {
        path.relative_to(directory).as_posix(): path.read_bytes()
        for path in sorted(directory.rglob("*"))
        if path.is_file()
    }


@dataclass
class CheckpointWriter:
    """Writes one training's checkpoints: ``identity`` is what a checkpoint must have been
    written for (besides the artifact id of its directory); ``env`` is the one env (of a
    ``DummyVecEnv``), whose episode ``tracker`` follows from the training's start, or from
    the checkpoint it resumed (``resumed_at``)."""

    checkpoints: Checkpoints
    identity: dict[str, Any]
    tensorboard_dir: Path | None
    env: Any
    tracker: EpisodeTracker | None = None
    resumed_at: int = 0
    warned: bool = False

    def start(self) -> None:
        """At the training's start, after its first reset: a fresh training's tracker."""
        if self.tracker is None:
            self.tracker = EpisodeTracker(self.env)

    def due(self, done: int, iterations: int) -> bool:
        """Whether the boundary after ``done`` of ``iterations`` takes a checkpoint (every
        ``every``; the training's end takes one too, see ``TrainingCurve``)."""
        return 0 < done < iterations and done % self.checkpoints.every == 0

    def write(self, model, done: int, curve: list[dict[str, float]], wall: float) -> None:
        """Between two iterations: the previous one's update is done, the next one's
        rollout has not begun."""
        import torch

        if self.tracker is None or done == self.resumed_at:
            return
        env_state = self.tracker.state()
        if env_state is None:
            if not self.tracker.trackable and not self.warned:
                self.warned = True
                self.checkpoints.log(
                    f"{self.checkpoints.label}: the env's np_random moved outside its resets, "
                    "so its episodes cannot be rebuilt: no more resume checkpoints."
                )
            return
        payload = {
            "format": FORMAT,
            "identity": self.identity,
            "iteration": done,
            "model": _model_state(model),
            "curve": [dict(row) for row in curve],
            "wall_seconds": wall,
            "rng": {
                "python": random.getstate(),
                "numpy": np.random.get_state(),
                "torch": torch.get_rng_state().numpy(),
            },
            "env": env_state,
            "tensorboard": _tensorboard_files(self.tensorboard_dir),
        }
        checkpoint.write(self.checkpoints.path, payload, model.get_parameters())


@dataclass
class Resumed:
    """A training put back as its checkpoint had it, ``iteration`` iterations done."""

    model: Any
    iteration: int
    curve: list[dict[str, float]]
    wall_seconds: float
    tracker: EpisodeTracker


def load(writer: CheckpointWriter, build_model: Callable[[], Any], venv) -> Resumed | None:
    """The training of ``writer``'s checkpoint, its model made by ``build_model`` (as a
    fresh training's is: nothing of the file is ever more than data); None (and the file
    removed, said in a line) where there is none that this training can go on from."""
    checkpoints = writer.checkpoints
    if not checkpoints.path.is_file():
        return None
    try:
        payload, parameters = read(checkpoints.path)
        if payload.get("identity") != writer.identity:
            raise Unusable("written by other code or for another training")
        model = build_model()
        done, curve, wall = _resume(model, venv, payload, parameters, writer.tensorboard_dir)
    except Unusable as exc:
        checkpoints.log(
            f"{checkpoints.label}: the checkpoint {checkpoints.path} is {exc}: "
            "training from scratch."
        )
        checkpoints.path.unlink(missing_ok=True)
        return None
    env = payload["env"]
    tracker = EpisodeTracker(writer.env, env["entropy"], env["actions"])
    checkpoints.log(
        f"resuming {checkpoints.label} from iteration {done} of "
        f"{writer.identity['iterations']} (checkpoint in {checkpoints.path.parent})"
    )
    return Resumed(model, done, curve, wall, tracker)


def _restore_env(venv, state: dict[str, Any]):
    """Put the one env where the checkpointed run had it; its last observation."""
    env = venv.unwrapped.envs[0]
    venv.seed(state["entropy"])
    obs = venv.reset()
    env.np_random.bit_generator.state = state["np_random"]
    for action in state["actions"]:
        obs, _, dones, _ = venv.step(action)
        if dones.any():
            raise Unusable("not for this env: its episode ended early when replayed")
    return obs


def _resume(
    model, venv, payload: dict[str, Any], parameters: dict[str, Any], tensorboard_dir: Path | None
) -> tuple[int, list[dict[str, float]], float]:
    """Put the checkpoint's state into the freshly built ``model``, the env and the RNGs as
    they were at the checkpoint; (iteration, curve, wall seconds) of the checkpoint, or
    ``Unusable`` if it cannot be done (a value of the wrong type or shape included)."""
    try:
        return _restore(model, venv, payload, parameters, tensorboard_dir)
    except Unusable:
        raise
    except Exception as exc:  # a planted or damaged value: KeyError, TypeError, torch's ...
        raise Unusable(f"corrupted ({type(exc).__name__})") from None


def _restore(model, venv, payload, parameters, tensorboard_dir):
    import torch

    done, curve, wall = payload["iteration"], payload["curve"], float(payload["wall_seconds"])
    if not isinstance(done, int) or not isinstance(curve, list) or len(curve) != done:
        raise Unusable("corrupted (its iteration and curve disagree)")
    if set(parameters) != {"policy", "policy.optimizer"}:
        raise Unusable("corrupted (not a TRPO's parameters)")
    model.set_parameters(parameters, exact_match=True, device="cpu")
    state = payload["model"]
    model.num_timesteps = int(state["num_timesteps"])
    model._total_timesteps = int(state["total_timesteps"])
    model._episode_num = int(state["episode_num"])
    model._n_updates = int(state["n_updates"])
    model._current_progress_remaining = float(state["progress_remaining"])
    model._last_episode_starts = np.array(state["last_episode_starts"], dtype=bool)
    model.ep_info_buffer = deque(state["ep_info_buffer"], maxlen=model._stats_window_size)
    model.ep_success_buffer = deque(state["ep_success_buffer"], maxlen=model._stats_window_size)
    # Building the model seeded every RNG and the env from the training seed: put back the
    # checkpoint's, after the env's episode is rebuilt (the replay draws none of them).
    obs = _restore_env(venv, payload["env"])
    if not np.array_equal(obs, state["last_obs"]):
        raise Unusable("not for this env: its episode did not come back the same")
    model._last_obs = obs
    rng = payload["rng"]
    random.setstate(rng["python"])
    np.random.set_state(rng["numpy"])
    torch.set_rng_state(torch.from_numpy(np.asarray(rng["torch"], dtype=np.uint8)))
    if tensorboard_dir is not None:
        _restore_tensorboard(tensorboard_dir, payload["tensorboard"])
    return done, curve, wall


def _restore_tensorboard(tensorboard_dir: Path, files: dict[str, bytes]) -> None:
    for name, data in files.items():
        target = tensorboard_dir / name
        # A name is a file below the training's TensorBoard folder, never a way out.
        if file_path_problem(name) or not isinstance(data, bytes):
            raise Unusable(f"corrupted (a TensorBoard file named {name!r})")
        if not inside(tensorboard_dir, target):
            raise Unusable(f"corrupted (a TensorBoard file out of its folder: {name!r})")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
