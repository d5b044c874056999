"""The names and domain constants every layer shares, defined once (the CLI's choices too).

Pure Python with no imports, so that the CLI can offer these as choices without loading
anything heavy.
"""

from __future__ import annotations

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
