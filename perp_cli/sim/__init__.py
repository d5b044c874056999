"""The PeRP ring road on SUMO: network, driver model and the gymnasium env ``perp/Ring-v0``.

Importing this package registers ``perp/Ring-v0`` (entry point ``RingEnv``). It imports
gymnasium and libsumo, so the CLI imports it only inside the commands that simulate.
"""

from __future__ import annotations

import gymnasium

from perp_cli.config import TRAITS
from perp_cli.sim.ring_env import RingEnv
from perp_cli.sim.vec import make_vec_env

ENV_ID = "perp/Ring-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="perp_cli.sim.ring_env:RingEnv")

__all__ = ["ENV_ID", "TRAITS", "RingEnv", "RingParallelEnv", "make_vec_env"]


def __getattr__(name: str):
    # PettingZoo is imported only by who uses several advised cars, not by every CLI start.
    if name == "RingParallelEnv":
        from perp_cli.sim.parallel_env import RingParallelEnv

        return RingParallelEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
