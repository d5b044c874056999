"""The fleet's CO2 and fuel as SUMO's HBEFA model gives them (design §6.2).

Its own code-version component, ``emissions``, in the ids of evals only: no other kind keeps
an emission figure (a trial's score is a speed), so a change here re-ids the evals and
nothing they were built from.

The fleet's rate is read per arc, not per vehicle. SUMO's ``edge.getCO2Emission`` sums the
same per-vehicle HBEFA values in C++ (the ring has no internal lanes, so every front bumper
is on one of the four arcs), in four calls instead of forty: the per-vehicle reads were a
fifth of an eval step (``bench/sim_throughput.py``). Only the order of the additions
differs: the two totals agreed to 6e-16 relative over 3,000 steps of stop-and-go, and
``tests/sim/test_sim_env.py`` holds them within 1e-13.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from perp_cli.sim.sumo import libsumo, native


def fleet_co2_rate(
    edges: Sequence[str], lookup: Callable[[str, str], Callable] = native
) -> Callable[[], float]:
    """A reader of the fleet's CO2 rate now (mg/s, summed over every vehicle on ``edges``),
    to call once per sim step; ``lookup`` finds SUMO's function (an env's
    ``Simulation.native``: libsumo's by default, a TraCI connection's for a second env)."""
    read = lookup("edge", "getCO2Emission")
    edges = tuple(edges)
    return lambda: sum(map(read, edges))


def fuel_per_co2(vehicle_ids: Sequence[str], vehicle: Any = None) -> float:
    """The fleet's fuel-to-CO2 ratio now, from SUMO's own per-vehicle rates.

    Fuel is not read per step: SUMO's HBEFA4 fuel rate is its CO2 rate times a carbon factor
    that barely moves (0.32418–0.32423 for PC_petrol_Euro-4 over 3,000 steps of stop-and-go
    here), so the env calibrates that factor once per episode instead of paying 40 more
    calls per sim step; tests hold it to SUMO's summed fuel within 0.1 %. ``vehicle`` is
    the vehicle domain to read (libsumo's by default).
    """
    vehicle = libsumo.vehicle if vehicle is None else vehicle
    co2 = sum(map(vehicle.getCO2Emission, vehicle_ids))
    fuel = sum(map(vehicle.getFuelConsumption, vehicle_ids))
    return fuel / co2 if co2 > 0 else float("nan")
