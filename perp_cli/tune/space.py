"""A tune file (``experiments/tune/*.toml``): the search space of ``perp tune`` and how its
trials are judged, read and checked before any work (design §4.8).

::

    [tune]
    name = "pcp-recipe"
    configs = ["../claims-config.toml", "../egos/human-gap.toml"]  # the base, as --config
    delta = 20              # the PCP's hold length
    trials = 30             # finished trials (complete or pruned) the study runs to
    seed = 0                # the sampler's; each trial's PCP trains from the base's seed
    rollouts = 10           # twin episodes that score a trial, on held-out episode seeds
    driver = "perfect"      # the driver those episodes are judged under
    prune_after = 5         # iterations before the median pruner may stop a trial
    prune_every = 50        # iterations between the scores the pruner reads
    prune_startup = 5       # complete trials before it may stop any

    [tune.space]            # config keys, as --set spells them
    "pcp.target_kl" = { low = 0.001, high = 0.05, log = true }
    "pcp.iterations" = { low = 100, high = 400, step = 100 }
    "pcp.reward" = { choices = ["speed", "fleet"] }
    "pcp.net_arch" = { choices = [[32, 32], [64, 64]] }

    [tune.quick]            # --quick: these keys win, at experiments/quick.toml's scale
    trials = 3

A range with integer bounds (and step) is an integer; ``log`` samples it on a log scale. A
choice may be any TOML value; Optuna sees its TOML text. Every key must be a config key and
every bound and choice a value the config accepts: one sentence otherwise, before anything
is trained or written.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomllib

from perp_cli.errors import UserError

#: What ``[tune]`` may hold besides ``space`` and ``quick``, with the defaults.
SETTINGS: dict[str, Any] = {
    "name": None,
    "configs": [],
    "delta": 20,
    "trials": 20,
    "seed": 0,
    "rollouts": 10,
    "driver": "perfect",
    "prune_after": 5,
    "prune_every": 50,
    "prune_startup": 5,
}


@dataclass(frozen=True)
class Parameter:
    """One config key's search range: ``low``..``high`` (``log``, ``step``) or ``choices``."""

    key: str
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: tuple[Any, ...] = ()

    @property
    def integer(self) -> bool:
        return all(isinstance(v, int) for v in (self.low, self.high, self.step or 1))

    def as_dict(self) -> dict[str, Any]:
        """What the tune's id hashes: the range exactly as written."""
        if self.choices:
            return {"choices": list(self.choices)}
        return {"low": self.low, "high": self.high, "log": self.log, "step": self.step}

    def suggest(self, trial) -> str:
        """The trial's value as ``--set`` text (a choice by its TOML form)."""
        if self.choices:
            texts = [toml_text(c) for c in self.choices]
            return trial.suggest_categorical(self.key, texts)
        if self.integer:
            value = trial.suggest_int(self.key, self.low, self.high, step=self.step or 1,
                                      log=self.log)  # fmt: skip
        else:
            value = trial.suggest_float(self.key, self.low, self.high, step=self.step,
                                        log=self.log)  # fmt: skip
        return toml_text(value)

    def extremes(self) -> list[str]:
        """The values to check against the config before any trial: both ends, or every
        choice."""
        return [toml_text(c) for c in self.choices] or [toml_text(self.low), toml_text(self.high)]


@dataclass(frozen=True)
class TuneSpec:
    path: Path
    name: str
    configs: tuple[Path, ...]
    delta: int
    trials: int
    seed: int
    rollouts: int
    driver: str
    prune_after: int
    prune_every: int
    prune_startup: int
    space: tuple[Parameter, ...]

    def hashed(self) -> dict[str, Any]:
        """The search's part of the tune's id: its space and how trials are run and judged."""
        return {
            "space": {p.key: p.as_dict() for p in self.space},
            "delta": self.delta,
            "trials": self.trials,
            "seed": self.seed,
            "rollouts": self.rollouts,
            "driver": self.driver,
            "prune_after": self.prune_after,
            "prune_every": self.prune_every,
            "prune_startup": self.prune_startup,
        }


def toml_text(value: Any) -> str:
    """A value as ``--set`` reads it back: TOML's form of a number, list or bool, a string
    quoted (JSON's form of these is TOML's too)."""
    return json.dumps(value)


def load(path: Path, quick: bool = False) -> TuneSpec:
    """The tune file at ``path`` (its ``[tune.quick]`` keys winning under ``quick``)."""
    where = f"tune file {path}"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(
            f"{where} does not exist: give a file like experiments/tune/quick.toml."
        ) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UserError(f"{where} is not readable TOML ({exc}): fix it and rerun.") from None
    tune = data.get("tune")
    if not isinstance(tune, dict) or set(data) != {"tune"}:
        raise UserError(f"{where} must hold one [tune] table (with [tune.space]), nothing else.")
    space = tune.get("space")
    if not isinstance(space, dict) or not space:
        raise UserError(f"{where}: [tune.space] must name at least one config key to search.")
    quick_keys = tune.get("quick", {})
    unknown = sorted(set(tune) - set(SETTINGS) - {"space", "quick"})
    unknown += sorted(f"quick.{k}" for k in set(quick_keys) - set(SETTINGS))
    if unknown:
        raise UserError(
            f"{where}: unknown [tune] key(s) {', '.join(unknown)}; known: "
            f"{', '.join(SETTINGS)}, space, quick."
        )
    settings = {**SETTINGS, **{k: v for k, v in tune.items() if k in SETTINGS}}
    if quick:
        settings.update(quick_keys)
    for key in ("delta", "trials", "rollouts", "prune_after", "prune_every", "prune_startup"):
        if not isinstance(settings[key], int) or settings[key] < 1:
            raise UserError(
                f"{where}: tune.{key} must be a whole number ≥ 1, got {settings[key]!r}."
            )
    base = path.resolve().parent
    spec = TuneSpec(
        path=path,
        name=str(settings["name"] or path.stem),
        configs=tuple(base / c for c in settings["configs"]),
        delta=settings["delta"],
        trials=settings["trials"],
        seed=int(settings["seed"]),
        rollouts=settings["rollouts"],
        driver=str(settings["driver"]),
        prune_after=settings["prune_after"],
        prune_every=settings["prune_every"],
        prune_startup=settings["prune_startup"],
        space=tuple(_parameter(where, key, value) for key, value in space.items()),
    )
    missing = [str(c) for c in spec.configs if not c.is_file()]
    if missing:
        raise UserError(f"{where}: tune.configs names no file at {', '.join(missing)}.")
    return spec


def _parameter(where: str, key: str, value: Any) -> Parameter:
    if not isinstance(value, dict):
        raise UserError(
            f"{where}: tune.space.{key} must be a table, {{ low = …, high = … }} or "
            "{ choices = [...] }."
        )
    extra = sorted(set(value) - {"low", "high", "log", "step", "choices"})
    if extra:
        raise UserError(f"{where}: tune.space.{key} has unknown field(s) {', '.join(extra)}.")
    if "choices" in value:
        choices = value["choices"]
        if set(value) != {"choices"} or not isinstance(choices, list) or not choices:
            raise UserError(f"{where}: tune.space.{key}: choices must be a non-empty list alone.")
        return Parameter(key, choices=tuple(choices))
    low, high = value.get("low"), value.get("high")
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (low, high))
    if not numbers:
        raise UserError(f"{where}: tune.space.{key} needs numbers low and high (or choices).")
    if low > high:
        raise UserError(
            f"{where}: tune.space.{key} has low {low} above high {high}: swap them or fix one."
        )
    log = bool(value.get("log", False))
    if log and low <= 0:
        raise UserError(f"{where}: tune.space.{key} is on a log scale, so low must be > 0.")
    step = value.get("step")
    if step is not None and (log or not isinstance(step, int | float) or step <= 0):
        raise UserError(f"{where}: tune.space.{key}: step must be a positive number, not with log.")
    return Parameter(key, low=low, high=high, log=log, step=step)
