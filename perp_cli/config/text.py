"""A config as text: the layers it is resolved from (TOML files, ``--set key=value``) as plain
nested dicts merged in order, the sentence for a key the models refuse, and the rows
``perp config show`` prints. ``perp_cli.config.resolve_config`` validates the tree after
each layer; nothing here knows a key by name.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import tomllib
from pydantic import BaseModel, ValidationError

from perp_cli.errors import UserError


def parse_value(raw: str) -> Any:
    """A ``--set`` value as TOML would read it (``5``, ``1e-4``, ``"x"``, ``true``, ``[1,2]``).

    Anything TOML cannot read as a value is taken as a bare string, so
    ``--set pcp.driver=trait`` works without quotes. ``none`` or ``null`` is None, which
    TOML cannot spell: it unsets an optional value (``scenario.perturbation_step=none``).
    """
    if raw.strip().lower() in ("none", "null"):
        return None
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def set_dotted(tree: dict[str, Any], dotted: str, value: Any, source: str) -> None:
    parts = dotted.split(".")
    if not all(parts):
        raise UserError(f"{source}: '{dotted}' is not a dotted key such as pcp.iterations.")
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise UserError(f"{source}: '{dotted}' goes below '{part}', which is a value.")
        node = child
    node[parts[-1]] = value


def read_toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise UserError(f"config file {path} does not exist: check the path given to --config.")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"config file {path} is not valid TOML: {exc}.") from None
    except UnicodeDecodeError:
        raise UserError(f"config file {path} is not UTF-8 text.") from None


def merge(base: dict[str, Any], layer: dict[str, Any]) -> None:
    for key, value in layer.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            merge(base[key], value)
        else:
            base[key] = value


def describe_error(exc: ValidationError, source: str, root: type[BaseModel]) -> str:
    """One sentence naming the key of a config tree that ``root`` refused, and where."""
    first = exc.errors()[0]
    key = ".".join(str(p) for p in first["loc"]) or "(top level)"
    if first["type"] == "extra_forbidden":
        known = _known_keys(root, first["loc"][:-1])
        return f"{source}: unknown config key '{key}' (known here: {', '.join(known)})."
    return f"{source}: config key '{key}': {first['msg']} (got {first.get('input')!r})."


def _known_keys(root: type[BaseModel], loc: tuple) -> list[str]:
    model = root
    for part in loc:
        field = model.model_fields.get(str(part))
        if field is None or not isinstance(field.annotation, type):
            break
        if issubclass(field.annotation, BaseModel):
            model = field.annotation
    return sorted(model.model_fields)


def describe(cfg: BaseModel) -> list[tuple[str, Any, str]]:
    """``(dotted key, value, description)`` for every setting, in the models' order: what
    ``perp config show`` prints and ``--set`` takes."""
    rows: list[tuple[str, Any, str]] = []

    def walk(model: BaseModel, prefix: str) -> None:
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            if isinstance(value, BaseModel):
                walk(value, f"{prefix}{name}.")
            else:
                shown = json.dumps(value if not isinstance(value, tuple) else list(value))
                rows.append((f"{prefix}{name}", shown, info.description or ""))

    walk(cfg, "")
    return rows
