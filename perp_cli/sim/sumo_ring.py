"""``SumoRing``: the SUMO side of ``RingEnv``, one ring's episodes in one simulation.

It owns the simulation (``perp_cli.sim.sumo.Simulation``: libsumo while this process's is
free, else TraCI), the ring's files and vehicles, and what an episode does in SUMO: build
and warm it up, hold one advice for δ sim steps, read the advised car's state and the
fleet's. ``RingEnv`` is the gymnasium API over it and the decision problem
(``perp_cli.sim.mdp``). Speed is the point of how the hold is written: a training step reads
only the ego (set its speed, step, read its speed, check collisions); every vehicle is read
only when a ``FleetRecorder`` is on; warm-ups run inside SUMO with no Python per step.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from perp_cli.errors import SimulationError
from perp_cli.sim import network
from perp_cli.sim.emissions import fleet_co2_rate, fuel_per_co2
from perp_cli.sim.mdp import EpisodeDraw, State
from perp_cli.sim.metrics import FleetRecorder
from perp_cli.sim.options import SPEED_MODES, EnvOptions
from perp_cli.sim.sumo import Simulation


class SumoRing:
    """The ring of ``options`` in SUMO (see the module); SUMO starts at the first ``build``."""

    def __init__(self, options: EnvOptions, gui: bool = False) -> None:
        self.options = options
        self.scenario = options.scenario
        self.files = network.build_ring(self.scenario)
        n, k = self.scenario.num_vehicles, self.scenario.advised
        self.vehicle_ids = network.vehicle_ids(n, k)
        self.ego_id = network.EGO_ID
        #: The advised cars' places in ring order (the ego's is 0) and their ids.
        self.advised_indices = network.advised_indices(n, k)
        self.advised_ids = [self.vehicle_ids[i] for i in self.advised_indices]
        self._leader_ids = [self.vehicle_ids[(i + 1) % n] for i in self.advised_indices]
        self.api: Any = None  # libsumo or a traci.Connection, from the first build on
        self.sim = Simulation(gui=gui)
        #: Each advised car's last ``window_length`` states, when the env keeps windows.
        self.windows: list[deque] | None = None
        #: Every front bumper's place at the episode's start (m), ego first.
        self.start: np.ndarray | None = None
        if self.scenario.lanes > 1:  # chosen once: a state is read every sim step of a window
            self.raw_state = self._own_lane_state

    # ----------------------------------------------------------------- an episode

    def build(self, draw: EpisodeDraw, advised: bool, keep_window: bool) -> None:
        """Start ``draw``'s episode: the vehicles standing at its start, the warm-up of
        pure IDM, then (``advised``) the ego's speed mode and minGap; ``SimulationError`` if
        SUMO fails or a vehicle is missing."""
        self.start = draw.positions
        # Odometers give each front bumper's place on the ring without a lane lookup; on one
        # lane nobody overtakes, so each advised car's leader is the same car all episode.
        n, length = self.scenario.num_vehicles, self.scenario.vehicle_length
        self._headway_offsets = [
            float(draw.positions[(i + 1) % n] - draw.positions[i] - length)
            for i in self.advised_indices
        ]
        command = network.sumo_command(self.files, self.scenario, draw.sumo_seed)
        if self.sim.start(command, self.files.net_file.parent):
            self._bind(advised)
        steps = max(self.options.warmup_steps, 1) + self.options.horizon
        laps = network.route_laps(self.scenario, steps)
        try:
            network.populate(self.api, self.files, self.scenario, draw.positions, laps)
            self._warm_up(self.vehicle_ids[draw.perturbed], keep_window)
            if advised:
                kept = self.scenario.lanes > 1 and self.scenario.advised_lane_change == "kept"
                for vid in self.advised_ids:
                    self.api.vehicle.setSpeedMode(vid, SPEED_MODES[self.options.safety])
                    self.api.vehicle.setMinGap(vid, self.scenario.ego_min_gap)
                    if kept:  # no lane change of its own, cooperative or otherwise
                        self.api.vehicle.setLaneChangeMode(vid, 0)
            count = self.api.vehicle.getIDCount()
        except self.sim.errors as exc:
            raise SimulationError(f"SUMO failed while building the episode: {exc}.") from None
        if count != self.scenario.num_vehicles:
            raise SimulationError(
                f"only {count} of {self.scenario.num_vehicles} vehicles are left on the ring "
                "when warm-up ends: a vehicle left the simulation."
            )

    def recorder(self) -> tuple[FleetRecorder, float]:
        """A recorder of every vehicle for the episode's metrics, and the fleet's fuel per
        CO2 (``perp_cli.sim.emissions``)."""
        lookup = self.sim.native
        get_distance = lookup("vehicle", "getDistance") if self.options.trajectory else None
        # Lane indices only where there is more than one lane: 40 reads a step more.
        get_lane = lookup("vehicle", "getLaneIndex") if self.scenario.lanes > 1 else None
        recorder = FleetRecorder(
            self.vehicle_ids,
            lookup("vehicle", "getSpeed"),
            fleet_co2_rate(self.files.edges, lookup),
            get_distance,
            get_lane,
        )
        return recorder, fuel_per_co2(self.vehicle_ids, self.api.vehicle)

    def hold(
        self,
        commands: np.ndarray,
        t: int,
        track: str | None,
        states: list[State] | None,
        recorder: FleetRecorder | None,
    ) -> tuple[list[list[float]], int, bool]:
        """Drive one hold from sim step ``t``, ``commands`` (k, n) the advised cars' speeds
        per sim step: per car the speeds a reward reads (``track``: "car", its own; "fleet",
        the mean over every vehicle, one list for all), the sim steps done and whether a
        collision ended it; every vehicle must still be there. Each step's states go into the
        windows, and the ego's into ``states``, when they are kept."""
        set_speed, get_speed, colliding = self._set_speed, self._get_speed, self._colliding
        advance, cars, windows = self._advance, self.advised_ids, self.windows
        per_step_state = windows is not None or states is not None
        fleet = track == "fleet"
        track_speed = track == "car"
        fleet_speeds: list[float] = []
        speeds: list[list[float]] = [fleet_speeds] * len(cars) if fleet else [[] for _ in cars]
        # One advised car (every training of the paper's ring) steps a flat list of speeds,
        # with no per-car loop inside the sim step.
        single = len(cars) == 1
        ego, ego_speeds = cars[0], speeds[0]
        collided = False
        steps = 0
        try:
            for row in commands[0].tolist() if single else commands.T.tolist():
                if single:
                    set_speed(ego, row)
                else:
                    for vid, speed in zip(cars, row, strict=True):
                        set_speed(vid, speed)
                advance()
                steps += 1
                # The fleet recorder reads every speed anyway: the ego's is its return value.
                ego_speed = recorder.record() if recorder is not None else None
                if track_speed:
                    if single:
                        ego_speeds.append(get_speed(ego) if ego_speed is None else ego_speed)
                    else:
                        for car, vid in zip(speeds, cars, strict=True):
                            car.append(get_speed(vid))
                elif fleet:
                    fleet_speeds.append(self._fleet_speed())
                if per_step_state:
                    self._keep_states(windows, states)
                if colliding():
                    collided = True
                    break
            count = self.api.vehicle.getIDCount()
        except self.sim.errors as exc:
            raise SimulationError(
                f"SUMO failed at sim step {t + steps} after warm-up: {exc}."
            ) from None
        if count != self.scenario.num_vehicles:
            raise SimulationError(
                f"only {count} of {self.scenario.num_vehicles} vehicles are left on the ring "
                f"at sim step {t + steps} after warm-up: a vehicle left the simulation."
            )
        return speeds, steps, collided

    def _keep_states(self, windows: list[deque] | None, states: list[State] | None) -> None:
        if windows is not None:
            for j, window in enumerate(windows):
                window.append(self.raw_state(j))
        if states is not None:
            states.append(windows[0][-1] if windows is not None else self.raw_state())

    def episode_metrics(
        self, recorder: FleetRecorder | None, fuel_per_co2: float, collided: bool, step: int
    ) -> dict:
        """What an episode's last info holds from the fleet recorder (none without one):
        its ``metrics`` over the advised cars, and its ``trajectory`` when positions were
        recorded; ``step`` is the collision's sim step (-1 for none)."""
        if recorder is None:
            return {}
        return recorder.episode(
            step_length=self.scenario.step_length,
            fuel_per_co2=fuel_per_co2,
            collided=collided,
            collision_step=step,
            start=self.start,
            circumference=self.scenario.circumference,
            advised=self.advised_indices,
        )

    def colliding_ids(self) -> list[str]:
        """The vehicles in a collision this sim step (SUMO lists both sides)."""
        return sorted(set(self.api.simulation.getCollidingVehiclesIDList()))

    # ----------------------------------------------------------------- reading the ring

    def raw_state(self, car: int = 0) -> State:
        """Advised car ``car``'s (v, v_leader, headway) now, m/s and m (car 0: the ego).
        On several lanes ``__init__`` puts ``_own_lane_state`` in its place."""
        get_speed = self.api.vehicle.getSpeed
        get_distance = self.api.vehicle.getDistance
        vid, leader = self.advised_ids[car], self._leader_ids[car]
        headway = (
            get_distance(leader) - get_distance(vid) + self._headway_offsets[car]
        ) % self.scenario.circumference
        return get_speed(vid), get_speed(leader), headway

    def _own_lane_state(self, car: int = 0) -> State:
        """The state on several lanes: the leader is the car ahead in the advised car's own
        lane (libsumo's ``getLeader``, looking a whole ring ahead), which a lane change can
        make another car at any step. Its gap leaves out the follower's minGap, which is
        added back for perp's bumper-to-bumper headway. Alone in its lane, the car follows
        itself a ring ahead, as on one lane with one car."""
        vehicle, ring = self.api.vehicle, self.scenario.circumference
        vid = self.advised_ids[car]
        speed = vehicle.getSpeed(vid)
        found = vehicle.getLeader(vid, ring)
        if not found or not found[0]:
            return speed, speed, ring - self.scenario.vehicle_length
        leader, gap = found
        return speed, vehicle.getSpeed(leader), gap + vehicle.getMinGap(vid)

    def raw_states(self) -> np.ndarray:
        """Every advised car's state now, (k, 3)."""
        return np.array([self.raw_state(j) for j in range(len(self.advised_ids))])

    def fleet_speeds(self) -> np.ndarray:
        """Every vehicle's speed now (m/s), in ring order from the ego."""
        get_speed = self.api.vehicle.getSpeed
        return np.fromiter(map(get_speed, self.vehicle_ids), float, len(self.vehicle_ids))

    def ring_positions(self) -> np.ndarray:
        """Every front bumper's place along the ring now (m, in [0, L)), ego first."""
        get_distance = self.api.vehicle.getDistance
        odometer = np.fromiter(map(get_distance, self.vehicle_ids), float)
        return np.mod(self.start + odometer, self.scenario.circumference)

    # ----------------------------------------------------------------- inside

    def _bind(self, advised: bool) -> None:
        """The hold's SUMO calls, looked up once per simulation (``Simulation.native``)."""
        lookup = self.sim.native
        self.api = self.sim.api
        self._set_speed = lookup("vehicle", "setSpeed") if advised else _no_advice
        self._get_speed = lookup("vehicle", "getSpeed")
        self._colliding = lookup("simulation", "getCollidingVehiclesNumber")
        # The fleet's mean speed from the arcs' means (every vehicle is on one arc): 8 calls
        # a step, not 40.
        mean_speed = lookup("edge", "getLastStepMeanSpeed")
        on_arc = lookup("edge", "getLastStepVehicleNumber")
        edges, n = tuple(self.files.edges), self.scenario.num_vehicles
        self._fleet_speed = lambda: sum(mean_speed(e) * on_arc(e) for e in edges) / n
        # libsumo.simulationStep adds two Python frames and a pass over traci's step
        # listeners, which perp never registers: about 1 µs of a 70 µs step.
        self._advance = lookup("simulation", "step")

    def _warm_up(self, perturbed: str, keep_window: bool) -> None:
        dt = self.scenario.step_length
        total = max(self.options.warmup_steps, 1)
        api = self.api

        def run_until(step: int) -> None:
            if step > done[0]:
                api.simulationStep(round(step * dt, 6))
                done[0] = step

        done = [0]
        run_until(1)  # the vehicles enter on the first step
        if api.vehicle.getIDCount() != self.scenario.num_vehicles:
            raise SimulationError(
                f"only {api.vehicle.getIDCount()} of {self.scenario.num_vehicles} "
                "vehicles could enter the ring at t = 0: check scenario.initial_state and its gaps."
            )
        p = self.scenario.perturbation_step
        if p is not None and p < total:
            run_until(p)
            # An option, off by default: with random gaps, some seeds stay nearly uniform at
            # step 600, and one car braking to a stop early starts a wave on every seed.
            api.vehicle.slowDown(perturbed, 0.0, self.scenario.perturbation_duration)
        self.windows = None
        if not keep_window:
            run_until(total)
            return
        window_length = self.options.window_length
        self.windows = [deque(maxlen=window_length) for _ in self.advised_ids]
        run_until(max(total - window_length, done[0]))
        for _ in range(total - done[0]):
            api.simulationStep()
            self._keep_states(self.windows, None)
        done[0] = total
        if not self.windows[0]:
            self._keep_states(self.windows, None)


def _no_advice(vehicle: str, speed: float) -> None:
    """The ``"none"`` action's stand-in for ``setSpeed``: the ego is left to IDM."""
