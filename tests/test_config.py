"""Config resolution: defaults ← TOML files ← --set, and one clear sentence for bad input."""

from __future__ import annotations

import pytest

from perp_cli.config import PerpConfig, canonical_json, resolve_config, sha256_of
from perp_cli.errors import UserError
from perp_cli.runtime import EXPERIMENTS_DIR


def test_defaults_are_the_papers():
    cfg = PerpConfig()
    assert cfg.scenario.circumference == 640.0 and cfg.scenario.num_vehicles == 40
    assert cfg.pcp.iterations == 1000 and cfg.pcp.warmup_steps == 1000 and cfg.pcp.horizon == 2000
    assert cfg.residual.iterations == 200 and cfg.residual.horizon == 4000
    assert cfg.dti.beta_kl == 1e-4 and cfg.dti.batch_size == 16
    assert cfg.eval.rollouts == 100


def test_file_then_set_then_seed_order(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text("seed = 3\n[pcp]\niterations = 7\nhorizon = 100\n")
    cfg = resolve_config([path], ["pcp.iterations=9", "pcp.driver=trait"], seed=None)
    assert cfg.pcp.iterations == 9 and cfg.pcp.horizon == 100 and cfg.pcp.driver == "trait"
    assert cfg.seed == 3
    assert resolve_config([path], [], seed=11).seed == 11


def test_presets_parse():
    paper = resolve_config([EXPERIMENTS_DIR / "paper.toml"])
    quick = resolve_config([EXPERIMENTS_DIR / "quick.toml"])
    # paper.toml spells out the defaults; the shipped store's ids depend on their matching.
    # Only the hold lengths differ: the defaults evaluate every δ in the store.
    assert paper.model_copy(update={"eval": PerpConfig().eval}) == PerpConfig()
    assert paper.eval.model_copy(update={"deltas": None}) == PerpConfig().eval
    assert quick.pcp.iterations < paper.pcp.iterations


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("no_such_key=1", "no_such_key"),
        ("pcp.no_such_key=1", "pcp.no_such_key"),
        ("pcp.iterations=abc", "pcp.iterations"),
        ("pcp.iterations=0", "pcp.iterations"),
        ("scenario.ego_safety=maybe", "scenario.ego_safety"),
        ("pcp", "pcp"),
    ],
)
def test_bad_override_is_one_sentence_naming_the_key(override, named):
    with pytest.raises(UserError) as info:
        resolve_config([], [override])
    message = str(info.value)
    assert named in message and "\n" not in message


def test_bad_files_name_the_file(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        resolve_config([tmp_path / "missing.toml"])
    broken = tmp_path / "broken.toml"
    broken.write_text("[pcp\niterations = 1\n")
    with pytest.raises(UserError, match=r"broken\.toml"):
        resolve_config([broken])
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[pcp]\nhorizn = 5\n")
    with pytest.raises(UserError, match=r"unknown.toml.*pcp\.horizn"):
        resolve_config([unknown])


def test_canonical_json_is_order_independent():
    assert canonical_json({"b": 1, "a": [1, 2]}) == canonical_json({"a": [1, 2], "b": 1})
    assert sha256_of({"b": 1, "a": 2}) == sha256_of({"a": 2, "b": 1})
    assert sha256_of({"a": 1}) != sha256_of({"a": 2})
