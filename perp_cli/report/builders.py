"""The report's tables in order, from our aggregates; and whether the evals are a smoke test.

``build_tables`` turns the output of ``tables.summarize`` and ``tables.paired_comparisons``
into the table model of ``model``: Table I (and the δ = 1 table), emissions, collisions, the
per-trait view, kept rollouts and seeds (``delta_tables``), then the paired differences
(``paired_tables``), each footnote naming the evals and each table opening with the
quick-scale banner where ``quick_scale`` finds one. ``formats`` only writes them out.

Nothing here renders, simulates or reads the artifact store.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import pandas as pd

from perp_cli.report import delta_tables
from perp_cli.report.common import Grid
from perp_cli.report.model import Table
from perp_cli.report.paired_tables import paired_table
from perp_cli.report.tables import COMPARISONS, Comparison

QUICK_SCALE_BANNER = "QUICK SCALE — a smoke test of the pipeline, not results"
"""What every format of a report made from quick-scale evals starts with (``quick_scale``)."""

# The quick preset evaluates 5 rollouts of 600 steps (experiments/quick.toml); the paper 100 of
# 4000. Below these an eval is a smoke test whatever else its config says.
QUICK_MAX_ROLLOUTS = 19
"""Fewer than 20 rollouts per policy (4 per driver trait) is a smoke test: the by-trait cells
rest on one or two drivers, and a CI over so few is wider than the gaps the paper reports."""
QUICK_MAX_HORIZON = 999
"""Under 1000 steps (100 s, a quarter of the paper's 400 s) the ego meets only a few
stop-and-go waves: its speed std and the emissions are too short a sample."""


def quick_scale(eval_configs: Iterable[Mapping[str, Any]]) -> str | None:
    """Why evals with these configs are a smoke test rather than results, or None.

    Read from each eval's own ``eval`` section (what its rollouts were run with), not from the
    config the report runs under: one quick eval among paper-scale ones is enough. Thresholds
    rather than "differs from the paper": the variants (another seed, safety mode, reward)
    differ from the paper on purpose and are results; what makes a smoke test is too few
    rollouts or too short a horizon. A config without those keys (an older eval) is not
    judged quick.
    """
    for config in eval_configs:
        section = config.get("eval") or {}
        rollouts, horizon = section.get("rollouts"), section.get("horizon")
        if isinstance(rollouts, int) and rollouts <= QUICK_MAX_ROLLOUTS:
            return f"{rollouts} rollouts per policy at δ = {config.get('delta')}"
        if isinstance(horizon, int) and horizon <= QUICK_MAX_HORIZON:
            return f"a horizon of {horizon} steps at δ = {config.get('delta')}"
    return None


DEFAULT_RESAMPLES = 2000
"""Bootstrap resamples of a report's intervals where ``eval.bootstrap_resamples`` is unset."""
QUICK_RESAMPLES = 200
"""... and where the evals are at a quick scale: a smoke test's intervals need no precision,
and its tables print in a fraction of the time."""


def bootstrap_resamples(configured: int | None, eval_configs: Iterable[Mapping[str, Any]]) -> int:
    """The resamples of the intervals over evals with these configs: ``configured``
    (``eval.bootstrap_resamples``) where set, else by the evals' own scale. Read from the
    evals, not from the config a command runs under, so that ``perp eval`` and ``perp report``
    of one eval print one set of numbers."""
    if configured is not None:
        return configured
    return QUICK_RESAMPLES if quick_scale(eval_configs) is not None else DEFAULT_RESAMPLES


def off_the_papers_ring(eval_configs: Iterable[Mapping[str, Any]]) -> str | None:
    """Where the evals' scenario or driver is not the paper's (its 40-car ring, the
    scenario's defaults; its driver, ``trait`` at offset std 1): "scenario.num_vehicles =
    50", "eval.driver = 'perfect'", or None where every eval ran the paper's. The
    paper's numbers beside another ring would read as a comparison that is not one."""
    from perp_cli.config import ScenarioConfig, judged_scenario

    papers = ScenarioConfig().model_dump()
    for config in eval_configs:
        # The ring the rollouts ran on: eval.scenario's keys over the training one's.
        trained_on = ScenarioConfig.model_validate(config.get("scenario") or {})
        judged = judged_scenario(trained_on, (config.get("eval") or {}).get("scenario") or {})
        ours = judged.model_dump()
        changed = [f"scenario.{key} = {ours[key]!r}" for key in papers if ours[key] != papers[key]]
        # The paper's numbers are of its driver too: a driver model or parameter away from
        # the paper's (in an eval's config only then, design §2.1) is another experiment.
        driver = (config.get("eval") or {}).get("driver", "trait")
        changed += [f"eval.driver = {driver!r}"] if driver != "trait" else []
        changed += [f"driver.{key} = {v!r}" for key, v in (config.get("driver") or {}).items()]
        if changed:
            return ", ".join(changed[:3]) + (", …" if len(changed) > 3 else "")
    return None


def build_tables(
    summary: pd.DataFrame,
    diffs: pd.DataFrame | None,
    optimal_speed: float | None,
    compare_paper: bool = False,
    *,
    step_length: float = 0.1,
    traits: pd.DataFrame | None = None,
    sources: Sequence[str] = (),
    banner: str | None = None,
    comparisons: Sequence[Comparison] = COMPARISONS,
) -> list[Table]:
    """The report's tables for the policies and δs present in ``summary``.

    Table I (every δ except 1: the paper's 10, 20, 50, 100 and any other evaluated), the δ = 1
    table (when δ = 1 was evaluated), emissions, collisions, kept rollouts and seeds, then one
    paired-difference table per entry of ``comparisons`` that ``diffs`` (the output of
    ``tables.paired_comparisons`` or of several ``paired_differences``) has rows for: the
    residuals − PCP (speed and std), the learned policies − OSL and − no advice, PeRP − V-RP
    and − TA-RP. Every policy evaluated gets a row in the first tables, the baselines (no
    advice, OSL, FollowerStopper, PI-Sat) included; only learned policies are bold. With
    ``compare_paper`` each of our rows is followed by the paper's, labelled "(paper)".
    ``optimal_speed`` is our equilibrium speed v_eq (the Optimal row; None leaves it out).
    ``traits`` (the output of ``tables.by_trait``) adds the per-trait table after collisions.
    ``sources`` (the eval ids) are named in every table's footnote, so a table copied out of
    the report still says where its numbers come from; ``banner`` (``QUICK_SCALE_BANNER``)
    is what every rendering starts with.
    """
    grid = Grid.of(summary, compare_paper, step_length)
    tables: list[Table] = []
    speed_deltas = [delta for delta in grid.deltas if delta != 1]
    if speed_deltas:
        title = "Table I: average speed and average std"
        tables.append(delta_tables.speed_table(grid, "table_i", title, speed_deltas, optimal_speed))
    if 1 in grid.deltas:
        title = "Average speed and average std at δ=1"
        tables.append(delta_tables.speed_table(grid, "table_delta1", title, [1], optimal_speed))
    if grid.deltas:
        tables += [delta_tables.emissions_table(grid), delta_tables.collisions_table(grid)]
        if traits is not None and not traits.empty:
            tables.append(delta_tables.trait_table(traits, step_length))
        tables.append(delta_tables.kept_table(grid))
    if diffs is not None and not diffs.empty:
        paired = (paired_table(c, diffs, compare_paper, step_length) for c in comparisons)
        tables += [table for table in paired if table is not None]
    if sources:
        named = f"From {', '.join(sources)}."
        tables = [
            dataclasses.replace(t, footnote=f"{t.footnote} {named}" if t.footnote else named)
            for t in tables
        ]
    if banner:
        tables = [dataclasses.replace(t, banner=banner) for t in tables]
    return tables
