"""Reading a few training seeds the way the field now reads few-seed RL results.

Five seeds give wide intervals, and a table of thirteen claims per ego tested at 95% each
finds one "holds" by chance in about half of its columns. Two readings beside the verdicts
(design §6.5):

- ``holm``: Holm's step-down correction over one ego's rows (statsmodels), so that the
  chance of any false "holds" or "fails" in that column stays at α;
- ``probability_of_improvement``: the chance that a run of one policy beats a run of the
  other, P(X > Y) + ½ P(X = Y) over every pair of seeds (rliable's ``metrics`` — Agarwal et
  al., 2021, "Deep RL at the edge of the statistical precipice"), with the percentile
  interval of the bootstrap that resamples each policy's seeds on its own, as rliable's
  ``get_interval_estimates`` reports it (its bootstrap module needs ``arch`` < 8, which does
  not import under pandas 3, so scipy's bootstrap draws the same resamples here).

Pure numbers: nothing here reads a table's columns or formats text.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rliable import metrics
from scipy import stats
from statsmodels.stats.multitest import multipletests

#: The resamples of a probability of improvement's interval (rliable's default is 50,000;
#: the claims table draws about 80 intervals, and 2,000 moves a bound by under 0.01).
RESAMPLES = 2000


@dataclass(frozen=True)
class Improvement:
    """P(X > Y) over pairs of seeds, with its 95% bootstrap interval (nan without one)."""

    value: float
    low: float
    high: float

    def text(self) -> str:
        interval = f" [{self.low:.2f}, {self.high:.2f}]" if math.isfinite(self.low) else ""
        return f"{self.value:.2f}{interval}"


def t_test_p(values: np.ndarray, against: float = 0.0) -> float:
    """The two-sided one-sample t test's p of ``mean(values) = against`` (n − 1 degrees of
    freedom, the test behind ``intervals.t_interval``); nan with fewer than two values. All
    values equal: 1 if they equal ``against``, else 0 (the interval is the point itself)."""
    values = np.asarray(values, dtype=float)
    if values.size < 2:
        return math.nan
    if np.ptp(values) == 0:
        return 1.0 if values[0] == against else 0.0
    return float(stats.ttest_1samp(values, against).pvalue)


def holm(p_values: list[float], alpha: float = 0.05) -> list[float]:
    """Holm-adjusted p values of one family (a value ≥ its raw p; reject where < α)."""
    if not p_values:
        return []
    return [float(p) for p in multipletests(p_values, alpha=alpha, method="holm")[1]]


def _pairwise_wins(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """P(X > Y) + ½ P(X = Y) over every pair, batched over the bootstrap's leading axes:
    the Mann–Whitney U / (n·m) that rliable's ``probability_of_improvement`` computes, for a
    whole batch of resamples at once (rliable's takes one, and 2,000 calls of it cost
    seconds per cell)."""
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)[..., :, None]
    y = np.moveaxis(np.asarray(y, dtype=float), axis, -1)[..., None, :]
    return ((x > y) + 0.5 * (x == y)).mean(axis=(-2, -1))


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, rng: np.random.Generator, confidence: float = 0.95
) -> Improvement:
    """How likely a run of X beats a run of Y (higher is better: negate a lower-is-better
    metric first), from one value per seed of each."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size == 0 or y.size == 0:
        return Improvement(math.nan, math.nan, math.nan)
    value = float(metrics.probability_of_improvement(x[:, None], y[:, None]))
    if x.size < 2 or y.size < 2:
        return Improvement(value, math.nan, math.nan)
    if np.ptp(np.concatenate([x, y])) == 0:
        return Improvement(value, value, value)
    result = stats.bootstrap(
        (x, y),
        _pairwise_wins,
        n_resamples=RESAMPLES,
        confidence_level=confidence,
        method="percentile",
        vectorized=True,
        rng=rng,
    )
    low, high = result.confidence_interval
    return Improvement(value, float(low), float(high))
