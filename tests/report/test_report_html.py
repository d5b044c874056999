"""``perp report --format html``: one self-contained page of the tables, the figures and where
every number comes from — checked as markup, and opened in a real headless browser (Debian's
chromium through selenium), which must find every table and figure and load nothing else."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil

import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.report.html import Provenance, html_document
from perp_cli.report.model import Cell, Row, Table
from perp_cli.report.render import QUICK_SCALE_BANNER, render

runner = CliRunner()
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _tables() -> list[Table]:
    speed = Table(
        "table_i", "Table I: average speed <m/s>", ("Policy", "Avg. speed", "Avg. std"),
        (
            Row("PCP", (Cell("8.1 [8.0, 8.2]", 8.1, 8.0, 8.2, bold=True), Cell("1.9", 1.9))),
            Row("PCP (paper)", (Cell("8.206"), Cell("–")), source="paper"),
        ),
        footnote="From eval-d20-aaaa.",
        header=(("δ=20 (2 s)", "Avg. speed"), ("δ=20 (2 s)", "std")),
        banner=QUICK_SCALE_BANNER,
    )  # fmt: skip
    paired = Table(
        "paired", "PeRP − PCP", ("Policy", "Δ", "verdict"),
        (Row("PeRP − PCP", (Cell("+0.1 [+0.0, +0.2]", 0.1), Cell("better", bold=True))),),
        banner=QUICK_SCALE_BANNER,
    )  # fmt: skip
    return [speed, paired]


def test_the_page_holds_every_table_cell_banner_figure_and_provenance(tmp_path):
    figure = tmp_path / "time_space_d20.png"
    figure.write_bytes(PNG_SIGNATURE + b"stand-in")
    provenance = Provenance(
        "report-0123",
        {"bootstrap_resamples": 200},
        [{"id": "eval-d20-aaaa", "delta": 20, "policies": ["pcp", "perp"],
          "config": {"eval": {"rollouts": 5}},
          "inputs": [{"kind": "pcp", "id": "pcp-d20-bbbb", "config": {"iterations": 4}}]}],
    )  # fmt: skip
    page = html_document(_tables(), [figure], provenance)
    assert page.startswith("<!DOCTYPE html>") and page.count("<table>") == 2
    assert f'<p class="banner" role="alert">{QUICK_SCALE_BANNER}</p>' in page
    assert "average speed &lt;m/s&gt;" in page  # escaped, never markup
    assert '<th scope="colgroup" colspan="2">δ=20 (2 s)</th>' in page
    assert '<td data-value="8.1" data-ci-low="8.0" data-ci-high="8.2">' in page
    assert "<strong>8.1 [8.0, 8.2]</strong>" in page and '<tr class="paper">' in page
    assert '<td class="verdict-better"><strong>better</strong></td>' in page
    encoded = base64.b64encode(figure.read_bytes()).decode()
    assert f'src="data:image/png;base64,{encoded}"' in page
    assert "Time–space diagram" in page and "(δ = 20)" in page
    for text in ("report-0123", "eval-d20-aaaa", "pcp-d20-bbbb", "&quot;rollouts&quot;: 5",
                 "&quot;iterations&quot;: 4", "&quot;bootstrap_resamples&quot;: 200"):  # fmt: skip
        assert text in page, text
    # Self-contained: no script, and nothing fetched from anywhere.
    assert "<script" not in page and not re.search(r'(src|href)="(?!data:)', page)


def test_html_is_one_of_the_formats_every_renderer_offers():
    page = render(_tables(), "html")
    assert page.count("<table>") == 2 and "<figure" not in page


# --------------------------------------------------------------------------- the real report


def _report_dir(root):
    (directory,) = (root / "report").iterdir()
    return directory


@pytest.mark.sumo
def test_the_quick_reports_page_embeds_its_figures_and_names_its_evals(quick_eval, tmp_path):
    root, _ = quick_eval
    out = tmp_path / "html"
    argv = ["report", "--latest", "--quick", "--compare-paper", "--format", "html", "--out",
            str(out), "--artifacts", str(root), "--no-shipped"]  # fmt: skip
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    # The report `perp eval` made: its id and its page are found, not remade.
    report = _report_dir(root)
    assert report.name in result.stderr
    page = (out / "index.html").read_text()
    assert page == (report / "index.html").read_text()
    # With --out the 230 KB page goes there, and stdout says where (without, it is printed).
    assert result.stdout == f"the HTML report: {out / 'index.html'} (open it in a browser)\n"
    # Written to be shared, as the umask says (once mkstemp's 0600), like the store's copy.
    umask = os.umask(0)
    os.umask(umask)
    for made in (out / "index.html", report / "index.html"):
        assert made.stat().st_mode & 0o777 == 0o666 & ~umask, made
    assert report.stat().st_mode & 0o777 == 0o777 & ~umask  # once mkdtemp's 0700
    assert page.count("<table>") == len(json.loads((report / "tables.json").read_text()))
    pngs = sorted(report.glob("*.png"))
    assert {p.name for p in pngs} >= {"speed_vs_delta.png", "time_space_d20.png"}
    for png in pngs:
        assert base64.b64encode(png.read_bytes()).decode() in page, png.name
    (eval_dir,) = (root / "eval").iterdir()
    assert f'id="{eval_dir.name}"' in page and QUICK_SCALE_BANNER in page
    assert "&quot;rollouts&quot;: 5" in page  # the eval's config, as the tables used it


@pytest.mark.sumo
def test_a_report_made_before_html_is_rendered_again(quick_eval, tmp_path):
    root = tmp_path / "store"
    shutil.copytree(quick_eval[0], root)
    report = _report_dir(root)
    manifest = json.loads((report / "manifest.json").read_text())
    manifest["files"] = [f for f in manifest["files"] if f["path"] != "index.html"]
    (report / "manifest.json").write_text(json.dumps(manifest))
    (report / "index.html").unlink()
    argv = ["report", "--latest", "--quick", "--compare-paper", "--format", "html",
            "--artifacts", str(root), "--no-shipped"]  # fmt: skip
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    assert f"report {report.name} was made before perp wrote html" in result.stderr
    assert (report / "index.html").read_text() == result.stdout


# --------------------------------------------------------------------------- a real browser


@pytest.mark.sumo
def test_the_page_opens_whole_in_a_real_browser(quick_eval, tmp_path, chromium):
    root, _ = quick_eval
    out = tmp_path / "html"
    argv = ["report", "--latest", "--quick", "--compare-paper", "--format", "html", "--out",
            str(out), "--artifacts", str(root), "--no-shipped"]  # fmt: skip
    assert runner.invoke(app, argv).exit_code == 0
    expected_tables = len(json.loads((out / "tables.json").read_text()))
    expected_figures = len(list(out.glob("*.png")))
    browser = chromium(window_size="1280,1600")
    browser.get((out / "index.html").as_uri())
    found = browser.execute_script(
        """
        const images = [...document.images];
        return {
          title: document.title,
          tables: document.querySelectorAll("table").length,
          captions: [...document.querySelectorAll("table caption")].map(c => c.textContent),
          figures: document.querySelectorAll("figure img").length,
          loaded: images.filter(i => i.complete && i.naturalWidth > 0).length,
          fetched: performance.getEntriesByType("resource")
            .map(e => e.name).filter(n => !n.startsWith("data:")),
          banner: document.querySelector(".banner").textContent,
          height: document.body.scrollHeight,
        };
        """
    )
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    screenshot = tmp_path / "report.png"
    browser.set_window_size(1280, min(int(found["height"]) + 100, 16000))
    assert browser.save_screenshot(str(screenshot))
    assert found["title"] == "perp report: δ = 20"
    assert found["tables"] == expected_tables and found["captions"][0].startswith("Table I")
    assert found["figures"] == expected_figures >= 4
    assert found["loaded"] == expected_figures  # every embedded PNG decoded
    assert found["fetched"] == [] and errors == []  # nothing from elsewhere, nothing failed
    assert found["banner"] == QUICK_SCALE_BANNER
    assert screenshot.read_bytes().startswith(PNG_SIGNATURE)
    print(f"screenshot of the HTML report: {screenshot}")
