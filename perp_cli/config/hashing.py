"""What of a config an artifact id hashes: the marker each config key declares, and the one
function that reads the markers (design §8.2).

A key says how it enters the id where it is declared, in ``perp_cli.config``:

- ``Hashed[T]``: at every value. The keys the first shipped artifacts were made with.
- ``NotHashed[T]``: never. How a stage runs, not what it makes (``checkpoint_every``, the
  eval's ``jobs``, the report's bootstrap settings).
- ``Annotated[T, HashedWith(key, value)]``: at every value, but only while another key of its
  section has that value (``twin_rings`` changes nothing unless ``backend = "twin"``).
- no marker, or ``HashedUnlessDefault[T]``: only when it differs from its default. Every key
  added after artifacts were shipped: a config that leaves it alone made those artifacts,
  and keeps their ids. Being the rule for a key without a marker, a new key can never
  change a shipped id by being forgotten.

This module imports no other perp module: the config imports the markers from it.
"""

from __future__ import annotations

import enum
import hashlib
import json
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel
from pydantic.fields import FieldInfo


class Hashing(enum.Enum):
    """How a config key enters an artifact id (the module docstring)."""

    ALWAYS = "always"
    UNLESS_DEFAULT = "unless default"
    NEVER = "never"


@dataclass(frozen=True)
class HashedWith:
    """Hashed at every value, only while ``key`` of the same section is ``value``."""

    key: str
    value: Any


T = TypeVar("T")
Hashed = Annotated[T, Hashing.ALWAYS]
NotHashed = Annotated[T, Hashing.NEVER]
HashedUnlessDefault = Annotated[T, Hashing.UNLESS_DEFAULT]


def canonical_json(data: Any) -> str:
    """Sorted keys, no whitespace: the form every hash in perp is taken over."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def sha256_of(data: Any) -> str:
    return hashlib.sha256(canonical_json(data).encode()).hexdigest()


def hashing_of(info: FieldInfo) -> Hashing | HashedWith:
    """A key's marker; ``UNLESS_DEFAULT`` for a key without one."""
    marks = [m for m in info.metadata if isinstance(m, Hashing | HashedWith)]
    if len(marks) > 1:
        raise TypeError(f"a config key has {len(marks)} hashing markers: {marks}")
    return marks[0] if marks else Hashing.UNLESS_DEFAULT


def hashed_section(section: BaseModel) -> dict[str, Any]:
    """The keys of one config section that its artifact's id hashes, as plain JSON data."""
    dumped = section.model_dump(mode="json")
    fields = type(section).model_fields
    defaults = type(section)().model_dump(mode="json")

    def hashed(key: str) -> bool:
        rule = hashing_of(fields[key])
        if isinstance(rule, HashedWith):
            return dumped.get(rule.key) == rule.value
        if rule is Hashing.UNLESS_DEFAULT:
            return dumped[key] != defaults[key]
        return rule is Hashing.ALWAYS

    return {key: value for key, value in dumped.items() if hashed(key)}


def stage_config(cfg: BaseModel, *sections: str) -> dict[str, Any]:
    """The parts of the config a stage depends on, as plain JSON data for its artifact id.

    A stage hashes only what changes its output, so that (say) a new eval rollout count
    does not retrain the PCP; within a section, each key as its marker says.
    """
    picked = {}
    for name in sections:
        value = getattr(cfg, name)
        picked[name] = (
            hashed_section(value)
            if isinstance(value, BaseModel)
            else cfg.model_dump(mode="json")[name]
        )
    return picked
