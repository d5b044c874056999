"""The names and domain constants every layer shares, defined once (the CLI's choices too).

Pure Python (the standard library's dataclasses alone), so that the CLI can offer these as
choices, and the report label its metrics, without loading anything heavy.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Every policy perp evaluates, in the row order of every table: the baselines that learn
#: nothing first (no advice, the constant OSL, the two wave dampers), then the paper's.
POLICIES: tuple[str, ...] = (
    "human", "osl", "fs", "pi", "osl-oracle", "fs-oracle", "pcp", "vrp", "tarp", "perp"
)  # fmt: skip
#: Baselines with no trained artifact: ``human`` (no advice: the ego drives IDM like the
#: other 39), ``osl`` (the equilibrium speed), ``fs`` (FollowerStopper), ``pi`` (PI with
#: saturation).
UNLEARNED_POLICIES: tuple[str, ...] = ("human", "osl", "fs", "pi", "osl-oracle", "fs-oracle")
#: Baselines that know each advised car's driver trait, which no deployed advice can: they
#: say what advice *could* do (design §6.6), and no table counts them as learned or as a
#: baseline a learned policy must beat. ``osl-oracle`` advises v_eq − trait, ``fs-oracle``
#: FollowerStopper's command − trait; with a perfect driver (trait 0) each is its plain twin.
ORACLE_POLICIES: tuple[str, ...] = ("osl-oracle", "fs-oracle")
#: Policies with a trained artifact: the candidates for the tables' bold "best" mark.
LEARNED_POLICIES: tuple[str, ...] = ("pcp", "vrp", "tarp", "perp")
#: The residual variants (``perp train-perp --variant``): a correction on the PCP's advice.
VARIANTS: tuple[str, ...] = ("perp", "vrp", "tarp")
RESIDUAL_POLICIES: tuple[str, ...] = ("vrp", "tarp", "perp")
#: How each policy is printed.
DISPLAY_NAMES: dict[str, str] = {
    "human": "No advice",
    "osl": "OSL",
    "fs": "FollowerStopper",
    "pi": "PI-Sat",
    "osl-oracle": "OSL oracle",
    "fs-oracle": "FS oracle",
    "pcp": "PCP",
    "vrp": "V-RP",
    "tarp": "TA-RP",
    "perp": "PeRP",
}
#: ``perp report --format`` choices.
FORMATS: tuple[str, ...] = ("rich", "markdown", "latex", "csv", "json", "html")
#: The PCP's discrete advice: level i advises i · v_max / (PCP_LEVELS − 1) m/s (the paper's 18,
#: ``pcp.levels`` and ``pcp.speed_range`` set others).
PCP_LEVELS = 18
#: Every driver model (``perp_cli.sim.driver.DRIVERS``), by the name the ``driver`` keys take:
#: the paper's ``trait`` and ``perfect``, then the paper's future work (1), drivers as people
#: drive (design §2.2).
DRIVER_MODELS: tuple[str, ...] = (
    "trait", "perfect", "reaction", "correlated", "distracted", "drifting"
)  # fmt: skip


def pcp_speed(
    level: int, v_max: float, levels: int = PCP_LEVELS, low: float = 0.0, high: float | None = None
) -> float:
    """The speed (m/s) the PCP's action ``level`` advises: ``levels`` evenly spaced over
    [low, high] (high None: v_max), the paper's 18 over [0, v_max] by default."""
    high = v_max if high is None else high
    return low + level * (high - low) / (levels - 1)


@dataclass(frozen=True)
class Metric:
    """One per-rollout metric of design §6.2: what it is called and how it is judged and
    printed. The report's summaries, paired differences, bold marks, column heads and number
    formats all read it from ``ROLLOUT_METRICS``; nothing else spells them out."""

    key: str
    """Its key in ``info["metrics"]`` and its column in the eval's rollouts table."""
    label: str
    """What a table calls it, unit included: "avg. speed (m/s)"."""
    unit: str
    """The unit of the value ``rollout_metrics`` returns."""
    higher_is_better: bool
    """Which side of a difference is the better one (a verdict, the bold mark)."""
    decimals: int
    """Decimals a table prints, of the value divided by ``scale``."""
    scale: float = 1.0
    """What a table divides the value by before printing it (the paper's ×10⁸ for CO2)."""


#: The metrics of a rollout that are aggregated over rollouts, in the tables' order
#: (``sim.metrics.rollout_metrics`` computes them, the report prints them).
ROLLOUT_METRICS: dict[str, Metric] = {
    metric.key: metric
    for metric in (
        Metric("avg_speed", "avg. speed (m/s)", "m/s", True, 3),
        Metric("speed_std", "avg. std (m/s)", "m/s", False, 3),
        Metric("fleet_speed_std", "fleet speed std (m/s)", "m/s", False, 3),
        Metric("co2_g", "CO2 (g)", "g", False, 1),
        # mg/s summed over vehicles and steps with no step-length factor: the paper's unit
        Metric("co2_paper", "CO2 (×10⁸)", "mg/s", False, 3, scale=1e8),
        Metric("fuel", "fuel", "g", False, 1),
    )
}
#: A metric only a ring of several lanes has (``scenario.lanes``): every lane change of
#: every vehicle over the rollout, per vehicle-hour. Outside ``ROLLOUT_METRICS``, so that a
#: one-lane eval's tables and bytes are what they were; its own table prints it.
LANE_CHANGES = Metric("lane_changes", "lane changes (/veh·h)", "1/(veh·h)", False, 1)
