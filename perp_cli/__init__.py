"""perp: reproduce and extend PeRP (personalized residual policies for traffic advisory).

Importing perp_cli registers the gymnasium env ``perp/Ring-v0`` (entry point
``perp_cli.sim.ring_env:RingEnv``), so ``gymnasium.make("perp/Ring-v0")`` works after
``import perp_cli``, whichever of the two was imported first. It must not import gymnasium
for that: every ``perp`` command starts here, and gymnasium alone costs a third of a second.
So the env is registered at once where gymnasium is loaded already, and else the moment it
is (a one-shot import hook); libsumo is loaded only by ``gymnasium.make``.

``LAYERS`` is the package's shape (design §11): which part may import which.
"""

from __future__ import annotations

import sys

__version__ = "0.1.0"

ENV_ID = "perp/Ring-v0"
ENV_ENTRY_POINT = "perp_cli.sim.ring_env:RingEnv"

#: The layers, lowest first, as module paths under ``perp_cli`` ("" is this module alone): a
#: module imports its own layer and those below, never one above; the longest matching path
#: places it. The simulator, the twin and the DTI know nothing of policies, stages or the
#: store's manifests; the report nothing of the simulator (it reads tables); the pipeline
#: (what each kind is made from) knows the policies but no stage; the stages and the runs
#: (``perp sweep``, ``study``, ``reproduce``: perp started again as processes) know the
#: pipeline; the CLI is on top and nothing imports it. ``tests/test_structure.py`` holds the
#: imports to it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("", "errors", "names", "progress", "seeding", "config.hashing", "config.text"),
    ("config", "config.portable"),
    # The tables' schemas read an artifact's Parquet files, the code versions name its
    # components: the store's layer, as its manifests are.
    ("store",),
    ("report",),
    ("sim", "twin", "fast_trpo", "dti", "viz.ring"),
    ("policies",),
    ("pipeline",),
    ("stages", "runs", "tune", "viz", "drive"),
    ("cli", "__main__"),
)


def register_env() -> None:
    """Register ``perp/Ring-v0`` with gymnasium (once), importing gymnasium if need be."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENV_ENTRY_POINT)


class _RegisterWhenGymnasiumLoads:
    """A finder at the head of ``sys.meta_path`` that steps aside at gymnasium's import: it
    hands on gymnasium's own spec, whose loader registers the env once gymnasium has run.
    Every other name it leaves to the finders after it."""

    def find_spec(self, name: str, path: object = None, target: object = None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)
        from importlib.util import find_spec

        spec = find_spec(name)  # the finders after this one: gymnasium's real spec
        if spec is not None and spec.loader is not None:
            execute = spec.loader.exec_module

            def execute_then_register(module) -> None:
                execute(module)
                register_env()

            spec.loader.exec_module = execute_then_register  # type: ignore[method-assign]
        return spec


if "gymnasium" in sys.modules:
    register_env()
else:
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
