"""The report's LaTeX compiles: pdflatex on a full five-δ report, and nothing but ASCII in it.

The rollouts table is a synthetic stand-in for what ``perp eval`` writes (every policy perp
knows at the paper's five hold lengths, 10 rollouts each, a few collisions; made-up numbers):
what is tested is typesetting, not traffic. The compile tests need ``pdflatex`` (TeX Live's
texlive-latex-base and texlive-latex-recommended) and are skipped without it.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from perp_cli.names import POLICIES
from perp_cli.report import render as render_module
from perp_cli.report.render import (
    QUICK_SCALE_BANNER,
    Table,
    build_tables,
    latex_document,
    latex_escape,
    render,
)
from perp_cli.report.tables import by_trait, paired_comparisons, summarize

DELTAS = (1, 10, 20, 50, 100)
ROLLOUTS = 10
RESAMPLES = 200
OVERFULL = re.compile(r"Overfull \\hbox \((\d+(?:\.\d+)?)pt too wide\)")


def stand_in_rollouts() -> pd.DataFrame:
    """A stand-in for a paper-δ eval of every policy: 10 rollouts each, seeds shared per δ,
    traits cycled as the eval stage cycles them, and collisions for some policies."""
    rng = np.random.default_rng(11)
    traits = (-5.0, -2.5, 0.0, 2.5, 5.0)
    rows = []
    for delta in DELTAS:
        episode_speed = rng.normal(7.0, 0.1, ROLLOUTS)
        for index, policy in enumerate(POLICIES):
            for rollout in range(ROLLOUTS):
                # the aggressive driver crashes under TA-RP; PI-Sat crashes one more
                collided = (policy == "tarp" and rollout % 5 == 4) or (
                    policy == "pi" and rollout == 1 and delta >= 50
                )
                rows.append(
                    {
                        "policy": policy,
                        "delta": delta,
                        "rollout": rollout,
                        "seed": 10_000 * delta + rollout,
                        "trait_mu": traits[rollout % 5],
                        "avg_speed": episode_speed[rollout] + 0.1 * index + rng.normal(0, 0.02),
                        "speed_std": 1.3 + rng.normal(0, 0.05),
                        "fleet_speed_std": 2.0 + rng.normal(0, 0.1),
                        "co2_g": 21_000 + rng.normal(0, 200),
                        "co2_paper": 2.1e8 + rng.normal(0, 2e6),
                        "fuel": 9_000 + rng.normal(0, 90),
                        "collided": collided,
                        "collision_step": 123 if collided else -1,
                    }
                )
    return pd.DataFrame(rows)


def full_report(compare_paper: bool, banner: str | None = QUICK_SCALE_BANNER) -> list[Table]:
    rollouts = stand_in_rollouts()
    return build_tables(
        summarize(rollouts, resamples=RESAMPLES),
        paired_comparisons(rollouts, resamples=RESAMPLES),
        8.64,
        compare_paper,
        traits=by_trait(rollouts),
        sources=[f"eval-d{delta}-0123456789ab" for delta in DELTAS],
        banner=banner,
    )


@pytest.fixture(scope="module", params=[False, True], ids=["ours", "with-paper"])
def tables(request) -> list[Table]:
    return full_report(request.param)


def test_the_stand_in_report_has_every_table(tables):
    keys = {table.key for table in tables}
    assert {"table_i", "table_delta1", "emissions", "collisions", "by_trait", "rollouts"} <= keys
    assert {key for key in keys if key.startswith("paired_")} == {
        "paired_avg_speed",
        "paired_speed_std",
        "paired_osl_avg_speed",
        "paired_human_avg_speed",
        "paired_perp_avg_speed",
    }


def test_the_latex_is_ascii_only(tables):
    for text in (render(tables, "latex"), latex_document(tables)):
        strays = sorted({char for char in text if not char.isascii()})
        assert strays == [], strays


def test_every_character_the_renderer_can_print_has_a_latex_form():
    """Each non-ASCII character in the report's sources (labels, footnotes, names) is mapped
    on purpose, not left to the "?" fallback: add a mapping when adding a symbol."""
    package = Path(render_module.__file__).parent
    # the metrics' labels are declared beside the metrics (sim/metrics.py)
    sources = [
        *package.glob("*.py"),
        package.parent / "names.py",
        package.parent / "sim" / "metrics.py",
    ]
    characters = {char for path in sources for char in path.read_text() if not char.isascii()}
    assert {"δ", "Δ", "Σ", "±", "−", "×", "⁸", "–", "↑", "↓", "—"} <= characters
    for char in sorted(characters):
        latex = latex_escape(char)
        assert latex.isascii() and latex != "?", (char, latex)


@pytest.mark.parametrize(
    ("text", "latex"),
    [
        ("CO2 (×10⁸)", r"CO2 ($\times 10^{8}$)"),
        ("δ=20 (2 s)", r"$\delta$=20 (2 s)"),
        ("Σ CO2", r"$\Sigma$ CO2"),
        ("Δ avg. speed", r"$\Delta$ avg. speed"),
        ("7.1 ± 0.2", r"7.1 $\pm$ 0.2"),
        ("PeRP − PCP", r"PeRP $-$ PCP"),
        ("500–511", "500--511"),
        ("m/s²", r"m/s$^{2}$"),
        ("QUICK SCALE — a", "QUICK SCALE --- a"),
        ("a_b & 50% #1 {x}", r"a\_b \& 50\% \#1 \{x\}"),
        ("7.123 (n=3)", "7.123 (n=3)"),
        ("trait −5", r"trait $-$5"),
    ],
)
def test_latex_escape(text, latex):
    assert latex_escape(text) == latex


def test_captions_do_not_repeat_the_word_table(tables):
    text = render(tables, "latex")
    captions = re.findall(r"\\caption\{([^\n]*)\}", text)
    assert len(captions) == len(tables)
    assert not any(caption.startswith("Table") for caption in captions)
    assert "Average speed and average std (the paper's Table I)" in captions


def test_wide_tables_are_split_per_quantity_and_fitted_to_the_line(tables):
    text = render(tables, "latex")
    block = text.split(r"\begin{table}")[1]  # Table I at δ = 10, 20, 50, 100
    assert block.count(r"\begin{tabular}") == 2  # average speed, then average std
    assert block.count(r"\perpfit{") == 2
    assert r"\providecommand{\perpfit}" in text and r"\resizebox{\linewidth}{!}" in text


def test_the_document_has_what_it_needs():
    document = latex_document(full_report(False))
    assert document.startswith("\\documentclass{article}\n")
    for package in ("booktabs", "graphicx"):
        assert f"\\usepackage{{{package}}}" in document
    assert document.index(r"\begin{document}") < document.index(r"\begin{table}")
    assert document.rstrip().endswith(r"\end{document}")


def compile_latex(document: str, directory: Path) -> str:
    """pdflatex's log of ``document``; fails the test (with the log's tail) unless exit 0."""
    (directory / "report.tex").write_text(document)
    done = subprocess.run(
        ["pdflatex", "-halt-on-error", "-interaction=nonstopmode", "report.tex"],
        cwd=directory,
        capture_output=True,
        text=True,
        timeout=180,
    )
    log = (directory / "report.log").read_text(errors="replace")
    assert done.returncode == 0, log[-3000:]
    assert (directory / "report.pdf").stat().st_size > 0
    return log


needs_pdflatex = pytest.mark.skipif(shutil.which("pdflatex") is None, reason="needs pdflatex")


@needs_pdflatex
def test_the_full_report_compiles_with_no_overfull_line(tables, tmp_path):
    log = compile_latex(latex_document(tables), tmp_path)
    too_wide = [float(points) for points in OVERFULL.findall(log)]
    assert all(points <= 1.0 for points in too_wide), too_wide
    assert "Unicode character" not in log


@needs_pdflatex
def test_the_fragment_compiles_inside_a_narrow_two_column_paper(tmp_path):
    """What a user does with tables.tex: \\input it in their own paper, where a column is far
    narrower than our document's line; the fragment fits itself to the column."""
    (tmp_path / "tables.tex").write_text(render(full_report(True), "latex"))
    document = (
        "\\documentclass[twocolumn]{article}\n\\usepackage{booktabs}\n\\usepackage{graphicx}\n"
        "\\begin{document}\n\\input{tables.tex}\n\\end{document}\n"
    )
    log = compile_latex(document, tmp_path)
    too_wide = [float(points) for points in OVERFULL.findall(log)]
    assert all(points <= 1.0 for points in too_wide), too_wide
