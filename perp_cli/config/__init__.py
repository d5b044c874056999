"""The one experiment config: pydantic models whose defaults are the paper's values.

Resolution order is defaults ← TOML file ← ``--set key=value``. Every model forbids
unknown keys so that a typo is an error, never a silently ignored setting. Each key says
how it enters an artifact id in its own type (``perp_cli.config.hashing``): ``Hashed[T]`` at every
value, ``NotHashed[T]`` never, unmarked only away from its default. A new key is added to
its section (in ``scenario`` or ``stages``) with a description, and unmarked it changes no
id already made. This package must stay import-light (no torch, no libsumo). The sections
are in ``scenario`` (the ring and its drivers, with the types the sections share) and
``stages``; every name is re-exported here, and callers import from ``perp_cli.config``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError, field_validator

from perp_cli.config.hashing import canonical_json as canonical_json  # re-exported: where callers
from perp_cli.config.hashing import sha256_of as sha256_of  # have always found them
from perp_cli.config.hashing import stage_config as stage_config
from perp_cli.config.scenario import (
    DRIVER_PARAMETERS,
    EPISODE_HORIZON,
    EPISODE_WARMUP_STEPS,
    PAPER_DELTAS,
    TRAITS,
    DriverConfig,
    Horizon,
    Iterations,
    PCPAction,
    ScenarioConfig,
    WarmupSteps,
    _Model,
    judged_scenario,
)
from perp_cli.config.stages import (
    CollectConfig,
    DTIConfig,
    EvalConfig,
    FollowerStopperConfig,
    PCPConfig,
    PISaturationConfig,
    ResidualConfig,
    RuntimeConfig,
    TRPOConfig,
)
from perp_cli.config.text import describe_error, merge, parse_value, read_toml, set_dotted
from perp_cli.errors import UserError

__all__ = [
    "DRIVER_PARAMETERS", "EPISODE_HORIZON", "EPISODE_WARMUP_STEPS", "PAPER_DELTAS", "TRAITS",
    "CollectConfig", "DTIConfig", "DriverConfig", "EvalConfig", "FollowerStopperConfig",
    "Horizon", "Iterations", "PCPAction", "PCPConfig", "PISaturationConfig", "PerpConfig",
    "ResidualConfig", "RuntimeConfig", "ScenarioConfig", "TRPOConfig", "WarmupSteps",
    "canonical_json", "driver_parameters", "judged_scenario", "resolve_config", "sha256_of",
    "stage_config",
]  # fmt: skip


def driver_parameters(cfg: PerpConfig, driver: str) -> dict[str, float]:
    """What of ``[driver]`` an artifact driven by ``driver`` hashes: the keys that model reads,
    each only away from its default (so the paper's driver adds nothing to any id)."""
    defaults = DriverConfig()
    return {
        key: getattr(cfg.driver, key)
        for key in DRIVER_PARAMETERS[driver]
        if getattr(cfg.driver, key) != getattr(defaults, key)
    }


class PerpConfig(_Model):
    """Everything an experiment sets. ``seed`` is the one root seed: every stage derives its
    own seeds from it (``perp_cli.seeding``), so one number reproduces a run."""

    seed: int = Field(
        0, ge=0, description="root seed; every stage derives its seeds from it (below 2**31)"
    )
    scenario: ScenarioConfig = ScenarioConfig()
    driver: DriverConfig = DriverConfig()
    pcp: PCPConfig = PCPConfig()
    collect: CollectConfig = CollectConfig()
    dti: DTIConfig = DTIConfig()
    residual: ResidualConfig = ResidualConfig()
    eval: EvalConfig = EvalConfig()
    fs: FollowerStopperConfig = FollowerStopperConfig()
    pi: PISaturationConfig = PISaturationConfig()
    runtime: RuntimeConfig = RuntimeConfig()

    @field_validator("seed")
    @classmethod
    def _seed_fits_sumo(cls, seed: int) -> int:
        if seed >= 2**31:
            raise ValueError("seed must be below 2**31 (SUMO's --seed is a signed int)")
        return seed


# --------------------------------------------------------------------------- resolution


def resolve_config(
    files: list[Path] | tuple[Path, ...] = (),
    overrides: list[str] | tuple[str, ...] = (),
    seed: int | None = None,
) -> PerpConfig:
    """Defaults ← each file in order ← ``--set`` overrides ← ``--seed``."""
    tree: dict[str, Any] = {}
    for path in files:
        layer = read_toml(path)
        merge(tree, layer)
        _validate(tree, str(path))
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise UserError(f"--set {item!r}: expected key=value, e.g. --set pcp.iterations=5.")
        set_dotted(tree, key.strip(), parse_value(raw.strip()), f"--set {key.strip()}")
        _validate(tree, f"--set {key.strip()}")
    if seed is not None:
        tree["seed"] = seed
    return _validate(tree, "--seed")


def _validate(tree: dict[str, Any], source: str) -> PerpConfig:
    try:
        return PerpConfig.model_validate(tree)
    except ValidationError as exc:
        raise UserError(describe_error(exc, source, PerpConfig)) from None
