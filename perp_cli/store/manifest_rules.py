"""What a manifest may say beyond its JSON shape: a store from elsewhere is data to check.

A store can come from a colleague, a cluster or a download, and ``verify`` only proves that
the files match the manifest, not who wrote either. So every manifest read is held to what
perp itself writes, before any stage trusts it:

- an id is ``<prefix>-<12 hex>`` with its kind's prefix (``ID_PATTERNS``): it names one
  directory inside its kind's folder, never a path (``../../tmp/x``);
- a file path is relative, in POSIX form, without ``.`` or ``..`` parts; where a file is
  opened it must also resolve inside its artifact's directory (``inside``), so a link out
  of the store is refused too;
- the config is parsed by the pydantic models the CLI resolves configs with
  (``perp_cli.config``), strictly (a string is never a number, a bool never an int), so a
  wrong value is one sentence naming the artifact and the key, not a traceback mid-stage.

This module must stay import-light (no torch, no libsumo): the store reads it on every open.
"""

from __future__ import annotations

import re
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError

from perp_cli import config
from perp_cli.config import ScenarioConfig, canonical_json
from perp_cli.errors import ArtifactValueError
from perp_cli.names import DRIVER_MODELS, POLICIES, VARIANTS
from perp_cli.store.kinds import HEX_PATTERN, KINDS, check_covers

#: Every artifact's manifest (``perp_cli.store.manifest`` re-exports it).
MANIFEST = "manifest.json"

# --------------------------------------------------------------------------- ids

#: The ids perp writes, per kind: its prefix (``perp_cli.store.kinds``), then 12 hex.
ID_PATTERNS: dict[str, re.Pattern[str]] = {
    name: re.compile(f"{spec.prefix_pattern}-{HEX_PATTERN}") for name, spec in KINDS.items()
}
#: What a user may type for an id or the start of one: the characters ids are made of.
_ID_PREFIX = re.compile(r"[a-z0-9][a-z0-9-]*")
_SHAPE = "ids look like pcp-d20-4a9fe3972c4f"


def is_artifact_id(kind: str, text: object) -> bool:
    pattern = ID_PATTERNS.get(kind)
    return isinstance(text, str) and pattern is not None and pattern.fullmatch(text) is not None


def check_id(kind: str, text: str, where: str | None = None) -> None:
    """Nothing if ``text`` is an id perp writes for ``kind``; else one sentence (naming
    ``where`` it was found), before any path is made of it."""
    if not is_artifact_id(kind, text):
        found = f"{where}: " if where else ""
        raise ArtifactValueError(
            f"{found}{text!r} is not a {kind} artifact id perp writes ({_SHAPE}), so perp "
            "reads nothing by that name: get the store again, or leave that artifact out."
        )


def is_any_artifact_id(text: str) -> bool:
    return any(is_artifact_id(kind, text) for kind in ID_PATTERNS)


def is_id_prefix(text: str) -> bool:
    """Whether ``text`` can be the start of an id (what ``perp artifacts show`` takes)."""
    return _ID_PREFIX.fullmatch(text) is not None


def id_prefix_error(text: str) -> str:
    return f"{text!r} is not an artifact id or the start of one ({_SHAPE})."


# --------------------------------------------------------------------------- file paths


def file_path_problem(path: str) -> str | None:
    """Why ``path`` cannot be a file of an artifact (None if it can): perp lists each file
    relative to the artifact's directory, in POSIX form, and never its manifest."""
    if not path or "\x00" in path or "\\" in path:
        return "is not a relative POSIX path"
    pure = PurePosixPath(path)
    if pure.is_absolute() or re.match(r"[A-Za-z]:", path):
        return "is absolute"
    parts = path.split("/")
    if any(part in ("", ".", "..") for part in parts):
        return "leaves or re-enters its directory ('..', '.' or an empty part)"
    if parts == [MANIFEST]:
        return "is the manifest itself"
    return None


def inside(directory: Path, path: Path) -> bool:
    """Whether ``path`` resolves (links followed) inside ``directory``."""
    try:
        return path.resolve().is_relative_to(directory.resolve())
    except (OSError, RuntimeError):  # a loop of links
        return False


# --------------------------------------------------------------------------- configs


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


Delta = Annotated[int, Field(ge=1)]
Seed = Annotated[int, Field(ge=0, lt=2**31)]
EvalId = Annotated[str, StringConstraints(pattern=f"^{ID_PATTERNS['eval'].pattern}$")]
DriveId = Annotated[str, StringConstraints(pattern=f"^{ID_PATTERNS['drive'].pattern}$")]


class _Computed(_Strict):
    """What every computed artifact's config may also hold: portable mode's tag
    (``perp_cli.config.portable.tag``), present only when the artifact was computed pinned, and the
    ``[driver]`` keys its driver model reads, present only away from their defaults
    (``config.driver_parameters``)."""

    runtime: config.RuntimeConfig | None = None
    portable_level: str | None = None
    driver: config.DriverConfig | None = None


class TrainedPCPConfig(_Computed):
    delta: Delta
    seed: Seed
    scenario: ScenarioConfig
    pcp: config.PCPConfig
    #: ``training_code``: present only when the PCP trained on the twin or the fast update.
    twin_code: int | None = None
    fast_trpo_code: int | None = None


class ImportedPCPConfig(_Strict):
    delta: Delta
    source: Literal["authors"]


class DatasetArtifactConfig(_Computed):
    delta: Delta
    seed: Seed
    scenario: ScenarioConfig
    collect: config.CollectConfig


class DTIArtifactConfig(_Computed):
    seed: Seed
    dti: config.DTIConfig


class ResidualArtifactConfig(_Computed):
    delta: Delta
    variant: Literal[VARIANTS]
    seed: Seed
    scenario: ScenarioConfig
    residual: config.ResidualConfig
    twin_code: int | None = None
    fast_trpo_code: int | None = None


class EvalArtifactConfig(_Computed):
    delta: Delta
    #: Absent when ``eval.seed`` is set: the episodes then follow it alone.
    seed: Seed | None = None
    policies: tuple[Literal[POLICIES], ...] = Field(min_length=1)
    scenario: ScenarioConfig
    eval: config.EvalConfig
    fs: config.FollowerStopperConfig | None = None
    pi: config.PISaturationConfig | None = None
    #: Present only with several advised cars (``pipeline.eval_config``).
    advised_eval_code: int | None = None
    #: Present only on a ring of several lanes, trained on or judged on.
    lanes_eval_code: int | None = None


class ReportArtifactConfig(_Strict):
    evals: tuple[EvalId, ...]
    compare_paper: bool
    bootstrap_resamples: int = Field(ge=1)
    confidence: float = Field(gt=0, lt=1)
    seed: Seed
    #: Present only in a report of drives (``perp report --drive``); its ``evals`` are then ().
    drives: tuple[DriveId, ...] | None = None


class DriveArtifactConfig(_Computed):
    """What a drive was (``perp_cli.drive``, design §12): the advice, the episode and the
    page, and when it began; ``nonce`` makes every drive's id its own. ``driver`` (from
    ``_Computed``): the simulated driver's ``[driver]`` keys, where away from their defaults."""

    policy: Literal["none", "osl", "pcp", "perp"]
    #: The hold length of a PCP's or a PeRP's advice; None for none and osl.
    delta: Delta | None = None
    seed: Seed
    episode_seed: Seed
    scenario: ScenarioConfig
    warmup_steps: int = Field(ge=0)
    duration_s: float = Field(gt=0)
    speed: float = Field(gt=0)
    command_rate: float = Field(gt=0)
    ring_stride: int = Field(ge=1)
    page_version: int = Field(ge=1)
    simulated_driver: Literal[DRIVER_MODELS]
    started_utc: str
    nonce: Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{32}$")]


class TuneArtifactConfig(_Strict):
    """A tune's search (space, trials, seed, judging) and its base PCP's id config."""

    tune: dict[str, Any]
    base: dict[str, Any]


_CONFIGS: dict[str, type[BaseModel]] = {
    "pcp": TrainedPCPConfig,
    "dataset": DatasetArtifactConfig,
    "dti": DTIArtifactConfig,
    "residual": ResidualArtifactConfig,
    "eval": EvalArtifactConfig,
    "report": ReportArtifactConfig,
    "drive": DriveArtifactConfig,
    "tune": TuneArtifactConfig,
}
check_covers("manifest_rules' config models", _CONFIGS)


def config_model(kind: str, config: dict[str, Any]) -> type[BaseModel]:
    """The model an artifact's config is parsed with (an imported PCP records only its δ)."""
    if kind == "pcp" and config.get("source") == "authors":
        return ImportedPCPConfig
    return _CONFIGS[kind]


def parse_config(kind: str, artifact_id: str, config: dict[str, Any]) -> BaseModel:
    """The manifest's config parsed strictly; one sentence naming the artifact and the key
    of the first wrong value."""
    try:
        # Through JSON, as it was read: strict JSON parsing takes a list for a tuple but
        # never "20" for 20.
        # strict here, not only in _Strict: the CLI's models are lax on their own (--set
        # parses "5" from text), and the flag reaches every nested model.
        model = config_model(kind, config)
        return model.model_validate_json(canonical_json(config), strict=True)
    except ValidationError as exc:
        first = exc.errors()[0]
        key = ".".join(str(part) for part in first["loc"]) or "(top level)"
        if first["type"] == "missing":
            what = "is missing"
        elif first["type"] == "extra_forbidden":
            what = "is not a key of its kind"
        else:
            shown = repr(first.get("input"))
            shown = shown if len(shown) <= 40 else shown[:37] + "..."
            what = f"is {shown}: {first['msg'][0].lower()}{first['msg'][1:]}"
        raise ArtifactValueError(
            f"{kind} artifact {artifact_id}: config key '{key}' in its {MANIFEST} {what}; "
            "perp never writes such a manifest: rebuild the artifact with --force, or get the "
            "store again."
        ) from None
