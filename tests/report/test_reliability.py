"""The claims table's reading of a few seeds: Holm's correction over an ego's rows and
rliable's probability of improvement. Pure logic on stand-in numbers (named as such): what
is tested is the rule, not a simulation; the shipped claims table is checked against the
README elsewhere (tests/report/test_claims_store.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rliable import metrics

from perp_cli.report import reliability
from perp_cli.report.verdicts import (
    FAILS,
    HOLDS,
    NOT_SIGNIFICANT,
    TOO_FEW,
    Finding,
    holm_verdicts,
    reading,
)


@pytest.mark.parametrize("seed", range(5))
def test_the_batched_statistic_is_rliables_probability_of_improvement(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(7, 5)).round(1)  # rounded: ties happen, and count a half
    y = rng.normal(0.3, size=(7, 4)).round(1)
    batched = reliability._pairwise_wins(x, y)
    for row in range(7):
        expected = metrics.probability_of_improvement(x[row][:, None], y[row][:, None])
        assert batched[row] == pytest.approx(expected)


def test_the_probability_of_improvement_and_its_interval():
    rng = np.random.default_rng(0)
    better, worse = 1.0 + rng.normal(0, 0.1, 5), rng.normal(0, 0.1, 5)
    found = reliability.probability_of_improvement(better, worse, np.random.default_rng(1))
    assert found.value == 1.0 and found.low == 1.0
    mixed = reliability.probability_of_improvement(
        rng.normal(0, 1, 5), rng.normal(0, 1, 5), np.random.default_rng(1)
    )
    assert 0.0 <= mixed.low <= mixed.value <= mixed.high <= 1.0
    assert mixed.high - mixed.low > 0.2  # five seeds a side: a wide interval
    again = reliability.probability_of_improvement(
        better, worse, np.random.default_rng(1)
    )  # the same generator state, the same interval
    assert again == found
    one = reliability.probability_of_improvement(np.array([1.0]), worse, np.random.default_rng(1))
    assert one.value == 1.0 and math.isnan(one.low)


def test_the_t_tests_p_matches_the_interval_it_stands_behind():
    values = np.array([0.10, 0.12, 0.08, 0.11, 0.09])
    assert reliability.t_test_p(values) < 0.05
    assert reliability.t_test_p(values - values.mean()) == pytest.approx(1.0)
    assert reliability.t_test_p(np.zeros(5)) == 1.0  # constant, at the null
    assert reliability.t_test_p(np.full(5, 0.3)) == 0.0  # constant, away from it
    assert math.isnan(reliability.t_test_p(np.array([0.1])))


def _finding(verdict, p, side=1):
    return Finding(verdict, value=0.1 if verdict != FAILS else -0.1, p_value=p, side=side)


def test_holm_weakens_a_lone_verdict_and_leaves_counts_and_too_few_alone():
    findings = [
        _finding(HOLDS, 0.001),  # survives: 0.001 × 4 < 0.05
        _finding(HOLDS, 0.04),  # alone significant, not once adjusted
        _finding(FAILS, 0.03, side=0),  # "at least equal" clearly worse: back to holds
        _finding(NOT_SIGNIFICANT, 0.5),
        Finding(FAILS, detail="2 collisions"),  # a count: no p, not in the family
        Finding(TOO_FEW, 0.1, p_value=0.001),  # too few seeds: no verdict to correct
    ]
    verdicts = holm_verdicts(findings)
    assert [v and v[0] for v in verdicts] == [
        HOLDS, NOT_SIGNIFICANT, HOLDS, NOT_SIGNIFICANT, None, None,
    ]  # fmt: skip
    # Holm over the four tests: the smallest p times 4, the next times 3 (monotone)
    assert verdicts[0][1] == pytest.approx(0.004)
    assert verdicts[2][1] == pytest.approx(0.09)
    assert reading(findings[4], verdicts[4], compact=False) == ""
    full = reading(findings[1], verdicts[1], compact=False)
    assert full == "; Holm: not significant (p 0.090)"


def test_a_cell_shows_the_probability_of_improvement_after_holm():
    found = Finding(
        HOLDS, 0.2, 0.1, 0.3, p_value=0.01,
        improvement=reliability.Improvement(0.92, 0.68, 1.0),
    )  # fmt: skip
    verdict = holm_verdicts([found])[0]
    assert reading(found, verdict, compact=True) == "; Holm: holds; P(improvement) 0.92"
    assert reading(found, verdict, compact=False).endswith("P(improvement) 0.92 [0.68, 1.00]")
