"""The report's tables in every format, the paper's numbers beside ours, and the PNG figures.

Inputs are synthetic stand-ins for the eval stage's rollouts and trajectories tables (same
columns, made-up numbers): pure logic and drawing, no simulator involved.
"""

from __future__ import annotations

import io
import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest
from matplotlib import image as mpimg
from pyarrow import csv as pa_csv
from rich.console import Console

from perp_cli.config import resolve_config
from perp_cli.errors import UserError
from perp_cli.names import DISPLAY_NAMES, ORACLE_POLICIES, POLICIES
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run
from perp_cli.report import figures
from perp_cli.report.render import (
    CSV_COLUMNS,
    FORMATS,
    QUICK_SCALE_BANNER,
    Table,
    build_tables,
    quick_scale,
    render,
    render_rich,
)
from perp_cli.report.tables import (
    MIN_PAIRS_FOR_VERDICT,
    by_trait,
    paired_comparisons,
    summarize,
)
from perp_cli.stages import evaluate, train_pcp, train_perp
from perp_cli.store import ArtifactStore

RESAMPLES = 300
OPTIMAL = 8.64
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# The policies of the paper's tables (the stand-in evals run no oracle).
ROW_NAMES = tuple(DISPLAY_NAMES[p] for p in POLICIES if p not in ORACLE_POLICIES)
BASELINE_NAMES = ("No advice", "OSL", "FollowerStopper", "PI-Sat")
LEARNED_NAMES = ("PCP", "V-RP", "TA-RP", "PeRP")


SHIFTS = {
    "human": -1.3,
    "osl": -1.0,
    "fs": -0.6,
    "pi": -0.5,
    "pcp": 0.0,
    "vrp": 0.04,
    "tarp": 0.08,
    "perp": 0.3,
}


def stand_in_rollouts(
    deltas: tuple[int, ...], rollouts: int = 12, shifts: dict[str, float] | None = None
) -> pd.DataFrame:
    """A stand-in for the eval stage's rollouts table. Speeds sit near 7 m/s, far from every
    number the paper prints, so a paper value found in the output can only come from the paper.
    """
    shifts = SHIFTS if shifts is None else shifts
    rng = np.random.default_rng(5)
    rows = []
    for delta in deltas:
        episode_speed = rng.normal(7.0, 0.1, rollouts)
        for policy, shift in shifts.items():
            for rollout in range(rollouts):
                collided = policy == "pcp" and rollout == 0
                rows.append(
                    {
                        "policy": policy,
                        "delta": delta,
                        "rollout": rollout,
                        "seed": 500 + rollout,
                        "trait_mu": (-5.0, 0.0, 5.0)[rollout % 3],
                        "avg_speed": episode_speed[rollout] + shift + rng.normal(0, 0.01),
                        "speed_std": 1.2 + rng.normal(0, 0.05),
                        "fleet_speed_std": 2.0 + rng.normal(0, 0.1),
                        "co2_g": 20_000 + rng.normal(0, 200),
                        "co2_paper": 2.0e8 + rng.normal(0, 2e6),
                        "fuel": 9_000 + rng.normal(0, 90),
                        "collided": collided,
                        "collision_step": 40 if collided else -1,
                    }
                )
    return pd.DataFrame(rows)


def make_tables(
    deltas: tuple[int, ...],
    compare_paper: bool = False,
    rollouts: pd.DataFrame | None = None,
    banner: str | None = None,
) -> list[Table]:
    rollouts = stand_in_rollouts(deltas) if rollouts is None else rollouts
    summary = summarize(rollouts, resamples=RESAMPLES)
    return build_tables(
        summary,
        paired_comparisons(rollouts, resamples=RESAMPLES),
        OPTIMAL,
        compare_paper,
        traits=by_trait(rollouts),
        banner=banner,
    )


@pytest.fixture(scope="module")
def full_tables() -> list[Table]:
    return make_tables((1, 10, 20, 50, 100))


@pytest.fixture(scope="module")
def paper_tables() -> list[Table]:
    return make_tables((20,), compare_paper=True)


def test_the_report_has_every_table_for_every_delta(full_tables):
    keys = [table.key for table in full_tables]
    assert keys == [
        "table_i",
        "table_delta1",
        "emissions",
        "collisions",
        "by_trait",
        "rollouts",
        "paired_avg_speed",
        "paired_speed_std",
        "paired_osl_avg_speed",
        "paired_human_avg_speed",
        "paired_perp_avg_speed",
    ]
    table_i = full_tables[0]
    assert len(table_i.columns) == 1 + 2 * 4  # δ = 10, 20, 50, 100, speed and std each
    assert [row.label for row in table_i.rows] == ["Optimal", *ROW_NAMES]
    for table in full_tables:
        for row in table.rows:
            assert len(row.cells) == len(table.columns) - 1, (table.key, row.label)


def test_only_the_deltas_present_appear():
    tables = make_tables((20,))
    keys = [table.key for table in tables]
    assert "table_delta1" not in keys
    table_i = tables[0]
    assert table_i.key == "table_i" and len(table_i.columns) == 3
    assert all("δ=20" in column for column in table_i.columns[1:])
    text = render(tables, "markdown")
    assert "δ=10" not in text and "δ=50" not in text


def test_cells_show_the_mean_with_its_ci_and_the_best_in_bold(full_tables):
    table_i = full_tables[0]
    perp = next(row for row in table_i.rows if row.label == "PeRP")
    speed = perp.cells[0]
    assert re.fullmatch(r"\d\.\d{3} \[\d\.\d{3}, \d\.\d{3}\]", speed.text)
    assert speed.ci_low <= speed.value <= speed.ci_high
    assert speed.bold  # PeRP is 0.3 m/s ahead of every learned policy
    osl = next(row for row in table_i.rows if row.label == "OSL")
    assert not any(cell.bold for cell in osl.cells)
    optimal = table_i.rows[0]
    assert optimal.cells[0].text == "8.640" and optimal.cells[1].text == "–"


def test_collisions_and_kept_rollouts_are_reported(full_tables):
    by_key = {table.key: table for table in full_tables}
    pcp_collisions = next(r for r in by_key["collisions"].rows if r.label == "PCP")
    assert [cell.text for cell in pcp_collisions.cells] == ["1"] * 5
    pcp_kept = next(r for r in by_key["rollouts"].rows if r.label == "PCP")
    assert pcp_kept.cells[0].text == "11/12"
    assert pcp_kept.cells[1].text == "500–511"


def test_a_mean_over_few_kept_rollouts_is_marked_and_never_bold():
    rollouts = stand_in_rollouts((20,))
    # TA-RP crashes all but 2 of its 12 drivers, and the 2 left are the fastest of all
    crashed = (rollouts.policy == "tarp") & (rollouts.rollout >= 2)
    rollouts.loc[crashed, "collided"] = True
    rollouts.loc[(rollouts.policy == "tarp") & ~crashed, "avg_speed"] = 20.0
    summary = summarize(rollouts, resamples=RESAMPLES)
    table = build_tables(summary, None, OPTIMAL)[0]
    tarp = next(row for row in table.rows if row.label == "TA-RP")
    assert tarp.cells[0].text.endswith("(n=2)") and not tarp.cells[0].bold
    perp = next(row for row in table.rows if row.label == "PeRP")
    assert perp.cells[0].bold and "(n=" not in perp.cells[0].text
    assert "(n=k)" in table.footnote


def test_the_trait_table_splits_speed_and_collisions_by_driver(full_tables):
    table = next(t for t in full_tables if t.key == "by_trait")
    assert table.columns[2:] == ("trait -5.0", "trait +0.0", "trait +5.0")
    pcp_20 = next(r for r in table.rows if r.label == "PCP" and r.cells[0].value == 20)
    # PCP's one collision is rollout 0, a trait −5 driver: 1 of its 4 rollouts at δ = 20
    assert pcp_20.cells[1].text.endswith("(1/4)") and pcp_20.cells[2].text.endswith("(0/4)")
    assert [r.cells[0].value for r in table.rows] == sorted(r.cells[0].value for r in table.rows)


def test_every_learned_policy_is_compared_to_osl(paper_tables):
    table = next(t for t in paper_tables if t.key == "paired_osl_avg_speed")
    assert [row.label for row in table.rows] == [f"{n} − OSL" for n in LEARNED_NAMES]
    # the stand-in puts PCP 1 m/s above OSL; PCP's one colliding rollout drops a pair
    pcp = table.rows[0]
    assert pcp.cells[1].text == "11" and 0.9 < pcp.cells[2].value < 1.1
    assert pcp.cells[3].text == "better"
    assert pcp.cells[4].value == pytest.approx(8.206 - 6.764)  # the paper's PCP − OSL at δ=20


def test_emissions_are_in_grams_and_in_the_papers_unit(full_tables):
    emissions = next(table for table in full_tables if table.key == "emissions")
    osl = next(row for row in emissions.rows if row.label == "OSL")
    grams, paper_unit = osl.cells[0], osl.cells[1]
    assert re.fullmatch(r"\d+\.\d ± \d+\.\d", grams.text)
    assert re.fullmatch(r"[12]\.\d{3} ± 0\.\d{3}", paper_unit.text)
    assert paper_unit.value == pytest.approx(2.0, abs=0.01)


def test_paired_table_compares_each_residual_to_pcp(full_tables):
    paired = next(table for table in full_tables if table.key == "paired_avg_speed")
    labels = {row.label for row in paired.rows}
    assert labels == {"V-RP − PCP", "TA-RP − PCP", "PeRP − PCP"}
    assert len(paired.rows) == 3 * 5
    perp_rows = [row for row in paired.rows if row.label == "PeRP − PCP"]
    assert all(row.cells[3].text == "better" for row in perp_rows)
    assert all(row.cells[1].text == "11" for row in perp_rows)  # PCP's collision drops a pair


def test_markdown_has_the_policy_rows_and_bold(full_tables):
    text = render(full_tables, "markdown")
    lines = text.splitlines()
    for name in (*ROW_NAMES, "Optimal"):
        assert any(line.startswith(f"| {name} |") for line in lines), name
    assert "**" in text
    assert "### Table I" in text


def test_latex_uses_booktabs_and_textbf(full_tables):
    text = render(full_tables, "latex")
    assert text.count(r"\begin{table}") == len(full_tables)
    for block in text.split(r"\begin{tabular}")[1:]:
        top, mid, bottom = (
            block.index(rule) for rule in (r"\toprule", r"\midrule", r"\bottomrule")
        )
        assert top < mid < bottom < block.index(r"\end{tabular}")
    assert r"\textbf{" in text
    assert r"$\delta$" in text and "δ" not in text


def test_csv_parses_with_pyarrow(full_tables):
    text = render(full_tables, "csv")
    parsed = pa_csv.read_csv(io.BytesIO(text.encode())).to_pandas()
    assert tuple(parsed.columns) == CSV_COLUMNS
    cells = sum(len(t.rows) * (len(t.columns) - 1) for t in full_tables)
    notes = parsed[parsed["source"] == "note"]
    assert len(parsed) == cells + sum(bool(t.footnote) for t in full_tables) == cells + len(notes)
    assert set(notes["column"]) == {"footnote"}
    assert set(parsed["table"]) == {table.key for table in full_tables}
    assert parsed["bold"].dtype == bool and parsed["bold"].any()
    pcp_speed = parsed[
        (parsed["table"] == "table_i")
        & (parsed["row"] == "PCP")
        & (parsed["column"].str.startswith("Avg. speed"))
    ]
    assert len(pcp_speed) == 4
    assert (pcp_speed["ci_low"] <= pcp_speed["value"]).all()


def test_json_parses_and_keeps_the_raw_numbers(full_tables):
    data = json.loads(render(full_tables, "json"))
    assert [table["title"] for table in data] == [table.title for table in full_tables]
    table_i = data[0]
    assert table_i["columns"][0] == "Policy"
    perp = next(row for row in table_i["rows"] if row["label"] == "PeRP")
    cell = perp["cells"][0]
    assert isinstance(cell["value"], float) and cell["ci_low"] <= cell["value"] <= cell["ci_high"]
    assert perp["source"] == "ours"


def test_rich_output_names_every_policy(full_tables):
    text = render(full_tables, "rich")
    for name in ROW_NAMES:
        assert name in text
    buffer = io.StringIO()
    render_rich(full_tables[:1], Console(file=buffer, width=240, color_system=None))
    assert "Table I" in buffer.getvalue() and "PeRP" in buffer.getvalue()


def test_compare_paper_puts_the_papers_numbers_beside_ours_labelled_as_the_papers(paper_tables):
    table_i = paper_tables[0]
    labels = [row.label for row in table_i.rows]
    # the paper has no row for no advice or the wave dampers: none is made up for them
    assert labels == [
        "Optimal",
        "Optimal (paper)",
        "No advice",
        "OSL",
        "OSL (paper)",
        "FollowerStopper",
        "PI-Sat",
        "PCP",
        "PCP (paper)",
        "V-RP",
        "V-RP (paper)",
        "TA-RP",
        "TA-RP (paper)",
        "PeRP",
        "PeRP (paper)",
    ]
    pcp_paper = table_i.rows[labels.index("PCP (paper)")]
    assert pcp_paper.source == "paper"
    assert [cell.text for cell in pcp_paper.cells] == ["8.206", "1.635"]
    assert not any(cell.bold for row in table_i.rows if row.source == "paper" for cell in row.cells)
    by_key = {table.key: table for table in paper_tables}
    emissions_paper = next(r for r in by_key["emissions"].rows if r.label == "PeRP (paper)")
    assert emissions_paper.cells[1].text == "3.062 ± 0.083"
    collisions_rows = {row.label for row in by_key["collisions"].rows}
    assert "TA-RP (paper)" in collisions_rows and "OSL (paper)" not in collisions_rows
    paired = by_key["paired_avg_speed"]
    assert paired.columns[-1] == "Δ (paper)"
    perp_gap = next(row for row in paired.rows if row.label == "PeRP − PCP").cells[-1]
    assert perp_gap.text == "+0.029"  # 8.235 − 8.206
    markdown = render(paper_tables, "markdown")
    assert "| PCP (paper) | 8.206 | 1.635 |" in markdown
    rows = json.loads(render(paper_tables, "json"))[0]["rows"]
    assert rows[labels.index("PCP (paper)")]["source"] == "paper"
    assert rows[labels.index("No advice")]["source"] == "ours"


def test_without_compare_paper_no_paper_number_appears():
    text = render(make_tables((20,)), "markdown")
    assert "(paper)" not in text
    assert "8.206" not in text and "8.650" not in text


def test_every_format_renders_and_an_unknown_one_is_a_user_error(paper_tables):
    for fmt in FORMATS:
        assert render(paper_tables, fmt).strip(), fmt
    with pytest.raises(UserError, match="markdown"):
        render(paper_tables, "docx")  # type: ignore[arg-type]


def test_the_baselines_have_a_row_in_every_table_and_are_never_bold():
    """No advice drives fastest, emits least and never collides here: still never bold."""
    rollouts = stand_in_rollouts((1, 20), shifts={**SHIFTS, "human": 2.0, "fs": 1.5})
    rollouts.loc[rollouts.policy == "human", ["co2_g", "co2_paper"]] /= 2
    rollouts.loc[(rollouts.policy == "pi") & (rollouts.rollout == 0), "collided"] = True
    tables = {t.key: t for t in make_tables((1, 20), rollouts=rollouts)}
    for key in ("table_i", "table_delta1", "emissions", "collisions", "by_trait", "rollouts"):
        labels = [row.label for row in tables[key].rows]
        for name in BASELINE_NAMES:
            assert name in labels, (key, name)
        baseline_rows = [row for row in tables[key].rows if row.label in BASELINE_NAMES]
        assert not any(cell.bold for row in baseline_rows for cell in row.cells), key
    table_i = tables["table_i"]
    assert [row.label for row in table_i.rows] == ["Optimal", *ROW_NAMES]
    assert next(r for r in table_i.rows if r.label == "PeRP").cells[0].bold
    for name in BASELINE_NAMES:
        assert name in table_i.footnote  # the footnote says they are not candidates
    collisions = next(r for r in tables["collisions"].rows if r.label == "PI-Sat")
    assert [cell.text for cell in collisions.cells] == ["1", "1"]


def test_every_learned_policy_is_compared_to_no_advice(full_tables):
    table = next(t for t in full_tables if t.key == "paired_human_avg_speed")
    labels = [row.label for row in table.rows]
    assert labels == [f"{n} − No advice" for n in LEARNED_NAMES for _ in range(5)]
    assert "No advice" in table.title
    perp = [row for row in table.rows if row.label == "PeRP − No advice"]
    assert all(row.cells[3].text == "better" for row in perp)
    assert all(1.5 < row.cells[2].value < 1.7 for row in perp)  # 0.3 − (−1.3)


def test_perp_is_compared_to_its_ablations(full_tables):
    table = next(t for t in full_tables if t.key == "paired_perp_avg_speed")
    labels = [row.label for row in table.rows]
    assert labels == ["PeRP − V-RP"] * 5 + ["PeRP − TA-RP"] * 5
    assert "V-RP" in table.title and "TA-RP" in table.title
    gaps = [row.cells[2].value for row in table.rows]
    assert all(0.2 < gap < 0.3 for gap in gaps[:5]) and all(0.17 < gap < 0.27 for gap in gaps[5:])
    assert all(row.cells[3].text == "better" and row.cells[3].bold for row in table.rows)


def test_paired_tables_appear_only_when_both_sides_were_evaluated():
    rollouts = stand_in_rollouts((20,))
    keys = [t.key for t in make_tables((20,), rollouts=rollouts[rollouts.policy != "human"])]
    assert "paired_human_avg_speed" not in keys and "paired_perp_avg_speed" in keys
    tables = {t.key: t for t in make_tables((20,), rollouts=rollouts[rollouts.policy != "vrp"])}
    assert "paired_human_avg_speed" in tables
    assert [row.label for row in tables["paired_perp_avg_speed"].rows] == ["PeRP − TA-RP"]


def test_every_paired_footnote_names_confidence_resamples_and_the_minimum(full_tables):
    paired = [t for t in full_tables if t.key.startswith("paired_")]
    assert len(paired) == 5
    for table in paired:
        assert f"95% bootstrap CI, {RESAMPLES} resamples" in table.footnote, table.key
        assert f"fewer than {MIN_PAIRS_FOR_VERDICT} pairs" in table.footnote, table.key
    assert f"{RESAMPLES} resamples" in full_tables[0].footnote


def test_too_few_pairs_give_no_verdict_and_say_how_many():
    tables = make_tables((20,), rollouts=stand_in_rollouts((20,), rollouts=6))
    table = next(t for t in tables if t.key == "paired_avg_speed")
    # PCP collides in rollout 0: 5 pairs, fewer than the minimum whatever the difference
    assert [row.cells[3].text for row in table.rows] == ["too few pairs (5)"] * 3
    assert not any(row.cells[3].bold or row.cells[2].bold for row in table.rows)


def test_the_quick_scale_banner_starts_every_format():
    tables = make_tables((20,), banner=QUICK_SCALE_BANNER)
    assert render(tables, "rich").splitlines()[0] == QUICK_SCALE_BANNER
    assert render(tables, "markdown").startswith(f"**{QUICK_SCALE_BANNER}**\n")
    latex = render(tables, "latex").splitlines()
    assert latex[1] == "% QUICK SCALE --- a smoke test of the pipeline, not results"
    first_table = next(i for i, line in enumerate(latex) if line.startswith(r"\begin{table}"))
    assert r"\textbf{QUICK SCALE --- a smoke test" in "\n".join(latex[:first_table])
    parsed = pa_csv.read_csv(io.BytesIO(render(tables, "csv").encode())).to_pandas()
    assert parsed.columns[0] == "banner" and (parsed["banner"] == QUICK_SCALE_BANNER).all()
    for table in json.loads(render(tables, "json")):
        assert next(iter(table)) == "banner" and table["banner"] == QUICK_SCALE_BANNER


def test_without_a_banner_no_format_carries_one():
    tables = make_tables((20,))
    for fmt in FORMATS:
        assert "QUICK SCALE" not in render(tables, fmt), fmt
    assert all(table["banner"] is None for table in json.loads(render(tables, "json")))


def _eval_config(tmp_path, *files: str, sets: tuple[str, ...] = ()) -> dict:
    """The config an eval of δ = 20 made under these preset files would record."""
    cfg = resolve_config([EXPERIMENTS_DIR / name for name in files], list(sets))
    run = Run(cfg=cfg, store=ArtifactStore(tmp_path / "store"), command=["pytest"])
    return evaluate.eval_config(run, 20, ["pcp"])


def test_quick_scale_is_read_from_the_evals_configs(tmp_path):
    quick = _eval_config(tmp_path, "quick.toml")
    assert quick_scale([quick]) == "5 rollouts per policy at δ = 20"
    paper_scale = _eval_config(tmp_path, "paper.toml")
    assert quick_scale([paper_scale]) is None
    for variant in sorted((EXPERIMENTS_DIR / "variants").glob("*.toml")):
        config = _eval_config(tmp_path, "paper.toml", f"variants/{variant.name}")
        assert quick_scale([config]) is None, variant.name  # the variants are results
    # one quick eval among paper-scale ones is enough
    assert quick_scale([paper_scale, quick]) is not None
    short = _eval_config(tmp_path, "paper.toml", sets=("eval.horizon=600",))
    assert quick_scale([short]) == "a horizon of 600 steps at δ = 20"
    assert quick_scale([_eval_config(tmp_path, sets=("eval.rollouts=20",))]) is None
    assert quick_scale([{"delta": 20}]) is None  # an older eval's config: not judged


# --------------------------------------------------------------------------- figures


def stand_in_trajectories(steps: int = 300, vehicles: int = 10, circumference: float = 640.0):
    """A stand-in for the eval stage's trajectories table: a wave moving backwards on the ring."""
    frames = []
    for index, policy in enumerate(("osl", "pcp", "perp")):
        position = np.arange(vehicles) * circumference / vehicles
        records = []
        for step in range(steps):
            phase = 2 * np.pi * (position + 0.4 * step) / circumference
            speed = np.clip(7.0 + (3.0 - index) * np.sin(phase), 0.0, None)
            records.append((np.full(vehicles, step), np.arange(vehicles), position, speed))
            position = (position + speed * 0.1) % circumference
        step_col, vehicle, pos, spd = (
            np.concatenate(parts) for parts in zip(*records, strict=True)
        )
        frames.append(
            pd.DataFrame(
                {
                    "policy": policy,
                    "delta": 20,
                    "step": step_col,
                    "vehicle": vehicle,
                    "position": pos,
                    "speed": spd,
                    "is_ego": vehicle == 0,
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def assert_png(path):
    data = path.read_bytes()
    assert len(data) > 0 and data.startswith(PNG_SIGNATURE)
    pixels = mpimg.imread(path)
    assert pixels.ndim == 3 and pixels.shape[0] > 100 and pixels.shape[1] > 100
    return data


def test_speed_vs_delta_writes_a_deterministic_png(tmp_path):
    summary = summarize(stand_in_rollouts((1, 20, 100)), resamples=RESAMPLES)
    first, second = tmp_path / "a" / "speed.png", tmp_path / "b" / "speed.png"
    figures.speed_vs_delta(summary, first, optimal_speed=OPTIMAL)
    figures.speed_vs_delta(summary, second, optimal_speed=OPTIMAL)
    assert assert_png(first) == assert_png(second)


def test_speed_vs_delta_with_a_single_delta(tmp_path):
    summary = summarize(stand_in_rollouts((20,)), resamples=RESAMPLES)
    figures.speed_vs_delta(summary, tmp_path / "speed.png")
    assert_png(tmp_path / "speed.png")


def test_time_space_writes_a_png_per_delta_and_downsamples(tmp_path):
    trajectories = stand_in_trajectories()
    path = tmp_path / "time_space.png"
    figures.time_space(trajectories, path, 640.0, "δ=20, rollout 0", max_points_per_panel=1000)
    assert_png(path)
    other = pd.concat([trajectories, trajectories.assign(delta=50)])
    with pytest.raises(ValueError, match="pass delta"):
        figures.time_space(other, tmp_path / "x.png", 640.0, "two deltas")
    figures.time_space(other, tmp_path / "d50.png", 640.0, "δ=50", delta=50)
    assert_png(tmp_path / "d50.png")


def test_speed_vs_delta_draws_every_baseline(tmp_path):
    summary = summarize(stand_in_rollouts((10, 20)), resamples=RESAMPLES)
    figure = figures.speed_vs_delta(summary, tmp_path / "speed.png", optimal_speed=OPTIMAL)
    legend = [text.get_text() for text in figure.axes[0].get_legend().get_texts()]
    for name in ("FollowerStopper", "PI-Sat", *LEARNED_NAMES):
        assert name in legend, name
    # no advice and OSL do not depend on δ: a level each
    assert any(label.startswith("No advice (") for label in legend)
    assert any(label.startswith("OSL (") for label in legend)


def test_the_time_space_title_names_rollout_seed_and_trait(tmp_path):
    rollouts = stand_in_rollouts((20, 50))
    title = figures.time_space_title(20, 0, rollouts)
    assert title == "Time–space diagram, δ = 20: rollout 0 (episode seed 500, driver trait −5 m/s)"
    assert "seed 504" in figures.time_space_title(50, 4, rollouts)
    assert "driver trait +0 m/s" in figures.time_space_title(50, 4, rollouts)
    assert figures.time_space_title(20, 99, rollouts) == "Time–space diagram, δ = 20: rollout 99"
    figure = figures.time_space(stand_in_trajectories(), tmp_path / "ts.png", 640.0, title)
    assert figure.get_suptitle() == title


def stand_in_curve(iterations: int, start: float, trials: int | None = None) -> pd.DataFrame:
    """A stand-in for a training_curve.parquet: the ego's speed rising over the iterations."""
    frames = []
    for trial in range(trials or 1):
        iteration = np.arange(1, iterations + 1)
        frame = pd.DataFrame(
            {
                "iteration": iteration,
                "mean_ego_speed": start + trial * 0.2 + np.log(iteration) / 3,
                "mean_episode_reward": 100.0 + iteration,
            }
        )
        if trials is not None:
            frame.insert(0, "trial", trial)
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def test_training_curves_draw_each_policy_and_mark_the_kept_trial(tmp_path):
    curves = {
        "perp": stand_in_curve(30, 6.5),
        "pcp": stand_in_curve(50, 6.0, trials=3),
        "vrp": stand_in_curve(30, 6.4),
    }
    path = tmp_path / "training_curves_d20.png"
    figure = figures.training_curves(curves, path, delta=20, kept_trials={"pcp": 1})
    assert_png(path)
    axes = figure.axes[0]
    assert "δ = 20" in axes.get_title()
    assert len(axes.get_lines()) == 3 + 1 + 1  # three PCP trials, V-RP, PeRP
    legend = [text.get_text() for text in axes.get_legend().get_texts()]
    assert legend == ["PCP (trial 1, kept)", "V-RP", "PeRP"]
    alphas = [line.get_alpha() for line in axes.get_lines()[:3]]
    assert alphas[1] == 1.0 and alphas[0] < 0.5 and alphas[2] < 0.5
    kept = axes.get_lines()[1]
    assert kept.get_ydata()[0] == pytest.approx(6.2)  # trial 1 starts 0.2 above trial 0
    with pytest.raises(ValueError):
        figures.training_curves({}, tmp_path / "none.png")


def test_ego_trace_is_broken_where_it_passes_the_origin():
    time = np.arange(5) * 1.0
    position = np.array([600.0, 630.0, 20.0, 50.0, 80.0])
    broken_time, broken_position = figures._break_at_wraps(time, position, 640.0)
    assert np.isnan(broken_position[2]) and len(broken_position) == 6
    assert np.isnan(broken_time[2])


# --------------------------------------------------------------------------- the report stage


def test_the_report_stage_writes_the_document_curves_and_banner(tmp_path, monkeypatch, capsys):
    """``perp report`` over two stand-in quick-scale evals in a stand-in store: the PCP of
    δ = 50 is not in the store (as the shipped store may lack one), so its curve is left out."""
    from perp_cli.stages import report

    run = Run(
        cfg=resolve_config([EXPERIMENTS_DIR / "quick.toml"]),
        store=ArtifactStore(tmp_path / "store"),
        command=["pytest"],
    )
    store = run.store

    def writes(files: dict[str, pd.DataFrame], metrics: dict | None = None):
        def make(directory):
            for name, frame in files.items():
                frame.to_parquet(directory / name, index=False)
            return metrics or {}

        return make

    pcp_curve = stand_in_curve(8, 6.0, trials=2)
    evals = []
    for delta in (20, 50):
        # Stand-ins under the ids and configs the stages would write: the store parses both.
        pcp, _ = store.build(
            "pcp",
            train_pcp.pcp_id(run, delta),
            config=train_pcp.pcp_config(run, delta),
            seed=0,
            inputs=[],
            make=writes({"training_curve.parquet": pcp_curve}, {"best_trial": 1}),
        )
        perp, _ = store.build(
            "residual",
            train_perp.residual_id(run, delta, "perp"),
            config=train_perp.residual_config(run, delta, "perp"),
            seed=0,
            inputs=[pcp],
            make=writes({"training_curve.parquet": stand_in_curve(6, 6.5)}),
        )
        rollouts = stand_in_rollouts((delta,), rollouts=run.cfg.eval.rollouts)
        trajectories = stand_in_trajectories().assign(delta=delta)
        evaluation, _ = store.build(
            "eval",
            evaluate.eval_id(run, delta, list(POLICIES)),
            config=evaluate.eval_config(run, delta, list(POLICIES)),
            seed=0,
            inputs=[pcp, perp],
            make=writes({"rollouts.parquet": rollouts, "trajectories.parquet": trajectories}),
        )
        evals.append(evaluation)
    shutil.rmtree(store.root / "pcp" / train_pcp.pcp_id(run, 50))

    titles, curves = {}, {}
    time_space, training_curves = figures.time_space, figures.training_curves

    def spy_time_space(trajectories, path, circumference, title, **kwargs):
        titles[path.name] = title
        return time_space(trajectories, path, circumference, title, **kwargs)

    def spy_training_curves(given, path, delta=None, kept_trials=None):
        curves[path.name] = (sorted(given), kept_trials)
        return training_curves(given, path, delta, kept_trials)

    monkeypatch.setattr(figures, "time_space", spy_time_space)
    monkeypatch.setattr(figures, "training_curves", spy_training_curves)

    artifact = report.run(run, evals, fmt="markdown")

    assert capsys.readouterr().out.startswith(f"**{QUICK_SCALE_BANNER}**")
    files = {record.path for record in artifact.manifest.files}
    assert {"tables_document.tex", "training_curves_d20.png", "training_curves_d50.png"} <= files
    document = artifact.file("tables_document.tex").read_text()
    assert document.startswith("\\documentclass{article}") and "QUICK SCALE ---" in document
    assert curves == {
        "training_curves_d20.png": (["pcp", "perp"], {"pcp": 1}),
        "training_curves_d50.png": (["perp"], {}),
    }
    assert titles["time_space_d20.png"] == (
        "Time–space diagram, δ = 20: rollout 0 (episode seed 500, driver trait −5 m/s)"
    )
    assert artifact.manifest.metrics["quick_scale"] == "5 rollouts per policy at δ = 20"
    tables = json.loads(artifact.file("tables.json").read_text())
    assert {"paired_human_avg_speed", "paired_perp_avg_speed"} <= {t["key"] for t in tables}
    paired = next(t for t in tables if t["key"] == "paired_avg_speed")
    assert "200 resamples" in paired["footnote"]  # the quick preset's count
    # 5 rollouts, one a PCP collision: 4 pairs, too few for a verdict
    assert {row["cells"][3]["text"] for row in paired["rows"]} == {"too few pairs (4)"}
