"""The report's files declared once (``perp_cli.report.files``): the stage names them, the
page captions and orders them, and ``perp report --out`` copies every one of them."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR
from perp_cli.report import export, files

runner = CliRunner()
PENETRATION = EXPERIMENTS_DIR / "results" / "penetration"


@pytest.mark.parametrize("delta", [1, 20, 100])
@pytest.mark.parametrize("k", [1, 2, 4, 8])
def test_every_name_the_stage_makes_is_one_export_keeps(delta, k):
    for declared in files.REPORT_FILES:
        name = declared.name(delta, k)
        assert export.is_report_name(name), name
        found = files.find(name)
        assert found is not None and found[0] is declared
        if declared.per_delta:
            assert found[1] == {"delta": delta, "k": k}


def test_a_name_no_report_makes_is_left_out():
    for name in ["manifest.json", "time_space_d0.png", "training_curves.png", "notes.png",
                 "../tables.md", "time_space_d20_k.png", "tables.md.bak"]:  # fmt: skip
        assert not export.is_report_name(name), name


def test_a_figure_of_several_advised_cars_is_captioned_by_delta_and_k():
    assert files.caption("training_curves_d20.png").endswith("this δ. (δ = 20)")
    assert files.caption("training_curves_d20_k4.png").endswith("(δ = 20, k = 4)")
    assert files.caption("time_space_d5_k2.png").endswith("(δ = 5, k = 2)")
    assert "_k" not in files.caption("time_space_d20_k4.png")


def test_the_page_orders_the_figures_as_it_always_did():
    names = ["dti_latent.png", "training_curves_d20_k2.png", "time_space_d5.png",
             "training_curves_d5.png", "time_space_d20.png", "speed_vs_delta.png",
             "time_space_d20_k2.png"]  # fmt: skip
    assert sorted(names, key=files.page_order) == [
        "speed_vs_delta.png", "time_space_d5.png", "training_curves_d5.png",
        "time_space_d20.png", "time_space_d20_k2.png", "training_curves_d20_k2.png",
        "dti_latent.png",
    ]  # fmt: skip


@pytest.mark.skipif(
    not (PENETRATION / "README.md").is_file(), reason="the penetration store is not shipped"
)
def test_report_out_over_several_k_keeps_every_figure_it_made(tmp_path):
    # One eval at k = 1 and one at k = 2 of the shipped penetration study: a penetration
    # report, with a time-space diagram and training curves per count.
    evals = ["eval-d20-097e043caee9", "eval-d20-103a55a88bfa"]
    out = tmp_path / "out"
    argv = ["report", *evals, "--mixed", "--format", "markdown", "--no-progress",
            "--artifacts", str(tmp_path / "store"), "--out", str(out)]  # fmt: skip
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    assert f"left out of {out}" not in result.output
    (report,) = (tmp_path / "store" / "report").iterdir()
    listed = {f["path"] for f in json.loads((report / "manifest.json").read_text())["files"]}
    assert {"training_curves_d20_k2.png", "time_space_d20_k2.png"} <= listed
    assert listed <= {p.name for p in out.iterdir()}
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "(δ = 20, k = 2)" in page and "20_k2)" not in page
