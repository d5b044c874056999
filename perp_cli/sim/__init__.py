"""The PeRP ring road on SUMO: network, driver model and the gymnasium env ``perp/Ring-v0``.

``perp/Ring-v0`` (entry point ``RingEnv``) is registered by ``import perp_cli`` itself
(``perp_cli.register_env``). This package imports gymnasium and libsumo, so the CLI imports it
only inside the commands that simulate.
"""

from __future__ import annotations

from perp_cli import ENV_ID, register_env
from perp_cli.config import TRAITS
from perp_cli.sim.ring_env import RingEnv
from perp_cli.sim.vec import make_vec_env

register_env()  # gymnasium is loaded by now (ring_env): registered already, or now

__all__ = ["ENV_ID", "TRAITS", "RingEnv", "RingParallelEnv", "make_vec_env"]


def __getattr__(name: str):
    # PettingZoo is imported only by who uses several advised cars, not by every CLI start.
    if name == "RingParallelEnv":
        from perp_cli.sim.parallel_env import RingParallelEnv

        return RingParallelEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
