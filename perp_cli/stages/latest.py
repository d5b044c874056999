"""Which evals a report covers, and what ``perp report --latest`` says beside them.

The evals are the ids given or ``--latest`` (this config's newest per δ), and never evals of
different configs pooled in one table unless ``--mixed`` (``select_evals``). "Run `perp
eval` first" is the wrong advice where the store holds evals of other configs: the shipped
stores were built under their own ``config.toml``, a quick run under ``--quick``. So when
``--latest`` finds nothing, the reason names the flags that would find evals (this config
with ``--quick``; each shipped store's ``config.toml``), checked by recomputing the ids
those configs give, or else what the nearest eval's config differs in. Where it found
evals, an eval made after the one it took at a δ, under other settings (``--rollouts 30``,
another seed), is named with the flags or the id that select it: "latest" means this
config's newest, which may not be the newest the user made. Reads manifests only; never
builds.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
from pathlib import Path

from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import Run
from perp_cli.stages import evaluate
from perp_cli.store import Artifact


def select_evals(run: Run, eval_ids: list[str], latest: bool, mixed: bool) -> list[Artifact]:
    """The evals a report covers: the ids given, or ``--latest`` (this config's newest per δ).

    Evals that differ in anything but their hold length and policies (another seed, scale,
    scenario, or policies trained under another config) are refused unless ``mixed``: one
    table must not pool them without saying so.
    """
    if eval_ids:
        evals = [run.store.get(i) for i in eval_ids]
        wrong = [a.id for a in evals if a.kind != "eval"]
        if wrong:
            raise UserError(f"{', '.join(wrong)} is not an eval artifact: pass eval ids.")
    elif latest:
        evals = evaluate.latest(run)
        if not evals:
            raise UserError(no_latest_reason(run))
        for line in passed_over(run, evals):
            run.log(line)
    else:
        raise UserError("say which evals to report: pass eval ids or --latest.")
    if not mixed:
        _refuse_mixed(run, evals)
    return evals


def _provenance(run: Run, evaluation: Artifact) -> dict:
    """What must agree between the evals of one table: the eval's config less its hold length
    and policies, and the configs of the policies it evaluated less their hold length."""
    config = without_advised(
        {k: v for k, v in evaluation.config.items() if k not in ("delta", "policies")}
    )
    inputs = {}
    for record in evaluation.manifest.inputs:
        if run.store.exists(record.kind, record.id):
            upstream = run.store.open(record.kind, record.id, verify=False).config
            name = upstream.get("variant", record.kind)
            inputs[name] = without_advised({k: v for k, v in upstream.items() if k != "delta"})
    return {"eval": config, "inputs": inputs}


def _refuse_mixed(run: Run, evals: list[Artifact]) -> None:
    cells = [(int(a.config["delta"]), advised_of(a.config)) for a in evals]
    repeated = sorted({cell for cell in cells if cells.count(cell) > 1})
    if repeated:
        same = [a.id for a, cell in zip(evals, cells, strict=True) if cell == repeated[0]]
        raise UserError(
            f"evals {', '.join(same)} are all at δ = {repeated[0][0]}: one table column would "
            "pool them; report them separately, or pass --mixed to pool them anyway."
        )
    if len({k for _, k in cells}) > 1 and len({d for d, _ in cells}) > 1:
        raise UserError(
            "evals of several advised-car counts make a penetration report at one hold "
            f"length; these are at δ = {', '.join(str(d) for d in sorted({d for d, _ in cells}))}: "
            "report one δ at a time."
        )
    first = _provenance(run, evals[0])
    for other in evals[1:]:
        theirs = _provenance(run, other)
        # A policy only one of the two evaluated is a row of its own, not a pooled cell:
        # only the inputs both evaluated must agree.
        shared = set(first["inputs"]) & set(theirs["inputs"])
        difference = first_difference(
            {"eval": first["eval"], "inputs": {k: first["inputs"][k] for k in shared}},
            {"eval": theirs["eval"], "inputs": {k: theirs["inputs"][k] for k in shared}},
        )
        if difference:
            raise UserError(
                f"evals {evals[0].id} and {other.id} were made under different configs "
                f"({difference}): report them separately, or pass --mixed to put them in one "
                "table anyway."
            )


def no_latest_reason(run: Run) -> str:
    """Why ``--latest`` found nothing, and what would find something."""
    from perp_cli.store.reader import missing_store

    others = run.store.manifests("eval")
    where = f"no eval of this config in {run.store.root}"
    if not run.store.root.exists():
        # The evals found are the shipped stores': say first that the user's is not there.
        where = f"{missing_store(run.store.root)}; the shipped stores hold no eval of this config"
    if not others:
        return f"{where}: run `perp eval` first."
    found = [
        f"{flag} to find {len(evals)} (δ = {', '.join(str(d) for d in sorted(evals))})"
        for flag, evals in _matching_flags(run)
    ]
    listed = "`perp artifacts list --kind eval` lists them"
    if found:
        return (
            f"{where} ({len(others)} eval(s) of other configs are there): "
            f"{'; or '.join(found)}. Eval ids work too: {listed}."
        )
    return (
        f"{where}: the {len(others)} eval(s) there were made under other configs ("
        f"{_nearest_difference(run, others)}): pass their ids ({listed}), or the --config "
        "and --set they were made with."
    )


def _matching_flags(run: Run) -> list[tuple[str, dict[int, str]]]:
    """(the flag to add, {δ: eval id}) for each nearby config whose evals the store holds:
    this config with ``--quick``, and each shipped store's own ``config.toml``."""
    from perp_cli.config import PerpConfig, read_toml, resolve_config
    from perp_cli.config.text import merge
    from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, QUICK_CONFIG, shipped_stores

    candidates = []
    if QUICK_CONFIG.is_file():
        # --quick puts quick.toml under the user's files and --set: the defaults, then
        # quick.toml, then every setting where this config differs from the defaults. (With
        # --quick given already, that is this config itself, and it suggests nothing.)
        defaults = resolve_config().model_dump()
        tree = resolve_config().model_dump()
        merge(tree, read_toml(QUICK_CONFIG))
        _overlay(tree, run.cfg.model_dump(), defaults)
        candidates.append(("add --quick", lambda: PerpConfig.model_validate(tree)))
    stores = {*shipped_stores(), *(EXPERIMENTS_DIR / "results").glob("*")}
    for path in sorted(store / "config.toml" for store in stores):
        if path.is_file():
            shown = _shown_path(path)
            candidates.append((f"use --config {shown}", lambda path=path: resolve_config([path])))
    matches = []
    for flag, make in candidates:
        try:
            cfg = make()
        except Exception:  # a config that no longer validates suggests nothing
            continue
        if cfg == run.cfg:
            continue
        evals = evaluate.latest(dataclasses.replace(run, cfg=cfg))
        if evals:
            matches.append((flag, {int(a.config["delta"]): a.id for a in evals}))
    return matches


#: The passed-over evals named per δ: the newest few say what there is; the store's list
#: (`perp artifacts list --kind eval`) has the rest.
PASSED_OVER_SHOWN = 3


def passed_over(run: Run, taken: list) -> list[str]:
    """A line per δ where evals were made after the one ``--latest`` took (``taken``) under
    other settings: each named by id, what it differs in and the flags that select it."""
    by_delta = {int(a.config["delta"]): a for a in taken}
    newer: dict[int, list] = {}
    for manifest in run.store.manifests("eval"):
        delta = int(manifest.config["delta"])
        mine = by_delta.get(delta)
        if mine is not None and manifest.id != mine.id:
            if manifest.created_utc > mine.manifest.created_utc:
                newer.setdefault(delta, []).append(manifest)
    lines = []
    for delta, manifests in sorted(newer.items()):
        named = [_selected_by(run, m) for m in reversed(manifests[-PASSED_OVER_SHOWN:])]
        more = len(manifests) - len(named)
        lines.append(
            f"--latest took {by_delta[delta].id} at δ = {delta}, this config's newest; passed "
            f"over {len(manifests)} newer eval(s) of other settings: {'; '.join(named)}"
            + (f"; and {more} more (`perp artifacts list --kind eval`)" if more else "")
            + "."
        )
    return lines


def _selected_by(run: Run, manifest) -> str:
    """An eval, what it differs in from this config and how to select it: the flags that
    give its config where every difference is a setting, and always its id."""
    from perp_cli.config import PerpConfig

    theirs = manifest.config
    ours = evaluate.eval_config(run, int(theirs["delta"]), theirs["policies"])
    changed = _changed(theirs, ours)
    if not changed:
        return f"{manifest.id} (policies trained under other settings: pass its id)"
    shown = "; ".join(_differences(theirs, ours))
    flags = []
    for key, there, _ in changed:
        section, _, name = key.partition(".")
        if key == "seed" and isinstance(there, int):
            flags.append(f"--seed {there}")
        elif section in PerpConfig.model_fields and name and "." not in name:
            flags.append(f"--set {shlex.quote(f'{key}={_set_value(there)}')}")
        else:  # not a setting (a code version in the id): only the id selects it
            flags = []
            break
    how = f"add {' '.join(flags)} or pass its id" if flags else "pass its id"
    return f"{manifest.id} ({shown}: {how})"


def _set_value(value) -> str:
    """A value as ``--set`` reads it back (``config_text.parse_value``)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    return value if isinstance(value, str) else json.dumps(value)


def _changed(theirs: dict, ours: dict, path: str = "") -> list[tuple[str, object, object]]:
    """Every dotted key where two configs differ, with both values (theirs, ours)."""
    found = []
    for key in sorted(set(theirs) | set(ours)):
        left, right = theirs.get(key), ours.get(key)
        where = f"{path}.{key}" if path else key
        if isinstance(left, dict) and isinstance(right, dict):
            found += _changed(left, right, where)
        elif left != right:
            found.append((where, left, right))
    return found


def _overlay(base: dict, ours: dict, defaults: dict) -> None:
    """Set in ``base`` every leaf where ``ours`` differs from ``defaults``."""
    for key, value in ours.items():
        default = defaults.get(key)
        if isinstance(value, dict) and isinstance(default, dict):
            _overlay(base.setdefault(key, {}), value, default)
        elif value != default:
            base[key] = value


def _shown_path(path: Path) -> str:
    """``path`` relative to the working directory where it is below it, else absolute."""
    relative = os.path.relpath(path, Path.cwd())
    return str(path) if relative.startswith("..") else relative


def _nearest_difference(run: Run, manifests: list) -> str:
    """What the eval whose config differs least from the one this config gives differs in."""
    best: list[str] | None = None
    for manifest in manifests:
        theirs = manifest.config
        ours = evaluate.eval_config(run, int(theirs["delta"]), theirs["policies"])
        found = _differences(theirs, ours)
        if best is None or len(found) < len(best):
            best = found
    if not best:
        return "the nearest has these eval settings, but policies trained under other settings"
    shown = "; ".join(best[:3]) + ("; …" if len(best) > 3 else "")
    return f"the nearest differs in {shown}"


def _differences(theirs: dict, ours: dict) -> list[str]:
    """Every dotted key where two configs differ: "eval.rollouts = 50 there, 100 here"."""
    changed = _changed(theirs, ours)
    return [f"{key} = {there!r} there, {here!r} here" for key, there, here in changed]


def first_difference(a: dict, b: dict, path: str = "") -> str:
    """The first key (dotted) where two configs differ, with both values."""
    for key in sorted(set(a) | set(b)):
        left, right = a.get(key), b.get(key)
        if left != right:
            where = f"{path}.{key}" if path else key
            if isinstance(left, dict) and isinstance(right, dict):
                return first_difference(left, right, where)
            return f"{where}: {left!r} vs {right!r}"
    return ""


def advised_of(config: dict) -> int:
    """The advised cars an artifact's config ran (``scenario.advised``, in it only away
    from 1)."""
    return int((config.get("scenario") or {}).get("advised", 1))


def without_advised(config: dict) -> dict:
    """``config`` less ``scenario.advised``: evals of several counts make one penetration
    report, all else must agree."""
    if "advised" not in (config.get("scenario") or {}):
        return config
    scenario = {k: v for k, v in config["scenario"].items() if k != "advised"}
    return {**config, "scenario": scenario}
