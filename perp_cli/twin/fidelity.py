"""The twin against SUMO, run for run: the same start, speed factors and ego commands in
both, every vehicle's speed after every sim step (``tests/twin/test_twin.py`` and
``bench/twin_fidelity.py``). SUMO is started only when ``sumo_trace`` is called.
"""

from __future__ import annotations

import numpy as np

from perp_cli.sim import network
from perp_cli.twin.ring import TwinRing


def sumo_trace(scenario, steps, sumo_seed, commands=None, advise_at=None, mode=31):
    """Every vehicle's speed after each sim step in SUMO (raw libsumo, the authors' start
    or the scenario's), the speed factors SUMO drew, the start and the steps with a
    collision; every advised car (``scenario.advised``, the ego first) takes ``commands[t]``
    (one speed for all, or one per car) under ``mode`` from step ``advise_at`` on."""
    from perp_cli.sim.sumo import SumoSlot, libsumo

    files = network.build_ring(scenario)
    positions = network.initial_positions(scenario, np.random.default_rng(0))
    slot = SumoSlot()
    slot.start(network.sumo_command(files, scenario, sumo_seed), files.net_file.parent)
    try:
        ids = network.populate(
            libsumo, files, scenario, positions, network.route_laps(scenario, steps)
        )
        cars = [ids[i] for i in network.advised_indices(len(ids), scenario.advised)]
        speeds, collisions = np.zeros((steps + 1, len(ids))), []
        for t in range(1, steps + 1):
            if t == advise_at:
                for car in cars:
                    libsumo.vehicle.setSpeedMode(car, mode)
                    libsumo.vehicle.setMinGap(car, scenario.ego_min_gap)
            if advise_at is not None and t >= advise_at:
                speed = np.broadcast_to(np.asarray(commands[t], dtype=float), (len(cars),))
                for car, v in zip(cars, speed.tolist(), strict=True):
                    libsumo.vehicle.setSpeed(car, v)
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
        if advise_at is None or t < advise_at:
            command = None
        else:
            cars = len(ring.advised)
            command = np.broadcast_to(np.asarray(commands[t], dtype=float), (cars,))[None]
        if ring.step(command)[0]:
            collisions.append(t)
        speeds[t] = ring.v[0]
    return speeds, collisions
