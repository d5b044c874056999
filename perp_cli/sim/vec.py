"""Parallel ring envs: one SUMO per process, since libsumo runs one simulation per process.

``make_vec_env`` checks the keyword arguments and builds the cached network in the parent
(a mistake is then one sentence here, not a dead worker, and n workers never race to run
netconvert), then starts an SB3 ``SubprocVecEnv``. The env factory is a plain picklable
object, so ``base_policy`` and ``trait_encoder`` travel to the workers with cloudpickle as
long as they pickle themselves (module-level classes, loaded models — not open handles).
"""

from __future__ import annotations

from typing import Any

from perp_cli.config import ScenarioConfig
from perp_cli.errors import UserError


class RingEnvFactory:
    """Builds ``RingEnv(**env_kwargs)`` in a worker process."""

    def __init__(self, env_kwargs: dict[str, Any]) -> None:
        self.env_kwargs = dict(env_kwargs)

    def __call__(self):
        from perp_cli.sim.ring_env import RingEnv

        return RingEnv(**self.env_kwargs)


def make_vec_env(n: int, seed: int | None = None, **env_kwargs: Any):
    """An SB3 ``SubprocVecEnv`` of ``n`` ``RingEnv`` processes (wrap it in ``VecMonitor``).

    With ``seed``, worker i's next reset uses ``seed + i`` (SB3's ``VecEnv.seed``); each is
    expanded by the env with ``SeedSequence``, so the workers' episodes are independent.
    """
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from perp_cli.sim import network
    from perp_cli.sim.options import check_env_kwargs

    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise UserError(f"make_vec_env needs n ≥ 1 processes, got {n!r}.")
    check_env_kwargs(**env_kwargs)
    network.build_ring(env_kwargs.get("scenario") or ScenarioConfig())
    # forkserver: workers never inherit this process's libsumo or torch thread pools.
    venv = SubprocVecEnv([RingEnvFactory(env_kwargs) for _ in range(n)], start_method="forkserver")
    if seed is not None:
        venv.seed(seed)
    return venv
