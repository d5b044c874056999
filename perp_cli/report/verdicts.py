"""What a claim's test finds, and how a few seeds' verdicts are read (design §6.5).

A ``Finding`` is one cell of the claims table: a verdict, the number and interval behind it,
and the test behind the verdict (its p, the claimed side, the probability of improvement),
so that ``holm_verdicts`` can read one ego's column again after Holm's correction. The
claims and their tests are ``report.claims``; the numbers are ``report.reliability``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from perp_cli.report import reliability

HOLDS, FAILS, NOT_SIGNIFICANT, TOO_FEW, NOT_RUN = (
    "holds",
    "fails",
    "not significant",
    "too few",
    "not run",
)


@dataclass(frozen=True)
class Finding:
    verdict: str
    value: float | None = None
    ci_low: float | None = None
    ci_high: float | None = None
    detail: str = ""
    #: The test behind the verdict (None where it is a count, not a test): its two-sided p,
    #: the claimed side of ``value`` (+1 above 0, −1 below, 0 "at least equal") and P(X > Y).
    p_value: float | None = None
    side: int = 1
    improvement: reliability.Improvement | None = None

    @property
    def tested(self) -> bool:
        """A test with a verdict: what Holm's correction counts."""
        p, too_few = self.p_value, self.verdict in (TOO_FEW, NOT_RUN)
        return p is not None and math.isfinite(p) and not too_few

    def text(self) -> str:
        number = ""
        if self.value is not None and math.isfinite(self.value):
            number = f" {self.value:+.3f}"
            if self.ci_low is not None and math.isfinite(self.ci_low):
                number += f" [{self.ci_low:+.3f}, {self.ci_high:+.3f}]"
        detail = f" ({self.detail})" if self.detail else ""
        return f"{self.verdict}:{number}{detail}" if number or detail else self.verdict

    def short(self) -> str:
        """The verdict and the mean alone (the compact table of a terminal); where there is
        no mean, the detail's first clause ("5 collisions", "best δ=20")."""
        if self.value is not None and math.isfinite(self.value):
            return f"{self.verdict} {self.value:+.3f}"
        if self.detail:
            headline = self.detail.split(":")[0].split(";")[0].split(",")[0]
            return f"{self.verdict} ({headline})"
        return self.verdict


def holm_verdicts(
    findings: Sequence[Finding], alpha: float = 0.05
) -> list[tuple[str, float] | None]:
    """Each finding's verdict and adjusted p after Holm's correction over those of
    ``findings`` that are a test with a verdict (None for the rest: a count, too few or not
    run). Holm only raises a p, so a verdict can only weaken: a holds or fails whose
    adjusted p reaches α becomes not significant ("at least equal": holds, since only a
    clearly worse PeRP fails)."""
    tested = [i for i, f in enumerate(findings) if f.tested]
    adjusted = reliability.holm([findings[i].p_value for i in tested], alpha)
    verdicts: list[tuple[str, float] | None] = [None] * len(findings)
    for i, p in zip(tested, adjusted, strict=True):
        weakened = HOLDS if findings[i].side == 0 else NOT_SIGNIFICANT
        verdicts[i] = (findings[i].verdict if p < alpha else weakened, p)
    return verdicts


def reading(found: Finding, corrected: tuple[str, float] | None, compact: bool) -> str:
    """What a cell adds after the verdict: Holm's verdict (and, whole, its adjusted p) and
    the probability of improvement."""
    if corrected is None:
        return ""
    verdict, p = corrected
    odds, improvement = "", found.improvement
    if improvement is not None and math.isfinite(improvement.value):
        odds = f"{improvement.value:.2f}" if compact else improvement.text()
    holm = f"Holm: {verdict}" if compact else f"Holm: {verdict} (p {p:.3f})"
    return f"; {holm}" + (f"; P(improvement) {odds}" if odds else "")
