"""perp's TRPO update (``update = "fast"``, design §4.6): ``FastTRPO`` is sb3-contrib's
``TRPO`` with its update computed another way (``update.py``), the critic's loop compiled
(``critic.py``)."""

from perp_cli.fast_trpo.update import FastTRPO

__all__ = ["FastTRPO"]
