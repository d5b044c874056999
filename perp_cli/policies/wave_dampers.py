"""Classical single-vehicle wave dampers as advisory speed controllers (pure numpy logic).

Two controllers from Stern et al. 2018, "Dissipation of stop-and-go waves via control of
autonomous vehicles: Field experiments", Transportation Research Part C 89 (arXiv
1705.01693), as Flow implements them (``flow/controllers/velocity_controllers.py``,
flow-project/flow): ``FollowerStopper`` and ``PISaturation`` ("PI with saturation").
Each turns the ego's speed, its leader's speed and the bumper-to-bumper gap into an advised
speed in [0, v_max]; ``advisor(s)`` takes perp's normalised observation, like
``perp_cli.policies.pcp.PCPAdvisor``.

Flow returns an acceleration ``(v_cmd − v) / sim_step`` (PISaturation's capped at the
vehicle's max accel); here the commanded speed itself is the advice and the driver model
and SUMO do the rest. This module must not import SUMO, torch or the config: it is the
controllers' arithmetic only; choosing U (perp: the OSL equilibrium speed) is the caller's.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


class _RingAdvisor:
    """What both dampers share: the ring's ``circumference`` (m) and ``v_max`` (m/s, the
    scenario's ``max_speed``), which decode perp's observation and cap the advice."""

    def __init__(self, *, circumference: float, v_max: float) -> None:
        if not v_max > 0:
            raise ValueError(f"v_max must be positive, got {v_max}")
        if not circumference > 0:
            raise ValueError(f"circumference must be positive, got {circumference}")
        self.circumference = float(circumference)
        self.v_max = float(v_max)

    def advise(self, v_ego: float, v_leader: float, gap: float) -> float:
        raise NotImplementedError

    def capped(self, v_cmd: float) -> float:
        """``v_cmd`` clipped to [0, v_max]."""
        return min(max(v_cmd, 0.0), self.v_max)

    def __call__(self, state: np.ndarray) -> float:
        """Advice for perp's ``s = (v_ego/v_max, v_leader/v_max, headway/circumference)``;
        extra entries are ignored."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.size < 3:
            raise ValueError(
                f"a wave damper needs s = (v_ego, v_leader, headway), got {s.size} values"
            )
        v_ego, v_leader = float(s[0]) * self.v_max, float(s[1]) * self.v_max
        return self.advise(v_ego, v_leader, float(s[2]) * self.circumference)


# --------------------------------------------------------------------------- FollowerStopper


@dataclass(frozen=True)
class FollowerStopperParams:
    """The FollowerStopper's constants: Stern et al. 2018's, the same numbers in Flow."""

    base_gaps: tuple[float, float, float] = (4.5, 5.25, 6.0)
    """Δx_k^0 (m), k = 1, 2, 3: the region boundaries when the ego is not closing in
    (Flow's ``dx_1_0, dx_2_0, dx_3_0``). Must increase strictly."""

    decelerations: tuple[float, float, float] = (1.5, 1.0, 0.5)
    """d_k (m/s²): each boundary moves out by Δv²/(2 d_k) while the ego closes in
    (Flow's ``d_1, d_2, d_3``). Positive and non-increasing, so Δx_1 < Δx_2 < Δx_3."""

    def __post_init__(self) -> None:
        x, d = self.base_gaps, self.decelerations
        if len(x) != 3 or len(d) != 3:
            raise ValueError("base_gaps and decelerations need three values each")
        if not 0 <= x[0] < x[1] < x[2]:
            raise ValueError(f"base_gaps must be non-negative and increase strictly, got {x}")
        if not d[0] >= d[1] >= d[2] > 0:
            raise ValueError(f"decelerations must be positive and non-increasing, got {d}")


class FollowerStopper(_RingAdvisor):
    """``advise(v_ego, v_leader, gap) -> v_cmd``: drive at U unless the leader is close.

    With Δv = min(v_leader − v_ego, 0), Δx_k = Δx_k^0 + Δv²/(2 d_k) and
    r = min(max(v_leader, 0), U)::

        v_cmd = 0                                      if gap ≤ Δx_1
                r (gap − Δx_1)/(Δx_2 − Δx_1)           if Δx_1 < gap ≤ Δx_2
                r + (U − r)(gap − Δx_2)/(Δx_3 − Δx_2)  if Δx_2 < gap ≤ Δx_3
                U                                      if gap > Δx_3

    then clipped to [0, v_max]. Stateless: ``reset()`` does nothing.

    Arguments: ``desired_speed`` U (m/s; perp passes the ring's OSL equilibrium speed);
    ``circumference`` (m) and ``v_max`` (m/s) decode the observation of ``__call__``, and
    ``v_max`` caps the advice.
    """

    def __init__(
        self,
        desired_speed: float,
        *,
        circumference: float,
        v_max: float,
        params: FollowerStopperParams | None = None,
    ) -> None:
        if not desired_speed >= 0:
            raise ValueError(f"desired_speed must be non-negative, got {desired_speed}")
        super().__init__(circumference=circumference, v_max=v_max)
        self.desired_speed = float(desired_speed)
        self.params = params or FollowerStopperParams()

    def boundaries(self, v_ego: float, v_leader: float) -> tuple[float, float, float]:
        """Δx_1, Δx_2, Δx_3 (m) for these speeds."""
        closing_sq = min(v_leader - v_ego, 0.0) ** 2
        (x1, x2, x3), (d1, d2, d3) = self.params.base_gaps, self.params.decelerations
        return (
            x1 + closing_sq / (2.0 * d1),
            x2 + closing_sq / (2.0 * d2),
            x3 + closing_sq / (2.0 * d3),
        )

    def reset(self) -> None:
        """Nothing to clear (kept so both dampers share one interface)."""

    def advise(self, v_ego: float, v_leader: float, gap: float) -> float:
        """The advised speed (m/s) in [0, v_max] for the ego's state."""
        u = self.desired_speed
        dx1, dx2, dx3 = self.boundaries(v_ego, v_leader)
        r = min(max(v_leader, 0.0), u)
        if gap <= dx1:
            v_cmd = 0.0
        elif gap <= dx2:
            v_cmd = r * (gap - dx1) / (dx2 - dx1)
        elif gap <= dx3:
            # The paper's r + (U − r)·… (as in independent implementations, e.g.
            # shihabict/carla_simulation), continuous at Δx_2 and Δx_3. Flow differs here:
            # flow-project/flow master has `v + (v_des - this_vel) * ...` (the ego's own
            # speed in place of r, so the command jumps at Δx_3), and its older releases
            # (e.g. mawright/flow) used this_vel for r as well, with no min(max(v_lead, 0), U).
            v_cmd = r + (u - r) * (gap - dx2) / (dx3 - dx2)
        else:
            v_cmd = u
        return self.capped(v_cmd)

    def __repr__(self) -> str:
        return f"FollowerStopper(desired_speed={self.desired_speed:.4f}, params={self.params})"


# ------------------------------------------------------------------------------ PISaturation


@dataclass(frozen=True)
class PISaturationParams:
    """The PI-with-saturation constants, each as Flow's ``PISaturation`` sets it.

    Stern et al. 2018 describe this law; the numbers and the update order are read from
    Flow's code (flow-project/flow ``velocity_controllers.py``, identical in its older
    releases; one later variant averages 60 s instead of 38), the paper's own text not
    being at hand to check them against.
    """

    window_s: float = 38.0
    """Seconds of the ego's own speeds averaged into U (Flow: ``int(38 / sim_step)``
    samples). Converted to calls of ``advise`` with the controller's ``dt``."""

    blend_width: float = 2.0
    """γ (m): α = clip((gap − Δx_s)/γ, 0, 1) ramps from following the leader's speed
    (α = 0) to tracking v_target (α = 1) over this much gap (Flow ``gamma = 2``)."""

    gap_lower: float = 7.0
    """g_l (m): below this gap no catch-up speed is added to U (Flow ``g_l = 7``)."""

    gap_upper: float = 30.0
    """g_u (m): from this gap on the whole catch-up speed is added (Flow ``g_u = 30``)."""

    catch_up_speed: float = 1.0
    """v_catch (m/s): v_target = U + v_catch · clip((gap − g_l)/(g_u − g_l), 0, 1)
    (Flow ``v_catch = 1``)."""

    safe_gap_min: float = 4.0
    """The floor (m) of the safe gap Δx_s = max(safe_gap_time · Δv, safe_gap_min)
    (Flow ``dx_s = max(2 * dv, 4)``)."""

    safe_gap_time: float = 2.0
    """The factor (s) on Δv = v_leader − v_ego in Δx_s (Flow's 2). Δv is signed, as in
    Flow: a leader pulling away widens Δx_s, one being closed on leaves it at the floor."""

    initial_command: float = 0.0
    """v_cmd before the first call (m/s), the filter's starting value (Flow ``v_cmd = 0``).
    With 0 the first advice is β·(…), between half and all of the unfiltered command."""

    def __post_init__(self) -> None:
        if not self.window_s > 0:
            raise ValueError(f"window_s must be positive, got {self.window_s}")
        if not self.blend_width > 0:
            raise ValueError(f"blend_width must be positive, got {self.blend_width}")
        if not self.gap_upper > self.gap_lower:
            raise ValueError(
                f"gap_upper ({self.gap_upper}) must exceed gap_lower ({self.gap_lower})"
            )


class PISaturation(_RingAdvisor):
    """``advise(v_ego, v_leader, gap) -> v_cmd``: drive at your own recent mean speed.

    Per call, with Δv = v_leader − v_ego (Flow ``PISaturation.get_accel``, in its order)::

        Δx_s     = max(2 Δv, 4)
        history ← v_ego;  U = mean(history)           (the last window_s / dt calls)
        v_target = U + v_catch · clip((gap − g_l)/(g_u − g_l), 0, 1)
        α        = clip((gap − Δx_s)/γ, 0, 1);  β = 1 − α/2
        v_cmd    = β (α v_target + (1 − α) v_leader) + (1 − β) v_cmd_prev

    The advice is v_cmd clipped to [0, v_max]; the filter keeps the unclipped v_cmd, as
    Flow does. Below Δx_s it advises the leader's speed, never a stop: it has no collision
    avoidance of its own (Flow leaves that to SUMO; in perp it is ``ego_safety``'s job).

    Calls, not sim steps: perp calls an advisor once per decision, every δ sim steps of
    0.1 s, so ``dt`` is the time between calls (δ · 0.1 s) and the history holds the last
    ``window_calls = max(1, round(window_s / dt))`` calls' speeds (380 at δ = 1, 4 at
    δ = 100). Flow appends, then deletes the oldest when the list reaches
    ``int(38 / sim_step)``, so it averages one sample fewer (379 at 0.1 s); not copied.
    The β filter and the history are per call as well, so at a larger δ they smooth over
    longer times than Flow's per-0.1-s controller.

    Arguments: ``dt`` (s between calls); ``circumference`` (m) and ``v_max`` (m/s) decode
    the observation of ``__call__``, and ``v_max`` caps the advice.
    """

    def __init__(
        self,
        *,
        dt: float,
        circumference: float,
        v_max: float,
        params: PISaturationParams | None = None,
    ) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt (seconds between calls) must be positive, got {dt}")
        super().__init__(circumference=circumference, v_max=v_max)
        self.dt = float(dt)
        self.params = params or PISaturationParams()
        self.window_calls = max(1, round(self.params.window_s / self.dt))
        self._history: deque[float] = deque(maxlen=self.window_calls)
        self._v_cmd = self.params.initial_command

    @property
    def history(self) -> tuple[float, ...]:
        """The ego speeds (m/s) U is averaged over, oldest first."""
        return tuple(self._history)

    @property
    def command(self) -> float:
        """The filter's last (unclipped) v_cmd, or ``initial_command`` before any call."""
        return self._v_cmd

    def reset(self) -> None:
        """Forget the speed history and the previous command (call at each episode start)."""
        self._history.clear()
        self._v_cmd = self.params.initial_command

    def advise(self, v_ego: float, v_leader: float, gap: float) -> float:
        """The advised speed (m/s) in [0, v_max]; updates the history and the filter."""
        p = self.params
        safe_gap = max(p.safe_gap_time * (v_leader - v_ego), p.safe_gap_min)
        self._history.append(float(v_ego))
        u = sum(self._history) / len(self._history)
        catch_up = min(max((gap - p.gap_lower) / (p.gap_upper - p.gap_lower), 0.0), 1.0)
        v_target = u + p.catch_up_speed * catch_up
        alpha = min(max((gap - safe_gap) / p.blend_width, 0.0), 1.0)
        beta = 1.0 - 0.5 * alpha
        self._v_cmd = (
            beta * (alpha * v_target + (1.0 - alpha) * v_leader) + (1.0 - beta) * self._v_cmd
        )
        return self.capped(self._v_cmd)

    def __repr__(self) -> str:
        return (
            f"PISaturation(dt={self.dt:g}, window_calls={self.window_calls}, params={self.params})"
        )
