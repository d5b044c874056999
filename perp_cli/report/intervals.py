"""Confidence intervals of a mean: the bootstrap over rollouts and Student's t over seeds.

The report's summaries and paired differences (``tables``) take a bootstrap interval over the
rollouts of one cell, seeded per cell (``cell_rng``) so that a cell's interval does not depend
on which other cells are in the table; the claims and the sweep report (``seeds``,
``claims``) take a t interval over training seeds, the unit of replication of a training run.

Pure numbers: nothing here reads a table's columns, formats text or simulates.
"""

from __future__ import annotations

import math
import zlib
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy import stats

if TYPE_CHECKING:
    import pandas as pd

CIMethod = Literal["BCa", "percentile", "basic"]


def cell_rng(seed: int, *key: object) -> np.random.Generator:
    """The generator of one table cell's bootstrap, from the root ``seed`` and the cell's key."""
    # crc32 of the cell's key rather than a running generator: the interval of one cell must
    # not change when another policy or δ is added to the table.
    digest = zlib.crc32("/".join(str(part) for part in key).encode())
    return np.random.default_rng([seed, digest])


def bootstrap_mean_ci(
    values: np.ndarray | pd.Series,
    confidence: float = 0.95,
    resamples: int = 2000,
    rng: np.random.Generator | None = None,
    method: CIMethod = "BCa",
) -> tuple[float, float]:
    """Bootstrap confidence interval of the mean; (nan, nan) with fewer than two values.

    Constant values give the degenerate interval (v, v) rather than scipy's NaN and warning.
    Should BCa fail (it needs a non-constant jackknife), the percentile interval is used.
    """
    data = np.asarray(values, dtype=float)
    if data.size < 2 or not np.all(np.isfinite(data)):
        return (float("nan"), float("nan"))
    if np.ptp(data) == 0.0:
        return (float(data[0]), float(data[0]))
    rng = rng if rng is not None else np.random.default_rng(0)
    result = stats.bootstrap(
        (data,),
        np.mean,
        n_resamples=resamples,
        confidence_level=confidence,
        method=method,
        vectorized=True,
        rng=rng,
    )
    low, high = result.confidence_interval
    if not (np.isfinite(low) and np.isfinite(high)) and method != "percentile":
        return bootstrap_mean_ci(data, confidence, resamples, rng, method="percentile")
    return (float(low), float(high))


def t_interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    """Two-sided Student-t interval of the mean (n − 1 degrees of freedom); (nan, nan) with
    fewer than two values, (v, v) when they are all equal."""
    if values.size < 2:
        return math.nan, math.nan
    sem = stats.sem(values)
    if sem == 0:
        return float(values.mean()), float(values.mean())
    low, high = stats.t.interval(confidence, values.size - 1, loc=values.mean(), scale=sem)
    return float(low), float(high)
