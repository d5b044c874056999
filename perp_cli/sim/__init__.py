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

__all__ = ["ENV_ID", "TRAITS", "RingEnv", "make_vec_env"]
