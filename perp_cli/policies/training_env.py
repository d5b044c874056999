"""The vectorised env a TRPO training runs on, by backend: SUMO in this process or in
``n_envs`` processes, or the twin's rings. The only policies module that imports the
simulators; everything it builds is wrapped in ``VecMonitor`` (the curve reads its
episode returns).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from perp_cli.policies.budget import twin_rings

if TYPE_CHECKING:
    from perp_cli.config import TRPOConfig


def make_training_env(settings: TRPOConfig, seed: int, **env_kwargs: Any):
    """The training envs of ``settings``: on SUMO one env in-process (no IPC cost) or
    ``n_envs`` SUMO processes; on the twin, ``twin_rings`` rings in this process. With
    several advised cars (``scenario.advised``) each car of a ring is an env."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from perp_cli.sim import RingEnv, make_vec_env

    if settings.backend == "twin":
        from perp_cli.twin import TwinVecEnv

        venv = TwinVecEnv(twin_rings(settings, env_kwargs["hold_length"]), **env_kwargs)
    elif env_kwargs["scenario"].advised > 1:
        # Several advised cars: a row per car of each ring, all rings in this process.
        from perp_cli.sim.vec_parallel import parallel_vec_env

        venv = parallel_vec_env(settings.n_envs, **env_kwargs)
    elif settings.n_envs == 1:
        venv = DummyVecEnv([lambda: RingEnv(**env_kwargs)])
    else:
        venv = make_vec_env(settings.n_envs, seed=seed, **env_kwargs)
    venv.seed(seed)
    return VecMonitor(venv)
