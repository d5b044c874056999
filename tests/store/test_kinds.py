"""The kinds of artifact, declared once (``perp_cli.store.kinds``): every table keyed by kind
is read from it or checked against it, and the stages' files are the ones it lists."""

from __future__ import annotations

import pytest

from perp_cli import pipeline
from perp_cli.drive import recording
from perp_cli.dti import MODEL_CONFIG_FILE, MODEL_FILE
from perp_cli.policies import authors, trpo_model
from perp_cli.stages import collect, evaluate, import_pcp, plan, train_dti, trials
from perp_cli.store import KINDS as STORE_KINDS
from perp_cli.store import kinds, manifest_rules, versions


def test_every_table_keyed_by_kind_covers_the_declared_kinds():
    assert STORE_KINDS == kinds.KIND_NAMES
    assert set(manifest_rules.ID_PATTERNS) == set(versions.KIND_COMPONENTS) == set(kinds.KINDS)
    assert set(plan.BUILDERS) == set(kinds.computed())
    assert set(pipeline.STAGES) == {k for k, spec in kinds.KINDS.items() if spec.node}


def test_a_table_that_misses_a_kind_is_refused_by_name():
    with pytest.raises(RuntimeError, match=r"covers the kinds .* declares .*report"):
        kinds.check_covers("a table", [k for k in kinds.KIND_NAMES if k != "report"])
    kinds.check_covers("a table", kinds.KIND_NAMES)  # the whole set passes


@pytest.mark.parametrize(
    ("kind", "file"),
    [
        ("pcp", trpo_model.MODEL_FILE),
        ("pcp", trials.CURVE_FILE),
        ("pcp", authors.WEIGHTS_FILE),
        ("pcp", import_pcp.RELEASE_CONFIG_FILE),
        ("dataset", collect.DATASET_FILE),
        ("dti", MODEL_FILE),
        ("dti", MODEL_CONFIG_FILE),
        ("dti", train_dti.CURVES_FILE),
        ("dti", train_dti.LATENT_FILE),
        ("dti", train_dti.DRIVE_LATENTS_FILE),
        ("residual", trpo_model.MODEL_FILE),
        ("residual", trials.CURVE_FILE),
        ("eval", evaluate.ROLLOUTS_FILE),
        ("eval", evaluate.TRAJECTORIES_FILE),
        ("drive", recording.STEPS_FILE),
        ("drive", recording.RING_FILE),
        ("drive", recording.SIMULATED_FILE),
    ],
)
def test_a_stages_files_are_its_kinds(kind, file):
    assert file in kinds.KINDS[kind].files


def test_what_is_not_computed_is_not_rebuilt():
    assert not kinds.KINDS["report"].rebuilt and not kinds.KINDS["drive"].rebuilt
    assert kinds.computed() == ("pcp", "dataset", "dti", "residual", "eval")


@pytest.mark.parametrize(
    ("kind", "good", "bad"),
    [
        ("pcp", "pcp-d20-authors-0123456789ab", "pcp-20-0123456789ab"),
        ("residual", "tarp-d50-0123456789ab", "osl-d50-0123456789ab"),
        ("drive", "drive-pcp-d20-0123456789ab", "drive-vrp-d20-0123456789ab"),
        ("dti", "dti-0123456789ab", "dti-d20-0123456789ab"),
    ],
)
def test_the_id_patterns_come_from_the_declaration(kind, good, bad):
    assert manifest_rules.is_artifact_id(kind, good)
    assert not manifest_rules.is_artifact_id(kind, bad)
