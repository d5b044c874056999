"""``TwinRing``: B rings of the scenario stepped together in numpy, as SUMO 1.28 steps one.

SUMO stays the judge (design §1.6): the twin copies what SUMO does on this scenario and
nothing more, and ``bench/twin_fidelity.py`` measures it against SUMO. Every rule below was
read from SUMO's source and then checked against libsumo step by step (speeds agree to
1e-12 m/s over 4,600 steps with the authors' start, with and without speed factors, under
speed modes 27 and 31):

* Semi-implicit Euler with step ``dt``: every vehicle plans from the previous step's
  positions and speeds, then all move, ``x += v_next · dt``.
* The step vehicles are inserted (``depart="now"``) they stand still; they move from the next.
* IDM (``MSCFModel_IDM::_v``, one iteration at dt = 0.1 s, idmStepping 0.25):
  ``v + dt · a · (1 − (v/v0)^δ − (s*/g)²)`` floored at 0, with ``s* = minGap +
  max(0, v·T + v·(v − v_l)/(2√(a·b)))``, ``g`` the bumper-to-bumper gap (at least 1 mm)
  and ``v0 = min(lane limit · speedFactor, maxSpeed)``.
* Leaders (``MSVehicle::planMoveInternal``): a vehicle follows the car ahead of it on its own
  arc, and also the rearmost car on the next arc (the one whose front or back is on it):
  its planned speed is the lower of the two IDM speeds. A car further away than the next arc
  is not seen (the look-ahead is the brake gap, shorter than an arc here); with nobody seen
  a car drives IDM's free road. This is why the front of each standing platoon accelerates
  at exactly ``accel`` until the other platoon's rear comes onto the next arc.
* Braking bounds (``MSCFModel::finalizeSpeed``): a human brakes at most
  ``max(decel, min(emergencyDecel, 1.5))`` per second unless its IDM speed asks for more,
  and then at most ``emergencyDecel`` (9 m/s², SUMO's passenger default); a speed under
  1e-5 m/s is 0.
* A command of −1 (a distracted driver's ``FOLLOW_IDM``) is SUMO's ``setSpeed(-1)``: the
  car drives IDM that step like a human, with its own minGap, under any speed mode.
* The advised ego (``MSVehicle::Influencer::influenceSpeed``): the commanded speed, capped
  by its IDM speed (bit 0), by ``v + accel·dt`` and its lane speed (bit 1); mode 31 also
  floors it at
  ``v − decel·dt`` (bit 2), mode 27 does not, mode 32 applies the command as it is.
* Collisions (``MSLane::detectCollisions``): a follower whose bumper gap drops below
  ``collisionMinGapFactor · minGap`` (IDM: 0.1) by more than SUMO's NUMERICAL_EPS (1 mm),
  checked as SUMO checks it, per arc: between cars whose fronts are on the same arc, and
  behind a leader that straddles the arc's end only when the follower is the arc's only
  car. SUMO therefore sees some collisions late, once the follower's front is past the
  arc's end; the twin sees them at the same step.
* Speed factors: ``normc(1, speedDev, 0.2, 2)`` rounded to 4 decimals, as SUMO draws them
  (from its own generator, so the twin's values are not SUMO's: pass SUMO's to compare).

No SUMO, gymnasium or torch here: pure numpy over arrays of shape (B, N), vehicle 0 the ego
and vehicle i + 1 vehicle i's leader, as in ``perp_cli.sim.network``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from perp_cli.config import ScenarioConfig
from perp_cli.errors import UserError
from perp_cli.sim import network

NUM_ARCS = network.NUM_ARCS

#: SUMO's emergency deceleration for the passenger class (m/s²).
EMERGENCY_DECEL = 9.0
#: IDM's collisionMinGapFactor in SUMO 1.28 (0.5 in some older releases).
COLLISION_MIN_GAP_FACTOR = 0.1
#: SUMO's NUMERICAL_EPS (m): a gap this far below the collision gap is a collision.
NUMERICAL_EPS = 0.001
#: The gap IDM never divides by less than (SUMO's NUMERICAL_EPS in ``_v``).
MIN_IDM_GAP = 0.001
#: SUMO's NUMERICAL_EPS_SPEED at dt = 0.1 s: a human's speed below it is set to 0.
STOP_SPEED = 1e-5
#: What IDM's free-road term uses as the gap (``MSCFModel_IDM::freeSpeed``).
FREE_ROAD_GAP = 1e6
#: SUMO's speed-factor draw: normal, resampled outside these bounds, rounded to 4 decimals.
SPEED_FACTOR_BOUNDS = (0.2, 2.0)
SPEED_FACTOR_DECIMALS = 4
#: The ego speed modes the twin implements (perp_cli.sim.options.SPEED_MODES's values).
EGO_MODES = (27, 31, 32)


def check_scenario(scenario: ScenarioConfig) -> None:
    """Refuse what the twin does not copy from SUMO (one sentence, before any work)."""
    if scenario.lanes > 1:
        raise UserError(
            f"the twin is a one-lane ring, not scenario.lanes = {scenario.lanes}: train on "
            "SUMO, the backend that runs several lanes (pcp.backend = 'sumo', "
            "residual.backend = 'sumo')."
        )
    if scenario.perturbation_step is not None:
        raise UserError(
            "the twin has no perturbation (SUMO's slowDown): set scenario.perturbation_step "
            "to None or train with backend 'sumo'."
        )
    if not math.isclose(scenario.step_length, 0.1):
        # One IDM iteration per step holds only for steps under 0.375 s (idmStepping 0.25).
        raise UserError(
            f"the twin copies SUMO at scenario.step_length 0.1 s, not {scenario.step_length:g}: "
            "train with backend 'sumo'."
        )


def speed_factors(speed_dev: float, size: tuple[int, ...], rng: np.random.Generator):
    """Per-vehicle speed factors as SUMO draws them for ``speedDev`` (``normc``, rounded)."""
    if speed_dev == 0:
        return np.ones(size)
    low, high = SPEED_FACTOR_BOUNDS
    factors = rng.normal(1.0, speed_dev, size)
    bad = (factors < low) | (factors > high)
    while bad.any():
        factors[bad] = rng.normal(1.0, speed_dev, int(bad.sum()))
        bad = (factors < low) | (factors > high)
    return np.round(factors, SPEED_FACTOR_DECIMALS)


class TwinRing:
    """B rings of ``scenario`` at once; ``x`` (front bumpers, m, unwrapped) and ``v`` (m/s).

    ``start(positions, factors)`` puts the standing vehicles on the rings (the insertion
    step); ``step(command)`` advances every ring one sim step and returns which collided.
    ``advise(mode, rings)`` turns the advised cars of those rings (``scenario.advised`` of
    them, the ego first, ``network.advised_indices``) into advised cars: their speed mode
    and ``scenario.ego_min_gap``; before that each is the IDM human it is in warm-up.
    """

    def __init__(self, scenario: ScenarioConfig, batch: int) -> None:
        check_scenario(scenario)
        s = self.scenario = scenario
        shape = (batch, s.num_vehicles)
        self.x = np.zeros(shape)
        self.v = np.zeros(shape)
        self.v0 = np.full(shape, min(s.lane_speed_limit, s.max_speed))
        self.min_gap = np.full(shape, s.min_gap)
        #: The advised cars' places in ring order, and each vehicle's slot among them (-1
        #: for a human): a command row holds one speed per advised car.
        self.advised = np.array(network.advised_indices(s.num_vehicles, s.advised))
        self._slot = np.full(s.num_vehicles, -1, dtype=np.int64)
        self._slot[self.advised] = np.arange(len(self.advised))
        #: Per vehicle: 0 while a human (warm-up, no advice, or never advised), else the
        #: advised car's speed mode.
        self.mode = np.zeros(shape, dtype=np.int64)
        # Each car's arc and its back bumper's, as the last step left them: the next step
        # plans on the same positions, so the kernel reuses them (SUMO's lane of each).
        self._arc = np.zeros(shape, dtype=np.int64)
        self._back_arc = np.zeros(shape, dtype=np.int64)
        self._all = np.arange(batch, dtype=np.int64)
        self._no_command = np.zeros((batch, len(self.advised)))
        dt = s.step_length
        # The kernel's constants, in its order (``_step``).
        self._params = np.array([
            s.circumference, s.circumference / network.NUM_ARCS, s.vehicle_length, dt,
            s.accel, s.tau, s.idm_delta, 2.0 * math.sqrt(s.accel * s.decel), s.max_speed,
            max(s.decel, min(EMERGENCY_DECEL, 1.5)) * dt, EMERGENCY_DECEL * dt, s.decel * dt,
        ])  # fmt: skip

    # ----------------------------------------------------------------- episodes

    def start(self, rings: np.ndarray, positions: np.ndarray, factors: np.ndarray) -> None:
        """Stand the vehicles of ``rings`` at ``positions`` (front bumpers, (k, N)) with their
        speed factors; this is SUMO's insertion step, in which nobody moves."""
        s = self.scenario
        self.x[rings] = positions
        self.v[rings] = 0.0
        self.v0[rings] = np.minimum(s.lane_speed_limit * factors, s.max_speed)
        self.min_gap[rings] = s.min_gap
        self.mode[rings] = 0
        _place(self.x, np.asarray(rings, dtype=np.int64), self._arc, self._back_arc, self._params)

    def advise(self, rings: np.ndarray, mode: int) -> None:
        """After warm-up: the advised cars of ``rings`` take commands under speed ``mode``."""
        if mode not in EGO_MODES:
            raise UserError(f"the twin implements the ego speed modes {EGO_MODES}, not {mode}.")
        cars = np.ix_(np.asarray(rings, dtype=np.int64), self.advised)
        self.mode[cars] = mode
        self.min_gap[cars] = self.scenario.ego_min_gap

    # ----------------------------------------------------------------- one sim step

    def step(self, command: np.ndarray | None = None, rings: np.ndarray | None = None):
        """One sim step of ``rings`` (all by default): the humans drive IDM, the advised cars
        drive ``command`` (m/s: (r, k), a row per ring of one speed per advised car, or (r,)
        with one advised car) within their speed mode. Returns an (r,) bool array: which of
        those rings had a collision in this step."""
        if rings is None:
            rings = self._all
        if command is None:
            if (self.mode[rings] != 0).any():
                raise ValueError("an advised car needs a command")
            command = self._no_command[: len(rings)]
        command = np.asarray(command, dtype=np.float64).reshape(len(rings), len(self.advised))
        return _step(
            self.x, self.v, self.v0, self.min_gap, self.mode, self._arc, self._back_arc,
            np.asarray(rings, dtype=np.int64), command, self._slot, self._params,
        )  # fmt: skip

    def warm_up(self, rings: np.ndarray, steps: int) -> None:
        """``steps`` sim steps of ``rings``, humans only (their egos not yet advised), in
        one kernel call: what ``step()`` would do ``steps`` times, ignoring collisions as a
        warm-up does, without a Python round trip per step."""
        rings = np.asarray(rings, dtype=np.int64)
        if (self.mode[rings] != 0).any():
            raise ValueError("warm_up() is for rings whose cars are not advised yet")
        if steps > 0:
            _advance(
                self.x, self.v, self.v0, self.min_gap, self.mode, self._arc, self._back_arc,
                rings, self._no_command[: len(rings)], self._slot, self._params, steps,
            )  # fmt: skip


@njit(cache=True)
def _advance(x, v, v0, min_gap, mode, arc, back_arc, rings, command, slot, params, steps):
    """``steps`` sim steps of ``rings`` in one call (warm-up: nothing is read between)."""
    for _ in range(steps):
        _step(x, v, v0, min_gap, mode, arc, back_arc, rings, command, slot, params)


@njit(cache=True)
def _place(x, rings, arc, back_arc, params):
    """The arcs of every car's front and back bumper in ``rings``, as ``_step`` leaves
    them after a move."""
    for b in rings:
        _place_ring(x[b], arc[b], back_arc[b], params[0], params[1], params[2])


@njit(cache=True, inline="always")
def _place_ring(xb, arc, back_arc, circumference, arc_length, length):
    """One ring's arcs of each car's front and back bumper (the lane SUMO has it on)."""
    for i in range(xb.shape[0]):
        arc[i] = math.floor((xb[i] % circumference) / arc_length)
        back_arc[i] = math.floor(((xb[i] - length) % circumference) / arc_length)


@njit(cache=True, inline="always")
def _ahead(d, circumference):
    """``d % circumference`` (Python's float modulo) without its fmod call in the one case
    that occurs on a ring, a difference of odometers within one lap: there fmod(d, c) is
    d, so the result is d, or d + c when d < 0, the same float either way."""
    if -circumference < d < circumference:
        return d + circumference if d < 0 else d
    return d % circumference


@njit(cache=True)
def _idm(gap, v, v_leader, v0, min_gap, tau, two_sqrt_ab, accel, delta, dt):
    """``MSCFModel_IDM::_v`` with one iteration: the next speed behind a leader."""
    s = min_gap + max(0.0, v * tau + v * (v - v_leader) / two_sqrt_ab)
    g = max(gap, MIN_IDM_GAP)
    acc = accel * (1.0 - (v / v0) ** delta - (s * s) / (g * g))
    return max(0.0, v + acc * dt)


@njit(cache=True)
def _step(x, v, v0, min_gap, mode, ring_arc, ring_back_arc, rings, command, slot, params):
    """One sim step of ``rings`` in place (the class docstring's rules); which collided.
    ``ring_arc`` / ``ring_back_arc`` hold each car's arcs, read at the start and rewritten
    after the move; ``command[r, slot[i]]`` is advised car i's speed on ring ``rings[r]``."""
    circumference, arc_length, length, dt, accel, tau, delta = params[:7]
    two_sqrt_ab, max_speed, comfort_brake, emergency_brake, ego_brake = params[7:]
    n = x.shape[1]
    arcs = NUM_ARCS
    collided = np.zeros(rings.shape[0], dtype=np.bool_)
    ahead = np.empty(n, dtype=np.int64)
    new_v = np.empty(n)
    for r in range(rings.shape[0]):
        b = rings[r]
        xb, vb = x[b], v[b]
        arc, back_arc = ring_arc[b], ring_back_arc[b]
        # The first car ahead on another arc: nobody overtakes on one lane, so the cars on
        # one arc are consecutive in ring order; walk backwards from an arc change.
        change = -1
        for i in range(n):
            if arc[i + 1 if i + 1 < n else 0] != arc[i]:
                change = i
                break
        if change < 0:  # every car on one arc (a tiny fleet): only the leader is seen
            for i in range(n):
                ahead[i] = i + 1 if i + 1 < n else 0
        else:
            for k in range(n):
                i = change - k if change >= k else change - k + n
                after = i + 1 if i + 1 < n else 0
                ahead[i] = after if arc[after] != arc[i] else ahead[after]
        for i in range(n):
            lead = i + 1 if i + 1 < n else 0
            gap = _ahead(xb[lead] - xb[i], circumference) - length
            planned = _idm(gap, vb[i], vb[lead], v0[b, i], min_gap[b, i], tau, two_sqrt_ab,
                           accel, delta, dt)  # fmt: skip
            j = ahead[i]
            seen = (arc[j] - arc[i]) % arcs == 1 or (back_arc[j] - arc[i]) % arcs == 1
            if seen:
                gap_j = _ahead(xb[j] - xb[i], circumference) - length
                following = _idm(gap_j, vb[i], vb[j], v0[b, i], min_gap[b, i], tau,
                                 two_sqrt_ab, accel, delta, dt)  # fmt: skip
                planned = min(planned, following) if arc[lead] == arc[i] else following
            elif arc[lead] != arc[i]:
                # Nobody seen: freeSpeed, IDM towards the desired speed with no minGap.
                planned = _idm(FREE_ROAD_GAP, vb[i], v0[b, i], v0[b, i], 0.0, tau,
                               two_sqrt_ab, accel, delta, dt)  # fmt: skip
            car_mode = mode[b, i]
            # A command below 0 (the driver's FOLLOW_IDM, SUMO's setSpeed(-1)) gives the car
            # back to IDM for this step, whatever its speed mode: measured in SUMO 1.28,
            # modes 31 and 32 then drive alike, with a human's braking bounds.
            if car_mode != 0 and command[r, slot[i]] < 0.0:
                car_mode = 0
            if car_mode == 0:
                # A human's braking bounds; IDM never asks more than accel·dt.
                floor = min(max(vb[i] - comfort_brake, 0.0), max(planned, vb[i] - emergency_brake))
                speed = max(floor, planned)
                new_v[i] = 0.0 if speed < STOP_SPEED else speed
            elif car_mode == 32:
                new_v[i] = command[r, slot[i]]
            else:
                capped = min(command[r, slot[i]], planned, vb[i] + accel * dt, max_speed, v0[b, i])
                if car_mode == 31:
                    capped = max(capped, max(vb[i] - ego_brake, 0.0))
                new_v[i] = capped
        for i in range(n):
            vb[i] = new_v[i]
            xb[i] += new_v[i] * dt
        # SUMO's collision check, on the arcs after the move (the module docstring).
        _place_ring(xb, arc, back_arc, circumference, arc_length, length)
        for i in range(n):
            lead = i + 1 if i + 1 < n else 0
            behind = i - 1 if i > 0 else n - 1
            alone = arc[behind] != arc[i] and arc[lead] != arc[i]
            checked = arc[lead] == arc[i] or (back_arc[lead] == arc[i] and alone)
            gap = _ahead(xb[lead] - xb[i], circumference) - length
            if checked and gap - COLLISION_MIN_GAP_FACTOR * min_gap[b, i] < -NUMERICAL_EPS:
                collided[r] = True
    return collided
