"""Ids follow the code: every result-changing component has a recorded version whose
fingerprint matches the source, a version bump gives new ids (pure logic, no SUMO), and a
real manifest records the versions (the session's quick chain)."""

from __future__ import annotations

import json

import pytest

from perp_cli.store import artifact_id, versions
from perp_cli.store.manifest import Manifest


def test_every_component_matches_its_recorded_version():
    """Fails when a result-changing module changed without `perp versions bump`
    (results can change) or `accept` (they cannot): the message says which."""
    assert versions.unrecorded() == []


def test_every_module_of_the_package_that_makes_results_is_in_a_component():
    covered = {p for c in versions.COMPONENTS for p in versions.component_files(c)}
    for folder in ("sim", "policies", "dti", "stages", "report"):
        for path in (versions.PACKAGE_DIR / folder).glob("*.py"):
            if path.name not in ("__init__.py", "common.py", "plan.py"):
                assert path in covered, path


def test_docstrings_and_comments_do_not_change_a_fingerprint(tmp_path, monkeypatch):
    source = 'def f(x):\n    """Doc."""\n    return x + 1  # why\n'
    edited = 'def f(x):\n    """Another doc."""\n    # a new comment\n    return x + 1\n'
    changed = "def f(x):\n    return x + 2\n"
    monkeypatch.setattr(versions, "PACKAGE_DIR", tmp_path)
    monkeypatch.setitem(versions.COMPONENTS, "probe", ("probe.py",))
    prints = []
    for text in (source, edited, changed):
        (tmp_path / "probe.py").write_text(text)
        prints.append(versions.fingerprint("probe"))
    assert prints[0] == prints[1] != prints[2]


def test_a_version_bump_changes_the_ids_of_the_kinds_that_run_it(monkeypatch):
    pcp_before = artifact_id("pcp", {"delta": 20}, [], "pcp-d20")
    report_before = artifact_id("report", {"evals": []}, [], "report")
    bumped = json.loads(versions.VERSIONS_FILE.read_text())
    bumped["env"]["version"] += 1
    monkeypatch.setattr(versions, "_recorded", lambda: bumped)
    assert artifact_id("pcp", {"delta": 20}, [], "pcp-d20") != pcp_before
    # The report never runs the env: its ids stay.
    assert artifact_id("report", {"evals": []}, [], "report") == report_before


@pytest.mark.parametrize("kind", list(versions.KIND_COMPONENTS))
def test_every_kind_has_code_versions(kind):
    recorded = versions.code_versions(kind)
    assert recorded and all(isinstance(v, int) and v >= 1 for v in recorded.values())


@pytest.mark.slow
@pytest.mark.sumo
def test_manifest_records_the_code_versions(quick_eval):
    # The real manifests of `perp eval --quick`'s chain (the session's store): each records
    # the versions of its kind's components, the ones its id hashed.
    root, _ = quick_eval
    seen = set()
    for path in sorted(root.glob("*/*/manifest.json")):
        manifest = Manifest.model_validate_json(path.read_text(encoding="utf-8"))
        assert manifest.code_versions == versions.code_versions(manifest.kind), path
        assert set(manifest.code_versions) == set(versions.KIND_COMPONENTS[manifest.kind])
        seen.add(manifest.kind)
    # A drive is recorded from a person and a tune is a search, neither in the chain
    # (tests/drive/test_drive.py and tests/tune/test_tune.py build them).
    assert seen == set(versions.KIND_COMPONENTS) - {"drive", "tune"}


def test_a_module_named_outright_belongs_to_that_component_alone(monkeypatch):
    # sim/emissions.py is matched by env's glob, but only the evals' `emissions` owns it: a
    # change there re-ids evals and leaves the PCPs, datasets and residuals alone.
    emissions = versions.PACKAGE_DIR / "sim" / "emissions.py"
    assert versions.component_files("emissions") == [emissions]
    assert emissions not in versions.component_files("env")
    assert versions.PACKAGE_DIR / "sim" / "metrics.py" in versions.component_files("env")
    bumped = json.loads(versions.VERSIONS_FILE.read_text())
    before = {k: artifact_id(k, {"delta": 20}, [], k) for k in ("pcp", "residual", "eval")}
    bumped["emissions"]["version"] += 1
    monkeypatch.setattr(versions, "_recorded", lambda: bumped)
    after = {k: artifact_id(k, {"delta": 20}, [], k) for k in before}
    assert after["pcp"] == before["pcp"] and after["residual"] == before["residual"]
    assert after["eval"] != before["eval"]
