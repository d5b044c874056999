"""The numbers the PeRP paper prints, as plain data (design §7).

Everything here is the *paper's* result, copied from the tables of its LaTeX source
(``tab:quantitative`` = Table I for δ = 10, 20, 50, 100; ``tab:quantitative_1`` for δ = 1;
``tab:quantitative_emissions``; ``tab:quantitative_collisions``). It exists only to be printed
beside our numbers, labelled as the paper's. Nothing in perp may use it as a result, a default
or an expected value in an equality test.

Policies are keyed by perp's short names (``osl``, ``pcp``, ``vrp``, ``tarp``, ``perp``) and
hold lengths by δ in simulation steps.
"""

from __future__ import annotations

from typing import NamedTuple


class SpeedStd(NamedTuple):
    """One cell pair of Table I: mean fleet speed (m/s) and the ego's speed std ("Avg. Std")."""

    avg_speed: float
    avg_std: float


class MeanStd(NamedTuple):
    """Mean ± std over rollouts, as the emissions table prints it."""

    mean: float
    std: float


PAPER_DELTAS: tuple[int, ...] = (1, 10, 20, 50, 100)
"""The hold lengths the paper evaluates (δ = 1 is in its appendix table)."""

OPTIMAL_SPEED: float = 8.650
"""The paper's "Optimal" row (m/s): the ring's uniform-flow speed. It prints no std for it."""

OSL_RESULT = SpeedStd(6.764, 1.768)
"""The paper's OSL row. OSL does not depend on δ; the paper prints it once (δ = 10 column of
Table I and again in the δ = 1 table)."""

SPEED: dict[tuple[str, int], SpeedStd] = {
    # Table I (tab:quantitative)
    ("pcp", 10): SpeedStd(7.891, 1.477),
    ("pcp", 20): SpeedStd(8.206, 1.635),
    ("pcp", 50): SpeedStd(7.527, 1.901),
    ("pcp", 100): SpeedStd(6.449, 1.847),
    ("vrp", 10): SpeedStd(8.031, 1.513),
    ("vrp", 20): SpeedStd(8.220, 1.620),
    ("vrp", 50): SpeedStd(7.638, 2.023),
    ("vrp", 100): SpeedStd(6.576, 1.944),
    ("tarp", 10): SpeedStd(8.055, 1.454),
    ("tarp", 20): SpeedStd(8.222, 1.627),
    ("tarp", 50): SpeedStd(7.816, 1.967),
    ("tarp", 100): SpeedStd(6.467, 2.016),
    ("perp", 10): SpeedStd(8.077, 1.449),
    ("perp", 20): SpeedStd(8.235, 1.588),
    ("perp", 50): SpeedStd(7.848, 1.953),
    ("perp", 100): SpeedStd(6.704, 1.842),
    # the δ = 1 table (tab:quantitative_1)
    ("pcp", 1): SpeedStd(8.033, 1.596),
    ("vrp", 1): SpeedStd(8.054, 1.667),
    ("tarp", 1): SpeedStd(8.153, 1.612),
    ("perp", 1): SpeedStd(8.169, 1.617),
}
"""Avg. speed / Avg. std of the learned policies per (policy, δ); OSL is in ``OSL_RESULT``."""

EMISSIONS_E8: dict[tuple[str, int], MeanStd] = {
    # tab:quantitative_emissions: "All values are to the order of 10^8" (Σ CO2 mg/s over
    # vehicles and steps, no dt factor: our ``co2_paper`` / 1e8)
    ("pcp", 1): MeanStd(3.028, 0.319),
    ("pcp", 10): MeanStd(3.006, 0.044),
    ("pcp", 20): MeanStd(3.036, 0.085),
    ("pcp", 50): MeanStd(3.015, 0.103),
    ("pcp", 100): MeanStd(3.065, 0.459),
    ("vrp", 1): MeanStd(3.020, 0.317),
    ("vrp", 10): MeanStd(3.064, 0.082),
    ("vrp", 20): MeanStd(3.044, 0.081),
    ("vrp", 50): MeanStd(2.945, 0.064),
    ("vrp", 100): MeanStd(2.955, 0.433),
    ("tarp", 1): MeanStd(3.061, 0.097),
    ("tarp", 10): MeanStd(3.083, 0.074),
    ("tarp", 20): MeanStd(3.044, 0.077),
    ("tarp", 50): MeanStd(2.960, 0.065),
    ("tarp", 100): MeanStd(2.916, 0.523),
    ("perp", 1): MeanStd(3.048, 0.081),
    ("perp", 10): MeanStd(3.064, 0.079),
    ("perp", 20): MeanStd(3.062, 0.083),
    ("perp", 50): MeanStd(2.938, 0.301),
    ("perp", 100): MeanStd(2.913, 0.521),
}
"""Total CO2 per rollout in the paper's unit (×10^8), mean ± std per (policy, δ)."""

COLLISIONS: dict[tuple[str, int], int] = {
    # tab:quantitative_collisions: collisions out of 100 rollouts
    ("pcp", 1): 2,
    ("pcp", 10): 4,
    ("pcp", 20): 0,
    ("pcp", 50): 0,
    ("pcp", 100): 4,
    ("vrp", 1): 2,
    ("vrp", 10): 0,
    ("vrp", 20): 0,
    ("vrp", 50): 0,
    ("vrp", 100): 4,
    ("tarp", 1): 0,
    ("tarp", 10): 0,
    ("tarp", 20): 0,
    ("tarp", 50): 0,
    ("tarp", 100): 6,
    ("perp", 1): 0,
    ("perp", 10): 0,
    ("perp", 20): 0,
    ("perp", 50): 2,
    ("perp", 100): 5,
}
"""Number of colliding rollouts (of 100) per (policy, δ)."""

ROLLOUTS: int = 100
"""Rollouts per (policy, δ) behind every number above."""


def speed(policy: str, delta: int) -> SpeedStd | None:
    """The paper's Avg. speed / Avg. std for a policy at δ, or None where it prints none.

    OSL is returned at every δ the paper evaluates because it does not depend on δ.
    """
    if policy == "osl":
        return OSL_RESULT if delta in PAPER_DELTAS else None
    return SPEED.get((policy, delta))


TABLE_I_FIELDS: dict[str, str] = {"avg_speed": "avg_speed", "speed_std": "avg_std"}
"""Our metrics that Table I prints, each with its field in ``SpeedStd`` (the paper's "Avg.
Std" is our ``speed_std``, the ego's)."""


def speed_difference(policy: str, baseline: str, delta: int, metric: str) -> float | None:
    """The difference of the paper's two Table I means, ``policy`` − ``baseline`` at δ, for a
    metric of ``TABLE_I_FIELDS``; None where the paper prints either not."""
    ours, theirs = speed(policy, delta), speed(baseline, delta)
    if ours is None or theirs is None:
        return None
    field = TABLE_I_FIELDS[metric]
    return getattr(ours, field) - getattr(theirs, field)


def emissions(policy: str, delta: int) -> MeanStd | None:
    """The paper's emissions (×10^8, mean ± std) for a policy at δ, or None."""
    return EMISSIONS_E8.get((policy, delta))


def collisions(policy: str, delta: int) -> int | None:
    """The paper's collision count (of 100 rollouts) for a policy at δ, or None."""
    return COLLISIONS.get((policy, delta))
