"""The twin: the ring's SUMO physics in numba-compiled numpy, for training (design §1.6).

``TwinRing`` steps B rings at once; ``TwinVecEnv`` is RingEnv's decision problem on them,
as one SB3 ``VecEnv``. SUMO stays the judge: ``perp eval`` runs on SUMO only.
"""

from perp_cli.twin.ring import TwinRing
from perp_cli.twin.vec_env import TwinVecEnv

__all__ = ["TwinRing", "TwinVecEnv"]
