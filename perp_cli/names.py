"""The names and domain constants every layer shares, defined once (the CLI's choices too).

Pure Python with no imports, so that the CLI can offer these as choices without loading
anything heavy.
"""

from __future__ import annotations

#: Every policy perp evaluates, in the row order of every table: the baselines that learn
#: nothing first (no advice, the constant OSL, the two wave dampers), then the paper's.
POLICIES: tuple[str, ...] = ("human", "osl", "fs", "pi", "pcp", "vrp", "tarp", "perp")
#: Baselines with no trained artifact: ``human`` (no advice: the ego drives IDM like the
#: other 39), ``osl`` (the equilibrium speed), ``fs`` (FollowerStopper), ``pi`` (PI with
#: saturation).
UNLEARNED_POLICIES: tuple[str, ...] = ("human", "osl", "fs", "pi")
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
    "pcp": "PCP",
    "vrp": "V-RP",
    "tarp": "TA-RP",
    "perp": "PeRP",
}
#: ``perp report --format`` choices.
FORMATS: tuple[str, ...] = ("rich", "markdown", "latex", "csv", "json", "html")
#: The PCP's discrete advice: level i advises i · v_max / (PCP_LEVELS − 1) m/s (the paper's 18).
PCP_LEVELS = 18


def pcp_speed(level: int, v_max: float) -> float:
    """The speed (m/s) the PCP's action ``level`` advises."""
    return level * v_max / (PCP_LEVELS - 1)
