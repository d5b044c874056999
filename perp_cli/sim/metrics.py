"""Per-rollout metrics of design §6.2, accumulated per sim step and reduced with numpy.

The env's per-step cost is what matters (about 40 million sim steps in the paper's
protocol), so each sim step only appends the readings it needs to flat ``array('d')``
buffers; the statistics are computed once, vectorised, at the episode's end. This module
never starts SUMO: the getters are handed in. What each metric is called and how it is
judged and printed is declared once, ``names.ROLLOUT_METRICS``.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

# Declared where the report reads them too, without importing the simulator; re-exported.
from perp_cli.names import ROLLOUT_METRICS, Metric  # noqa: F401

#: The keys of ``info["metrics"]`` (design §6.2): the metrics, then the collision.
METRIC_KEYS: tuple[str, ...] = (*ROLLOUT_METRICS, "collided", "collision_step")


class FleetRecorder:
    """Every vehicle's speed, the fleet's CO2 rate (and optionally positions) at each sim step.

    The CO2 rate comes from ``read_co2``, a reader with no arguments (``emissions.
    fleet_co2_rate``); fuel is derived from it at the episode's end (``fuel_per_co2``).
    """

    def __init__(
        self,
        vehicle_ids: Sequence[str],
        get_speed: Callable[[str], float],
        read_co2: Callable[[], float],
        get_distance: Callable[[str], float] | None = None,
        get_lane: Callable[[str], int] | None = None,
    ) -> None:
        self._ids = list(vehicle_ids)
        self._get_speed = get_speed
        self._read_co2 = read_co2
        self._get_distance = get_distance
        self._get_lane = get_lane
        # Flat buffers of doubles, row-major (H, N): a list of 40 floats per step is an
        # object the garbage collector tracks and rescans as the episode grows; the flat
        # buffers took record="all" from 0.54 to 0.66 of bare libsumo (sim_throughput.py).
        self.speeds = array("d")
        self.co2 = array("d")
        self.distances = array("d")
        self.lanes = array("b")

    def record(self) -> float:
        """Read the state after one sim step (call right after ``simulationStep``);
        returns the ego's speed (the first id's)."""
        ids = self._ids
        speeds = self.speeds
        n = len(speeds)
        speeds.extend(map(self._get_speed, ids))
        self.co2.append(self._read_co2())
        if self._get_distance is not None:
            self.distances.extend(map(self._get_distance, ids))
        if self._get_lane is not None:
            self.lanes.extend(map(self._get_lane, ids))
        return speeds[n]

    def __len__(self) -> int:
        return len(self.co2)

    def episode(
        self,
        *,
        step_length: float,
        fuel_per_co2: float,
        collided: bool,
        collision_step: int,
        start: np.ndarray | None = None,
        circumference: float | None = None,
        advised: Sequence[int] = (0,),
    ) -> dict[str, Any]:
        """The episode's ``metrics`` (``rollout_metrics``, the advised cars at ``advised``,
        the ego at index 0) and, when
        positions were recorded (``start`` and ``circumference`` given), its
        ``trajectory``: front bumpers along the ring and speeds, (H, N) float32 each."""
        shape = (len(self), len(self._ids))
        speeds = np.frombuffer(self.speeds, dtype=np.float64).reshape(shape)
        out: dict[str, Any] = {
            "metrics": rollout_metrics(
                speeds,
                np.frombuffer(self.co2, dtype=np.float64),
                step_length=step_length,
                fuel_per_co2=fuel_per_co2,
                ego_index=advised[0] if len(advised) == 1 else tuple(advised),
                collided=collided,
                collision_step=collision_step,
            )
        }
        lanes = None
        if self._get_lane is not None:
            lanes = np.frombuffer(self.lanes, dtype=np.int8).reshape(shape)
            hours = len(self) * len(self._ids) * step_length / 3600.0
            changes = int(np.count_nonzero(np.diff(lanes, axis=0)))
            out["metrics"]["lane_changes"] = changes / hours if hours > 0 else float("nan")
        if self._get_distance is not None and start is not None:
            odometer = np.frombuffer(self.distances, dtype=np.float64).reshape(shape)
            position = np.mod(start + odometer, circumference)
            out["trajectory"] = {
                "position": position.astype(np.float32),
                "speed": speeds.astype(np.float32),
                "ego_index": 0,
            }
            if lanes is not None:
                out["trajectory"]["lane"] = lanes.copy()
        return out


def rollout_metrics(
    speeds: np.ndarray,
    co2_rate: np.ndarray,
    *,
    step_length: float,
    fuel_per_co2: float,
    ego_index: int | tuple[int, ...] = 0,
    collided: bool = False,
    collision_step: int = -1,
) -> dict[str, Any]:
    """design §6.2's metrics of one rollout over the H recorded sim steps after warm-up.

    ``speeds`` is (H, N) in m/s, ``co2_rate`` (H,) the fleet's CO2 rate in mg/s at each
    step. Units: ``avg_speed``, ``speed_std``, ``fleet_speed_std`` in m/s; ``co2_g`` and
    ``fuel`` in grams (rate × step length, summed over vehicles and steps); ``co2_paper``
    the paper's unit, mg/s summed over vehicles and steps with no dt factor;
    ``collision_step`` the post-warm-up sim step of the collision, -1 when none.
    """
    speeds = np.asarray(speeds, dtype=np.float64)
    co2_rate = np.asarray(co2_rate, dtype=np.float64)
    if speeds.ndim != 2 or len(speeds) != len(co2_rate):
        raise ValueError("speeds must be (H, N) and co2_rate (H,) over the same sim steps")
    if len(speeds) == 0:
        nan = float("nan")
        return dict.fromkeys(ROLLOUT_METRICS, nan) | {
            "collided": bool(collided),
            "collision_step": int(collision_step),
        }
    co2_mg = float(co2_rate.sum()) * step_length
    return {
        "avg_speed": float(speeds.mean()),
        "speed_std": _advised_std(speeds, ego_index),
        "fleet_speed_std": float(speeds.std(axis=1).mean()),
        "co2_g": co2_mg / 1000.0,
        "co2_paper": float(co2_rate.sum()),
        "fuel": co2_mg * fuel_per_co2 / 1000.0,
        "collided": bool(collided),
        "collision_step": int(collision_step),
    }


def _advised_std(speeds: np.ndarray, ego_index: int | tuple[int, ...]) -> float:
    """The ego's speed std over the rollout; with several advised cars, the mean of theirs."""
    if isinstance(ego_index, tuple):
        return float(np.mean([speeds[:, i].std() for i in ego_index]))
    return float(speeds[:, ego_index].std())
