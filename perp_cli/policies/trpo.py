"""TRPO training shared by the PCP and the residual policies (sb3-contrib).

One iteration is one episode per environment (``n_steps`` = decisions in a horizon), as in
the paper. The callback records a training curve row per iteration and drives the progress
bar; Ctrl-C propagates so that the store discards the half-built artifact.

With ``Checkpoints`` (one env only) the training also writes, every ``every`` iterations,
everything it needs to go on as if it had never stopped (design §8.3): the model's weights
and optimizer state, its counters, last observation and episode buffers, the python, numpy
and torch RNG states, the env's (the entropy its current episode was reset with, the state
of its ``np_random`` and the actions of that episode so far), the curve rows and the
TensorBoard files. A rerun builds the model from the config as a fresh training does, puts
that state back, rebuilds the env's episode, and trains the remaining iterations: the same
``model.zip`` bytes and curve as an uninterrupted run. The file holds data only, never a
pickle (``perp_cli.policies.checkpoint``): its ids are predictable, so anyone able to write
into the store could plant one.

Over 400 lines on purpose: training, the byte-stable save and the resume checkpoint share
one model, one callback and one RNG story; apart, each would have to restate the others.
"""

from __future__ import annotations

import math
import random
import re
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from perp_cli.manifest_rules import file_path_problem, inside
from perp_cli.policies import checkpoint

if TYPE_CHECKING:
    from perp_cli.config import TRPOConfig

#: The state's speed normaliser v_max (design §3).
MAX_SPEED = 35.0
#: Every TRPO artifact keeps its SB3 checkpoint under this name.
MODEL_FILE = "model.zip"


@dataclass
class TrainingRun:
    model: Any
    curve: list[dict[str, float]] = field(default_factory=list)
    wall_seconds: float = 0.0
    sim_steps: int = 0

    @property
    def final_mean_ego_speed(self) -> float:
        return self.curve[-1]["mean_ego_speed"] if self.curve else float("nan")


def trpo_class(settings: TRPOConfig):
    """sb3-contrib's TRPO, or perp's computation of its update (``update = "fast"``)."""
    if settings.update == "fast":
        from perp_cli.fast_trpo import FastTRPO

        return FastTRPO
    from sb3_contrib import TRPO

    return TRPO


def new_model(
    trpo, venv, settings: TRPOConfig, n_steps: int, tensorboard_dir: Path | None = None,
    seed: int | None = None,
):  # fmt: skip
    """A fresh TRPO on ``venv`` with ``settings``: what a training starts from, what a
    resumed one is rebuilt as, and what an artifact's weights are set into."""
    import torch

    activation_fn = torch.nn.Tanh if settings.activation == "tanh" else torch.nn.ReLU
    with warnings.catch_warnings():
        # SB3 warns when the critic's minibatch (128) does not divide the rollout; the last
        # minibatch is then smaller, which is what the paper's setup did too.
        warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
        return trpo(
            "MlpPolicy",
            venv,
            learning_rate=settings.learning_rate,
            n_steps=n_steps,
            batch_size=min(128, n_steps * venv.num_envs),
            gamma=settings.gamma,
            target_kl=settings.target_kl,
            policy_kwargs={"net_arch": list(settings.net_arch), "activation_fn": activation_fn},
            tensorboard_log=str(tensorboard_dir) if tensorboard_dir is not None else None,
            seed=seed,
            device="cpu",
            verbose=0,
        )


#: What SB3 would save that says when or where a model was trained, not what it is.
_UNSTABLE = ("start_time", "tensorboard_log", "ep_info_buffer", "ep_success_buffer")
#: The timestamp of every member of a saved zip (zip's epoch).
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
#: A memory address in a repr (`<function f at 0x7f…>`): never in a base64 pickle.
_ADDRESS = re.compile(rb" at 0x[0-9a-f]+")


def save_model(model, path: Path) -> None:
    """``model.save(path)``, byte for byte the same for the same weights: SB3 stamps the
    wall-clock start time, the staging directory's TensorBoard path, the episodes' times
    and every zip member's mtime into its zip, so two identical trainings differed; and
    beside each pickled class (the policy's, the rollout buffer's) it writes a readable
    listing of the class whose functions carry their memory address (``<function
    ActorCriticPolicy.forward at 0x7f…>``), which differs from process to process. SB3's
    ``load`` reads the pickle alone, so the addresses are dropped from the listing (perp
    itself reads neither: only the weights, ``perp_cli.policies.weights``)."""
    import zipfile

    model.save(path, exclude=list(_UNSTABLE))
    with zipfile.ZipFile(path) as source:
        members = [(info, source.read(info.filename)) for info in source.infolist()]
    with zipfile.ZipFile(path, "w") as target:
        for info, data in members:
            stable = zipfile.ZipInfo(info.filename, date_time=_ZIP_TIME)
            stable.compress_type = info.compress_type
            stable.external_attr = info.external_attr
            if info.filename == "data":
                data = _ADDRESS.sub(b"", data)
            target.writestr(stable, data)


#: The payload's format; a checkpoint of any other is trained over, never resumed.
_CHECKPOINT_FORMAT = 2


@dataclass
class Checkpoints:
    """Resume checkpoints of one training: ``path`` is rewritten atomically every ``every``
    iterations (and once at the end); ``label`` names the training in log lines ("pcp
    pcp-d20-…"); ``code`` is a fingerprint of the code a checkpoint must have been written
    by to be resumed (``perp_cli.versions.fingerprint``)."""

    path: Path
    every: int
    label: str
    log: Callable[[str], None]
    code: dict[str, str] = field(default_factory=dict)


_Unusable = checkpoint.Unusable


def _read_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(payload, parameters)`` of a checkpoint file of this format; ``_Unusable`` else."""
    payload, parameters = checkpoint.read(path)
    if payload.get("format") != _CHECKPOINT_FORMAT:
        raise _Unusable("of another format")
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


class _EpisodeTracker:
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


def _restore_env(venv, state: dict[str, Any]):
    """Put the one env where the checkpointed run had it; its last observation."""
    env = venv.unwrapped.envs[0]
    venv.seed(state["entropy"])
    obs = venv.reset()
    env.np_random.bit_generator.state = state["np_random"]
    for action in state["actions"]:
        obs, _, dones, _ = venv.step(action)
        if dones.any():
            raise _Unusable("not for this env: its episode ended early when replayed")
    return obs


def _tensorboard_files(directory: Path | None) -> dict[str, bytes]:
    if directory is None or not directory.is_dir():
        return {}
    return {
        path.relative_to(directory).as_posix(): path.read_bytes()
        for path in sorted(directory.rglob("*"))
        if path.is_file()
    }


def decisions_per_episode(horizon: int, hold_length: int) -> int:
    return math.ceil(horizon / hold_length)


def training_code(settings: TRPOConfig) -> dict[str, int]:
    """What a training's id adds to its components' versions: the twin's code version when
    it trained on the twin, perp's TRPO update's when it used that (nothing by default)."""
    from perp_cli.versions import component_version

    code = {}
    if settings.backend == "twin":
        code["twin_code"] = component_version("twin")
    if settings.update == "fast":
        code["fast_trpo_code"] = component_version("fast_trpo")
    return code


def make_training_env(settings: TRPOConfig, seed: int, **env_kwargs: Any):
    """The training envs of ``settings``: on SUMO one env in-process (no IPC cost) or
    ``n_envs`` SUMO processes; on the twin, ``twin_rings`` rings in this process."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from perp_cli.sim import RingEnv, make_vec_env

    if settings.backend == "twin":
        from perp_cli.twin import TwinVecEnv

        venv = TwinVecEnv(twin_rings(settings, env_kwargs["hold_length"]), **env_kwargs)
    elif settings.n_envs == 1:
        venv = DummyVecEnv([lambda: RingEnv(**env_kwargs)])
    else:
        venv = make_vec_env(settings.n_envs, seed=seed, **env_kwargs)
    venv.seed(seed)
    return VecMonitor(venv)


def _episodes_decisions(settings: TRPOConfig, hold_length: int) -> int:
    """An iteration's decisions on any backend: one episode per env (``n_envs``)."""
    return settings.n_envs * decisions_per_episode(settings.horizon, hold_length)


def twin_rings(settings: TRPOConfig, hold_length: int) -> int:
    """Rings the twin steps: ``twin_rings``, but no more than an iteration's decisions."""
    return min(settings.twin_rings, _episodes_decisions(settings, hold_length))


def decisions_per_iteration(settings: TRPOConfig, hold_length: int) -> int:
    """The decisions one TRPO update learns from (every env's ``n_steps``)."""
    envs = twin_rings(settings, hold_length) if settings.backend == "twin" else settings.n_envs
    return rollout_steps(settings, hold_length, envs) * envs


def rollout_steps(settings: TRPOConfig, hold_length: int, num_envs: int) -> int:
    """TRPO's ``n_steps`` per env: one episode per env on SUMO; on the twin, the same
    ``n_envs`` episodes' worth of decisions per iteration, spread over its rings."""
    return math.ceil(_episodes_decisions(settings, hold_length) / num_envs)


def train_trpo(
    venv,
    settings: TRPOConfig,
    *,
    hold_length: int,
    seed: int,
    tensorboard_dir: Path | None,
    on_iteration: Callable[[dict[str, float]], None] | None = None,
    speed_of_reward: Callable[[np.ndarray], np.ndarray] | None = None,
    checkpoints: Checkpoints | None = None,
) -> TrainingRun:
    """Train TRPO for ``settings.iterations`` episodes per env; the model and its curve.

    ``speed_of_reward`` turns a decision's rewards into the ego's mean speed over the hold
    (for the PCP the reward *is* v_ego/35); without it the ego's speed at the end of each
    hold (observation[0] · 35) is averaged instead. With ``checkpoints`` (one env only) an
    interrupted training resumes from its last checkpoint (the module docstring).
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    trpo = trpo_class(settings)
    n_envs = venv.num_envs
    n_steps = rollout_steps(settings, hold_length, n_envs)
    iterations, warmup_steps = settings.iterations, settings.warmup_steps
    run = TrainingRun(model=None)
    started = time.perf_counter()
    if checkpoints is not None and settings.backend == "twin":
        checkpoints.log(
            f"{checkpoints.label}: no resume checkpoints on the twin (a twin training takes "
            "minutes): if it is interrupted, it starts again from scratch."
        )
        checkpoints = None
    elif checkpoints is not None and n_envs > 1:
        checkpoints.log(
            f"{checkpoints.label}: no resume checkpoints with n_envs = {n_envs} (only with 1): "
            "if this training is interrupted, it starts again from scratch."
        )
        checkpoints = None
    # What a checkpoint must have been written for, besides the artifact id of its directory.
    identity = {
        "code": checkpoints.code if checkpoints is not None else {},
        "n_steps": n_steps,
        "n_envs": n_envs,
        "iterations": iterations,
        "seed": seed,
    }

    class _Curve(BaseCallback):
        tracker: _EpisodeTracker | None = None
        resumed_at = 0
        warned = False

        def _on_training_start(self) -> None:
            if checkpoints is not None and self.tracker is None:
                self.tracker = _EpisodeTracker(venv.unwrapped.envs[0])

        def _on_rollout_start(self) -> None:
            self._speeds: list[float] = []
            done = len(run.curve)
            if 0 < done < iterations and done % checkpoints_every == 0:
                self._checkpoint(done)

        def _on_step(self) -> bool:
            if speed_of_reward is not None:
                speeds = speed_of_reward(self.locals["rewards"])
            else:
                speeds = np.asarray(self.locals["new_obs"])[:, 0] * MAX_SPEED
            self._speeds.extend(np.asarray(speeds).tolist())
            if self.tracker is not None:
                self.tracker.step(self.locals["clipped_actions"], bool(self.locals["dones"][0]))
            return True

        def _on_rollout_end(self) -> None:
            episodes = [info["r"] for info in self.model.ep_info_buffer]
            row = {
                "iteration": len(run.curve) + 1,
                "timesteps": int(self.num_timesteps),
                "mean_episode_reward": float(np.mean(episodes[-n_envs:])) if episodes else math.nan,
                "mean_ego_speed": float(np.mean(self._speeds)) if self._speeds else math.nan,
                "wall_seconds": time.perf_counter() - started,
            }
            run.curve.append(row)
            if on_iteration is not None:
                on_iteration(row)

        def _on_training_end(self) -> None:
            # The last one too: a rerun interrupted after training (scoring the trials, say)
            # then only loads the model.
            if len(run.curve) == iterations:
                self._checkpoint(iterations)

        def _checkpoint(self, done: int) -> None:
            """Between two iterations: the previous one's update is done, the next one's
            rollout has not begun."""
            if self.tracker is None or done == self.resumed_at:
                return
            env_state = self.tracker.state()
            if env_state is None:
                if not self.tracker.trackable and not self.warned:
                    self.warned = True
                    checkpoints.log(
                        f"{checkpoints.label}: the env's np_random moved outside its resets, so "
                        "its episodes cannot be rebuilt: no more resume checkpoints."
                    )
                return
            checkpoint.write(
                checkpoints.path,
                {
                    "format": _CHECKPOINT_FORMAT,
                    "identity": identity,
                    "iteration": done,
                    "model": _model_state(self.model),
                    "curve": [dict(row) for row in run.curve],
                    "wall_seconds": time.perf_counter() - started,
                    "rng": {
                        "python": random.getstate(),
                        "numpy": np.random.get_state(),
                        "torch": torch.get_rng_state().numpy(),
                    },
                    "env": env_state,
                    "tensorboard": _tensorboard_files(tensorboard_dir),
                },
                self.model.get_parameters(),
            )

    checkpoints_every = checkpoints.every if checkpoints is not None else iterations + 1
    callback = _Curve()
    # A (64, 64) MLP gains nothing from intra-op threads, which only oversubscribe the cores
    # that SUMO needs; one thread also makes the float reductions, and so the trained
    # weights, the same on a machine with any number of cores.
    torch.set_num_threads(1)
    model, done = None, 0
    if checkpoints is not None and checkpoints.path.is_file():
        try:
            payload, parameters = _read_checkpoint(checkpoints.path)
            if payload.get("identity") != identity:
                raise _Unusable("written by other code or for another training")
            # Built as a fresh training is, then given the checkpoint's state: nothing of
            # the file is ever more than data.
            model = new_model(trpo, venv, settings, n_steps, tensorboard_dir, seed)
            done, curve, wall = _resume(model, venv, payload, parameters, tensorboard_dir)
        except _Unusable as exc:
            model = None
            checkpoints.log(
                f"{checkpoints.label}: the checkpoint {checkpoints.path} is {exc}: "
                "training from scratch."
            )
            checkpoints.path.unlink(missing_ok=True)
        else:
            run.curve = curve
            started -= wall
            env = payload["env"]
            callback.tracker = _EpisodeTracker(
                venv.unwrapped.envs[0], env["entropy"], env["actions"]
            )
            callback.resumed_at = done
            checkpoints.log(
                f"resuming {checkpoints.label} from iteration {done} of {iterations} "
                f"(checkpoint in {checkpoints.path.parent})"
            )
            if on_iteration is not None:
                for row in run.curve:
                    on_iteration(row)
    if model is None:
        model = new_model(trpo, venv, settings, n_steps, tensorboard_dir, seed)
    if done < iterations:
        model.learn(
            total_timesteps=(iterations - done) * n_steps * n_envs,
            callback=callback,
            tb_log_name="trpo",
            reset_num_timesteps=done == 0,
            progress_bar=False,
        )
    # What an uninterrupted run leaves, so that the saved zip is the same.
    model._num_timesteps_at_start = 0
    run.model = model
    run.wall_seconds = time.perf_counter() - started
    # Every episode simulates its warm-up too: that is real cost, so it is counted.
    decisions = iterations * n_envs * n_steps
    episodes = decisions // decisions_per_episode(settings.horizon, hold_length)
    run.sim_steps = episodes * warmup_steps + decisions * hold_length
    return run


def _resume(
    model, venv, payload: dict[str, Any], parameters: dict[str, Any], tensorboard_dir: Path | None
) -> tuple[int, list[dict[str, float]], float]:
    """Put the checkpoint's state into the freshly built ``model``, the env and the RNGs as
    they were at the checkpoint; (iteration, curve, wall seconds) of the checkpoint, or
    ``_Unusable`` if it cannot be done (a value of the wrong type or shape included)."""
    try:
        return _restore(model, venv, payload, parameters, tensorboard_dir)
    except _Unusable:
        raise
    except Exception as exc:  # a planted or damaged value: KeyError, TypeError, torch's ...
        raise _Unusable(f"corrupted ({type(exc).__name__})") from None


def _restore(model, venv, payload, parameters, tensorboard_dir):
    import torch

    done, curve, wall = payload["iteration"], payload["curve"], float(payload["wall_seconds"])
    if not isinstance(done, int) or not isinstance(curve, list) or len(curve) != done:
        raise _Unusable("corrupted (its iteration and curve disagree)")
    if set(parameters) != {"policy", "policy.optimizer"}:
        raise _Unusable("corrupted (not a TRPO's parameters)")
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
        raise _Unusable("not for this env: its episode did not come back the same")
    model._last_obs = obs
    rng = payload["rng"]
    random.setstate(rng["python"])
    np.random.set_state(rng["numpy"])
    torch.set_rng_state(torch.from_numpy(np.asarray(rng["torch"], dtype=np.uint8)))
    if tensorboard_dir is not None:
        for name, data in payload["tensorboard"].items():
            target = tensorboard_dir / name
            # A name is a file below the training's TensorBoard folder, never a way out.
            if file_path_problem(name) or not isinstance(data, bytes):
                raise _Unusable(f"corrupted (a TensorBoard file named {name!r})")
            if not inside(tensorboard_dir, target):
                raise _Unusable(f"corrupted (a TensorBoard file out of its folder: {name!r})")
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
    return done, curve, wall
