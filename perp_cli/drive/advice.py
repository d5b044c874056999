"""The advice a person gets while driving (``perp drive``, design §12): one of the policies
``perp eval`` judges, run on the person's own car.

``DriveAdvisor.advise`` is called before every sim step with the state at it and, for PeRP,
the window of the last T sim-step states; it decides every δ steps, exactly where a
``RingEnv`` of hold length δ decides, and holds its advice in between:

- ``none``: no advice (the page says so);
- ``osl``: the constant equilibrium speed v_eq (design §4.4), whatever δ;
- ``pcp``: the frozen PCP's level for the state at the decision;
- ``perp``: that PCP's advice plus the PeRP residual, whose DTI reads the person's last T
  states: the latent z it infers is the person's style so far (``latent``).

The same advisor drives the simulated driver of the drive's counterpart episode
(``recording``), so the two differ only in who turns advice into a command. Nothing here
touches SUMO, the store or the page.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from perp_cli.config import ScenarioConfig
    from perp_cli.store import Artifact

#: ``perp drive --policy`` choices, in the order the help lists them.
DRIVE_POLICIES: tuple[str, ...] = ("pcp", "perp", "osl", "none")
#: The policies whose advice comes from trained artifacts, with the kinds a drive records.
TRAINED: dict[str, tuple[str, ...]] = {"pcp": ("pcp",), "perp": ("pcp", "dti", "residual")}


@dataclass
class DriveAdvisor:
    """See the module docstring. ``base`` is the PCP (``pcp`` and ``perp``), ``residual``
    and ``encoder`` PeRP's; ``constant`` OSL's v_eq."""

    policy: str
    hold: int
    v_max: float
    constant: float | None = None
    base: Any = None
    residual: Any = None
    encoder: Any = None
    #: The advice now (None before the first decision, and always for ``none``).
    advice: float | None = None
    #: PeRP's latent z at its last decision: the person's style as the DTI reads it.
    latent: np.ndarray | None = None
    #: The sim step of the last decision (asked twice for one step, it decides once).
    decided: int | None = None

    @property
    def window_length(self) -> int | None:
        """The states the advice reads per decision (PeRP's DTI window), else None."""
        return None if self.encoder is None else int(self.encoder.window)

    def advise(self, step: int, state: np.ndarray, window: np.ndarray | None = None):
        """The advice (m/s, or None) for sim step ``step`` after warm-up (0 first), given the
        normalised state ``s`` now and, for PeRP, the normalised (T, 3) window."""
        if self.policy == "none" or step % self.hold or step == self.decided:
            return self.advice
        self.decided = step
        if self.policy == "osl":
            self.advice = self.constant
            return self.advice
        s = np.asarray(state, dtype=np.float32).reshape(3)
        base = min(max(float(self.base(s)), 0.0), self.v_max)
        if self.policy == "pcp":
            self.advice = base
            return base
        self.latent = np.asarray(self.encoder(window), dtype=np.float32).reshape(-1)
        obs = np.concatenate([s, np.array([base / self.v_max], np.float32), self.latent])
        self.advice = float(np.clip(base + self.residual.residual(obs), 0.0, self.v_max))
        return self.advice

    def reset(self) -> None:
        """Forget the last advice, for a new episode (the counterpart's)."""
        self.advice, self.latent, self.decided = None, None, None
        if hasattr(self.base, "reseed"):
            self.base.reseed(0)


def make_advisor(
    policy: str, delta: int, scenario: ScenarioConfig, inputs: dict[str, Artifact]
) -> DriveAdvisor:
    """The advisor of ``policy`` at hold length ``delta`` on ``scenario``'s ring, from its
    artifacts by kind (``TRAINED``; none for ``none`` and ``osl``). The PCP gives its argmax,
    as in an eval; an authors' PCP samples, as they ran it."""
    from perp_cli.policies.osl import equilibrium_speed

    v_max = float(scenario.max_speed)
    if policy in ("none", "osl"):
        constant = equilibrium_speed(scenario) if policy == "osl" else None
        return DriveAdvisor(policy, 1, v_max, constant=constant)
    from perp_cli.policies import pcp as pcp_policy

    base = pcp_policy.load(inputs["pcp"], scenario=scenario, seed=0)
    if policy == "pcp":
        return DriveAdvisor(policy, delta, v_max, base=base)
    from perp_cli.dti import load as load_dti
    from perp_cli.policies import residual as residual_policy

    encoder = load_dti(inputs["dti"])
    residual = residual_policy.load(inputs["residual"], latent_dim=encoder.latent_dim)
    return DriveAdvisor(policy, delta, v_max, base=base, residual=residual, encoder=encoder)
