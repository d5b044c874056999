"""Config resolution: defaults ← TOML files ← --set, and one clear sentence for bad input."""

from __future__ import annotations

import pytest

from perp_cli.config import PerpConfig, canonical_json, resolve_config, sha256_of, stage_config
from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR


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


# --------------------------------------------------------------------------- hashing markers


def _with_section(section_model):
    """A root config with one section of ``section_model``, as stage_config reads one."""
    from pydantic import create_model

    return create_model("Root", section=(section_model, section_model()))


def test_a_new_key_without_a_marker_is_hashed_only_away_from_its_default():
    """The rule that keeps every shipped id: a key added to a section after its artifacts
    were made, marked or not, leaves the hash of a config that does not set it unchanged."""
    from pydantic import Field

    from perp_cli.config import PCPConfig

    class Extended(PCPConfig):
        headway_noise: float = Field(0.0, description="a key added later, no marker")

    root = _with_section(Extended)
    assert stage_config(root(), "section") == {"section": stage_config(PerpConfig(), "pcp")["pcp"]}
    changed = root(section=Extended(headway_noise=0.5))
    assert stage_config(changed, "section")["section"]["headway_noise"] == 0.5


def test_each_marker_says_how_its_key_enters_the_id():
    from typing import Annotated

    from pydantic import Field

    from perp_cli.config import _Model
    from perp_cli.config.hashing import Hashed, HashedWith, NotHashed

    class Section(_Model):
        always: Hashed[int] = Field(1)
        never: NotHashed[int] = Field(1)
        mode: Hashed[str] = Field("a")
        with_b: Annotated[int, HashedWith("mode", "b")] = Field(1)

    root = _with_section(Section)
    assert stage_config(root(), "section") == {"section": {"always": 1, "mode": "a"}}
    set_all = root(section=Section(always=2, never=2, mode="b", with_b=2))
    assert stage_config(set_all, "section") == {"section": {"always": 2, "mode": "b", "with_b": 2}}

    class Twice(_Model):
        both: Hashed[NotHashed[int]] = Field(1)

    with pytest.raises(TypeError, match="2 hashing markers"):
        stage_config(_with_section(Twice)(), "section")


def test_the_keys_each_section_hashes_at_its_defaults():
    """What the markers add up to (design §8.2): a marker changed by mistake shows here, and
    in tests/stages/test_shipped_configs.py as changed ids."""
    cfg = PerpConfig()
    hashed = {name: set(stage_config(cfg, name)[name]) for name in ("pcp", "residual", "eval")}
    trpo = {"iterations", "warmup_steps", "horizon", "gamma", "learning_rate", "net_arch"}
    trpo |= {"activation", "n_envs", "target_kl"}
    assert hashed["pcp"] == trpo | {"driver", "trials", "trial_rollouts", "source"}
    assert hashed["residual"] == trpo | {"residual_bound", "reward", "pcp_action"}
    assert hashed["eval"] == {
        "rollouts", "warmup_steps", "horizon", "trajectory_rollout", "trajectory_stride"
    }  # fmt: skip
    # Every scenario key but advised and the lanes' keys, added after the shipped stores
    # (hashed once set).
    later = {"advised", "lanes", "advised_lane_change"}
    later |= {"lc_strategic", "lc_cooperative", "lc_speed_gain", "lc_keep_right"}
    scenario_keys = set(type(cfg.scenario).model_fields) - later
    assert set(stage_config(cfg, "scenario")["scenario"]) == scenario_keys
    four = resolve_config([], ["scenario.advised=4"])
    assert stage_config(four, "scenario")["scenario"]["advised"] == 4
    two = resolve_config([], ["scenario.lanes=2", "scenario.lc_keep_right=0.5"])
    assert {"lanes", "lc_keep_right"} <= set(stage_config(two, "scenario")["scenario"])
    judged = resolve_config([], ["eval.scenario.lanes=2"])
    assert stage_config(judged, "eval")["eval"]["scenario"] == {"lanes": 2}
    twin = resolve_config([], ["pcp.backend=twin", "residual.update=fast", "eval.seed=3"])
    assert {"backend", "twin_rings"} <= set(stage_config(twin, "pcp")["pcp"])
    assert "update" in stage_config(twin, "residual")["residual"]
    assert stage_config(twin, "eval")["eval"]["seed"] == 3
    assert "twin_rings" not in stage_config(twin, "residual")["residual"]


def test_episode_lengths_are_declared_once():
    from perp_cli.config import EPISODE_HORIZON, EPISODE_WARMUP_STEPS, PCPConfig
    from perp_cli.sim.options import EnvOptions

    declared = PCPConfig.model_fields
    cfg = PerpConfig()
    for model in (cfg.collect, cfg.residual, cfg.eval, EnvOptions()):
        fields = type(model).model_fields
        for key in ("warmup_steps", "horizon"):
            assert fields[key].description == declared[key].description
            assert fields[key].metadata == declared[key].metadata
    env = EnvOptions()
    assert (env.warmup_steps, env.horizon) == (EPISODE_WARMUP_STEPS, EPISODE_HORIZON)
    assert (cfg.eval.warmup_steps, cfg.eval.horizon) == (env.warmup_steps, env.horizon)
    assert (cfg.residual.warmup_steps, cfg.residual.horizon) == (env.warmup_steps, env.horizon)
