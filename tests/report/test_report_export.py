"""``perp report --out`` (``report/export.py``), a rule a store from elsewhere is held to:
it writes only the report's names, records them in its ledger, and never writes over a file
it did not write, nor through a link (no SUMO)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from perp_cli.errors import UserError
from perp_cli.report import export


def _report_files(tmp_path: Path, text: str) -> list[tuple[str, Path]]:
    source = tmp_path / f"report-{len(text)}"
    source.mkdir(exist_ok=True)
    files = []
    for name in ("tables.md", "time_space_d20.png", "conftest.py", "sub/.bashrc"):
        path = source / name
        path.parent.mkdir(exist_ok=True)
        path.write_text(f"{text} {name}")
        files.append((name, path))
    return files


def test_export_writes_only_report_names_and_records_them(tmp_path):
    out = tmp_path / "out"
    left_out = export.export(_report_files(tmp_path, "one"), out)
    assert left_out == ["conftest.py", "sub/.bashrc"]
    assert sorted(p.name for p in out.iterdir()) == [
        ".perp-report.json",
        "tables.md",
        "time_space_d20.png",
    ]
    ledger = json.loads((out / export.LEDGER).read_text())["files"]
    assert set(ledger) == {"tables.md", "time_space_d20.png"}
    # A report may replace what a report wrote there and nobody changed.
    export.export(_report_files(tmp_path, "second"), out)
    assert (out / "tables.md").read_text() == "second tables.md"


def test_export_refuses_a_file_it_did_not_write_unless_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "tables.md").write_text("mine")
    with pytest.raises(UserError, match=r"tables\.md, which no perp report wrote there"):
        export.export(_report_files(tmp_path, "one"), out)
    assert sorted(p.name for p in out.iterdir()) == ["tables.md"]
    export.export(_report_files(tmp_path, "one"), out, overwrite=True)
    assert (out / "tables.md").read_text() == "one tables.md"


def test_export_replaces_a_link_never_writes_through_it(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (out / "tables.md").symlink_to(victim)
    with pytest.raises(UserError, match="--overwrite"):
        export.export(_report_files(tmp_path, "one"), out)
    export.export(_report_files(tmp_path, "one"), out, overwrite=True)
    assert victim.read_text() == "precious"
    assert not (out / "tables.md").is_symlink()
