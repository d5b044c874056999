"""The claims table: one row per claim of the PeRP paper, one column per ego, a verdict a cell.

A claim is tested with the unit of replication a training run has, the training seed: per
seed, the mean paired difference over the rollouts with the same episode seed where neither
policy collided; then a two-sided Student-t interval over the seeds (``report.seeds``, as
``perp sweep``). A difference claim *holds* when its interval lies on the claimed side of 0,
*fails* when it lies on the other side, and is *not significant* otherwise; a claim that
compares several pairs (every learned policy against OSL) holds only if each does, fails if
any does, and shows its weakest comparison. With fewer than ``MIN_SEEDS`` seeds or
``MIN_PAIRS`` pooled pairs it says *too few* instead of a verdict. Several claims are tested
at once at 95% each; beside each verdict stand the verdict after Holm's correction over the
ego's tested rows, and the probability that a seed of the policy beats a seed of the one it
is compared with (``report.reliability``: how the field now reads a few seeds).

The paper's figure beside each verdict comes from ``report.paper`` (its tables), labelled as
the paper's; nothing here uses it as a result.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from perp_cli.config import TRAITS
from perp_cli.names import LEARNED_POLICIES
from perp_cli.report import paper, reliability
from perp_cli.report.intervals import t_interval
from perp_cli.report.model import Cell, Row, Table
from perp_cli.report.seeds import paired_over_seeds
from perp_cli.report.tables import HIGHER_IS_BETTER, display_name
from perp_cli.report.verdicts import (
    FAILS,
    HOLDS,
    NOT_RUN,
    NOT_SIGNIFICANT,
    TOO_FEW,
    Finding,
    holm_verdicts,
    reading,
)

MIN_SEEDS = 3
MIN_PAIRS = 10
CHANCE = 1.0 / len(TRAITS)


@dataclass(frozen=True)
class Evidence:
    """One ego's data: its rollouts (``training_seed`` column, baselines repeated under
    every seed they pair with), each seed's DTI k-NN accuracy, and, for the hold-length
    claim, per-δ PCP rollouts from a store with every paper δ (or None)."""

    rollouts: pd.DataFrame
    knn_accuracy: dict[int, float]
    hold_lengths: pd.DataFrame | None = None
    hold_lengths_source: str = ""


@dataclass(frozen=True)
class Claim:
    key: str
    statement: str
    quote: str
    paper_figure: str
    test: Callable[[Evidence, Sequence[int]], Finding]


# --------------------------------------------------------------------------- the tests


def _difference(
    ev: Evidence, policy: str, baseline: str, delta: int, metric: str, sign: int
) -> Finding:
    """``sign`` · (policy − baseline) > 0 is the claim; ``sign`` 0 claims "at least equal"."""
    label = f"{display_name(policy)} − {display_name(baseline)}, δ={delta}"
    frame = ev.rollouts
    if frame.empty or not {policy, baseline} <= set(frame.loc[frame.delta == delta, "policy"]):
        return Finding(NOT_RUN, detail=label)
    frame = frame.loc[(frame.delta == delta) & frame.policy.isin([policy, baseline])]
    table = paired_over_seeds(frame, baseline=baseline, metric=metric)
    rows = table.loc[table.policy == policy] if not table.empty else table
    if rows.empty:
        return Finding(TOO_FEW, detail=f"{label}: no pair without a collision")
    r = rows.iloc[0]
    detail = f"{label}, {r.n_seeds} seeds, {r.n_pairs} pairs"
    value, low, high = float(r.mean_diff), float(r.ci_low), float(r.ci_high)
    if r.n_seeds < MIN_SEEDS or r.n_pairs < MIN_PAIRS:
        return Finding(TOO_FEW, value, low, high, detail)
    if sign == 0:  # at least equal: fails only when clearly worse (higher is better)
        verdict = FAILS if high < 0 else HOLDS
    else:
        near, far = sorted((sign * low, sign * high))
        verdict = HOLDS if near > 0 else FAILS if far < 0 else NOT_SIGNIFICANT
    improvement = reliability.Improvement(r.improvement, r.improvement_low, r.improvement_high)
    return Finding(verdict, value, low, high, detail, float(r.p_value), sign, improvement)


def _all_of(findings: list[Finding]) -> Finding:
    """Holds if every comparison holds, fails if any fails; shows the weakest one."""
    run = [f for f in findings if f.verdict != NOT_RUN]
    if not run:
        return Finding(NOT_RUN)
    for verdict in (FAILS, TOO_FEW, NOT_SIGNIFICANT):
        if any(f.verdict == verdict for f in run):
            pick = [f for f in run if f.verdict == verdict]
            break
    else:
        verdict, pick = HOLDS, run
    weakest = min(pick, key=lambda f: f.ci_low if f.ci_low is not None else -math.inf)
    tested = [f.p_value for f in run if f.p_value is not None]
    # "Every one holds" is shown only when each is (an intersection–union test: its p is the
    # largest); "one fails" stands on the failing comparison's own p.
    p = weakest.p_value if verdict == FAILS or not tested else max(tested)
    return replace(weakest, verdict=verdict, p_value=p)


def _beats_osl(ev: Evidence, deltas: Sequence[int]) -> Finding:
    return _all_of(
        [_difference(ev, p, "osl", d, "avg_speed", +1) for p in LEARNED_POLICIES for d in deltas]
    )


def _perp_vs(baseline: str, metric: str, sign: int, delta: int):
    def test(ev: Evidence, deltas: Sequence[int]) -> Finding:
        if delta not in deltas:
            return Finding(NOT_RUN, detail=f"no δ={delta} in this study")
        return _difference(ev, "perp", baseline, delta, metric, sign)

    return test


def _dti_separates(ev: Evidence, deltas: Sequence[int]) -> Finding:
    values = np.array([ev.knn_accuracy[s] for s in sorted(ev.knn_accuracy)], dtype=float)
    if values.size == 0:
        return Finding(NOT_RUN)
    low, high = t_interval(values, 0.95)
    detail = f"k-NN accuracy, {values.size} seeds, chance {CHANCE:.2f}"
    mean = float(values.mean())
    if values.size < MIN_SEEDS:
        return Finding(TOO_FEW, mean, low, high, detail)
    verdict = HOLDS if low > CHANCE else FAILS if high < CHANCE else NOT_SIGNIFICANT
    chance = np.full(values.size, CHANCE)
    improvement = reliability.probability_of_improvement(values, chance, np.random.default_rng(0))
    p = reliability.t_test_p(values, CHANCE)
    return Finding(verdict, mean, low, high, detail, p, improvement=improvement)


def _no_collisions(ev: Evidence, deltas: Sequence[int]) -> Finding:
    frame = ev.rollouts
    wanted = [d for d in (20, 50) if d in deltas]
    if frame.empty or not wanted:
        return Finding(NOT_RUN)
    mine = frame.loc[frame.policy.isin(["pcp", "perp"]) & frame.delta.isin(wanted)]
    if mine.empty:
        return Finding(NOT_RUN)
    seeds = mine.training_seed.nunique()
    per = mine.groupby(["policy", "delta"]).collided.agg(["sum", "size"])
    parts = [f"{display_name(p)} δ={d}: {int(s)}/{n}" for (p, d), (s, n) in per.iterrows()]
    detail = f"{', '.join(parts)}; {seeds} seeds"
    total = int(mine.collided.sum())
    if seeds < MIN_SEEDS or per["size"].min() < MIN_PAIRS:
        return Finding(TOO_FEW, detail=f"{total} collisions: {detail}")
    return Finding(HOLDS if total == 0 else FAILS, detail=f"{total} collisions: {detail}")


def _best_hold_length(ev: Evidence, deltas: Sequence[int]) -> Finding:
    frame = ev.hold_lengths
    if frame is None or frame.empty:
        return Finding(NOT_RUN, detail="no five-δ grid")
    kept = frame.loc[~frame.collided.astype(bool)]
    means = kept.groupby("delta").avg_speed.mean()
    seeds = int(frame.training_seed.nunique())
    best = int(means.idxmax())
    others = means.drop(best)
    margin = float(means[best] - others.max()) if not others.empty else math.nan
    spread = ", ".join(f"δ={d}: {v:.3f}" for d, v in means.items())
    detail = f"best δ={best}, {ev.hold_lengths_source}; {spread}; {seeds} training seed(s)"
    if seeds < MIN_SEEDS:
        return Finding(TOO_FEW, detail=detail)
    if 20 not in means.index:
        return Finding(NOT_RUN, detail=detail)
    return Finding(HOLDS if best == 20 else FAILS, margin if best == 20 else None, detail=detail)


def _beats_no_advice(ev: Evidence, deltas: Sequence[int]) -> Finding:
    pairs = [
        _difference(ev, p, "human", d, "avg_speed", +1) for p in ("pcp", "perp") for d in deltas
    ]
    return _all_of(pairs)


# --------------------------------------------------------------------------- the claims


def _paper_beats_osl() -> str:
    lows = [paper.speed(p, d).avg_speed for p in LEARNED_POLICIES for d in (20, 50)]
    return f"learned {min(lows):.3f}–{max(lows):.3f} vs OSL {paper.OSL_RESULT.avg_speed:.3f}"


def _paper_best_delta() -> str:
    speeds = {d: paper.speed("pcp", d).avg_speed for d in paper.PAPER_DELTAS}
    best = max(speeds, key=speeds.get)
    return f"PCP best at δ={best} ({speeds[best]:.3f})"


def _paper_collisions() -> str:
    parts = [
        f"{display_name(p)} δ={d}: {paper.collisions(p, d)}"
        for p in ("pcp", "perp")
        for d in (20, 50)
    ]
    return "text: 0; appendix table: " + ", ".join(parts) + f" (of {paper.ROLLOUTS})"


def _against_perp(
    key: str,
    statement: str,
    quote: str,
    baseline: str,
    delta: int,
    metric: str = "avg_speed",
    at_least_equal: bool = False,
) -> Claim:
    """A claim that PeRP beats ``baseline`` on ``metric`` at ``delta`` (a lower std beats)."""
    sign = 0 if at_least_equal else (+1 if HIGHER_IS_BETTER[metric] else -1)
    gap = paper.speed_difference("perp", baseline, delta, metric)
    paper_figure = "–" if gap is None else f"{gap:+.3f}"
    return Claim(key, statement, quote, paper_figure, _perp_vs(baseline, metric, sign, delta))


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "1",
        "every learned policy beats OSL on average speed (δ = each of the study's)",
        '"all policies significantly outperform the OSL" (§V-B)',
        _paper_beats_osl(),
        _beats_osl,
    ),
    _against_perp(
        "2a",
        "PeRP beats the PCP on average speed, δ = 20",
        '"PeRP indeed outperforms the baseline models as evidenced by the high '
        'average speeds" (§V-B, Table I)',
        "pcp",
        20,
    ),
    _against_perp(
        "2b",
        "PeRP beats the PCP on average speed, δ = 50",
        'as 2a; "significant differences … for larger hold lengths (δ = 50, 100) '
        'where PeRP outperforms" (appendix, on emissions)',
        "pcp",
        50,
    ),
    _against_perp(
        "2c",
        "PeRP's ego speed std is below the PCP's, δ = 20",
        '"… with low average standard deviations in speed" (§V-B, Table I)',
        "pcp",
        20,
        metric="speed_std",
    ),
    _against_perp(
        "2d",
        "PeRP's ego speed std is below the PCP's, δ = 50",
        "as 2c",
        "pcp",
        50,
        metric="speed_std",
    ),
    _against_perp(
        "3a",
        "PeRP beats V-RP on average speed (the trait helps), δ = 20",
        'V-RP: "a simple residual policy … without any trait knowledge" (§IV-E); '
        'PeRP "outperforms the baseline models" (§V-B)',
        "vrp",
        20,
    ),
    _against_perp("3b", "PeRP beats V-RP on average speed, δ = 50", "as 3a", "vrp", 50),
    _against_perp(
        "3c",
        "PeRP is at least TA-RP's equal on average speed, δ = 20",
        '"TA-RP, do not perform proportionately with PeRP" (§V-B)',
        "tarp",
        20,
        at_least_equal=True,
    ),
    _against_perp(
        "3d",
        "PeRP is at least TA-RP's equal on average speed, δ = 50",
        "as 3c",
        "tarp",
        50,
        at_least_equal=True,
    ),
    Claim(
        "4",
        f"the DTI separates the traits: k-NN accuracy above chance ({CHANCE:.1f})",
        '"The VAE model is successful in clustering the trajectories of the different '
        'driving styles" (§V-A, Fig. 4)',
        "a latent plot, no number",
        _dti_separates,
    ),
    Claim(
        "5",
        "PCP and PeRP have 0 collisions at δ = 20 and 50",
        '"PeRP and PCP were both careful to have 0 collisions in all evaluation iterations '
        'for δ = {20, 50}" (§V-B)',
        _paper_collisions(),
        _no_collisions,
    ),
    Claim(
        "6",
        "δ = 20 is the PCP's best hold length",
        '"such an optimal δ* exists … In our case, δ = 20" (§V-B)',
        _paper_best_delta(),
        _best_hold_length,
    ),
    Claim(
        "7",
        "advice (PCP, PeRP) beats no advice on average speed (δ = each of the study's)",
        "not asked by the paper, which has no no-advice row",
        "–",
        _beats_no_advice,
    ),
)


def claims_table(
    evidence: dict[str, Evidence],
    deltas: Sequence[int],
    banner: str = "",
    footnote: str = "",
    compact: bool = False,
) -> Table:
    """The claims table over the egos of ``evidence`` (in its order). ``compact``: a verdict
    and a mean per cell and no quote column, to fit a terminal (the full table is some 200
    columns wide); the markdown and HTML formats keep the full one."""
    egos = list(evidence)
    found = {ego: [claim.test(evidence[ego], deltas) for claim in CLAIMS] for ego in egos}
    corrected = {ego: holm_verdicts(findings) for ego, findings in found.items()}
    rows = []
    for i, claim in enumerate(CLAIMS):
        cells = [] if compact else [Cell(claim.quote)]
        for ego in egos:
            f = found[ego][i]
            text = (f.short() if compact else f.text()) + reading(f, corrected[ego][i], compact)
            cells.append(Cell(text, value=f.value, ci_low=f.ci_low, ci_high=f.ci_high))
        cells.append(Cell(claim.paper_figure))
        rows.append(Row(f"{claim.key}. {claim.statement}", tuple(cells)))
    if compact:
        note = (
            "Each cell: the verdict and the mean over training seeds of the per-seed mean "
            "paired difference (m/s; for 2c–2d the ego's speed std, lower is the claim; claim "
            "4: the mean k-NN trait accuracy, chance 0.2), the verdict after Holm's "
            "correction over the ego's rows and the probability of improvement over seeds. "
            "The full table, with each 95% t interval over seeds, the pairs and where the "
            "paper says it: --format markdown or html. The paper's column is the paper's own "
            "figure, never ours."
        )
        return Table(
            key="claims",
            title="The paper's claims, tested over training seeds on each ego",
            columns=("Claim", *egos, "The paper's figure"),
            rows=tuple(rows),
            footnote=" ".join(p for p in (note, footnote) if p),
            banner=banner,
        )
    note = (
        "Each cell: the verdict, then the mean over training seeds of the per-seed mean paired "
        "difference (m/s; for 2c–2d the ego's speed std, lower is the claim) with its 95% t "
        f"interval over seeds. Holds / fails: the interval excludes 0 on the claimed / other "
        f"side; too few: under {MIN_SEEDS} seeds or {MIN_PAIRS} pairs. 3c–3d claim "
        "'at least equal', so only a clearly worse PeRP fails. Claim 4: the mean k-NN trait "
        "accuracy of the seeds' DTIs (chance 0.2). Holm: the verdict again after Holm's "
        "step-down correction over the ego's tested rows (claims 5 and 6 are counts, not "
        "tests), so that the chance of any false verdict in the column is 5%. P(improvement): "
        "how likely one seed of the policy beats one seed of the other on their pairs "
        "(rliable's probability of improvement; claim 4: beats chance), with its 95% "
        "bootstrap interval over seeds. The paper's column is the paper's own figure "
        "(its Table I difference of means, one trained policy each), never ours."
    )
    return Table(
        key="claims",
        title="The paper's claims, tested over training seeds on each ego",
        columns=("Claim", "Where the paper says it", *egos, "The paper's figure"),
        rows=tuple(rows),
        footnote=" ".join(p for p in (note, footnote) if p),
        banner=banner,
    )
