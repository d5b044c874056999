"""The twin against SUMO, run for run: the same start, speed factors and ego commands in
both, every vehicle's speed after every sim step (``tests/test_twin.py`` and
``bench/twin_fidelity.py``). SUMO is started only when ``sumo_trace`` is called.
"""

from __future__ import annotations

import numpy as np

from perp_cli.sim import network
from perp_cli.twin.ring import TwinRing


def sumo_trace(scenario, steps, sumo_seed, commands=None, advise_at=None, mode=31):
    """Every vehicle's speed after each sim step in SUMO (raw libsumo, the authors' start
    or the scenario's), the speed factors SUMO drew, the start and the steps with a
    collision; the ego takes ``commands[t]`` under ``mode`` from step ``advise_at`` on."""
    from perp_cli.sim.sumo import SumoSlot, libsumo

    files = network.build_ring(scenario)
    positions = network.initial_positions(scenario, np.random.default_rng(0))
    slot = SumoSlot()
    slot.start(network.sumo_command(files, scenario, sumo_seed), files.net_file.parent)
    try:
        ids = network.populate(
            libsumo, files, scenario, positions, network.route_laps(scenario, steps)
        )
        speeds, collisions = np.zeros((steps + 1, len(ids))), []
        for t in range(1, steps + 1):
            if t == advise_at:
                libsumo.vehicle.setSpeedMode(network.EGO_ID, mode)
                libsumo.vehicle.setMinGap(network.EGO_ID, scenario.ego_min_gap)
            if advise_at is not None and t >= advise_at:
                libsumo.vehicle.setSpeed(network.EGO_ID, float(commands[t]))
            libsumo.simulationStep()
            speeds[t] = [libsumo.vehicle.getSpeed(v) for v in ids]
            if libsumo.simulation.getCollidingVehiclesNumber():
                collisions.append(t)
        factors = np.array([libsumo.vehicle.getSpeedFactor(v) for v in ids])
    finally:
        slot.close()
    return speeds, factors, positions, collisions


def twin_trace(scenario, positions, factors, steps, commands=None, advise_at=None, mode=31):
    """The same run on one twin ring from ``positions`` with ``factors``: the speeds and
    the steps with a collision."""
    ring = TwinRing(scenario, 1)
    ring.start(np.array([0]), positions[None], factors[None])
    speeds, collisions = np.zeros((steps + 1, len(positions))), []
    for t in range(2, steps + 1):
        if t == advise_at:
            ring.advise(np.array([0]), mode)
        command = None if advise_at is None or t < advise_at else np.array([commands[t]])
        if ring.step(command)[0]:
            collisions.append(t)
        speeds[t] = ring.v[0]
    return speeds, collisions
