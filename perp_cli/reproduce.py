"""``perp artifacts reproduce ID``: rebuild an artifact from its manifest and compare the bytes.

An id names a computation (its config, seed, code versions and inputs). Whether that
computation gives the same bytes elsewhere is a fact to measure, not to assume: this module
rebuilds the artifact in a scratch store and compares every data file with the original.

1. **The config.** A manifest keeps the config sections its stage hashes; its inputs'
   manifests keep theirs (a residual's PCP section lives in its PCP's manifest). Walking the
   inputs and merging their sections over perp's defaults gives a config under which the
   stage recomputes the very id; if it does not, the artifact cannot be rebuilt from what
   the store holds, and we say so instead of building something else.
2. **The rebuild.** The stage's own command runs in a fresh process (``python -m perp_cli``,
   ``--force`` into a scratch store) with the original store as a read-only layer, so its
   inputs are the original artifacts (``--inputs-too``: rebuilt as well, none taken from
   the store, and each rebuilt input is compared with the store's as the artifact is).
3. **The comparison.** Per data file: identical bytes, or for each model tensor and each
   Parquet column the largest absolute and relative difference; for an eval, per policy,
   the rebuilt − original paired difference of its metrics with a t interval over the
   rollouts. Wall-clock fields and TensorBoard logs are not data and are skipped.

The verdict is ``identical``, ``within float tolerance`` (every difference ≤ ``RTOL``
relative) or ``diverged``; the exit codes are ``EXIT_CODES``.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from perp_cli.config import PerpConfig, resolve_config
from perp_cli.errors import UserError
from perp_cli.store import Artifact, ArtifactStore

IDENTICAL, WITHIN, DIVERGED = "identical", "within float tolerance", "diverged"
EXIT_CODES = {IDENTICAL: 0, WITHIN: 3, DIVERGED: 4}
#: Relative difference below which a float is taken as the same number computed another way.
RTOL = 1e-6
#: Columns that measure the machine, not the result.
_WALL_COLUMNS = ("wall_seconds", "wall_time", "seconds")


@dataclass
class FileDiff:
    name: str
    verdict: str
    lines: list[str] = field(default_factory=list)


@dataclass
class Outcome:
    """``verdict`` is the worst of the artifact's files and (``--inputs-too``) of each
    rebuilt input's, in ``inputs``; ``unmatched`` names inputs with no original to compare."""

    artifact_id: str
    kind: str
    verdict: str
    files: list[FileDiff]
    rebuilt_in: Path | None = None
    inputs: list[Outcome] = field(default_factory=list)
    unmatched: list[str] = field(default_factory=list)

    def _files(self, role: str = "") -> list[str]:
        out = [f"{self.kind} {self.artifact_id}{role}:"]
        for diff in self.files:
            out.append(f"  {diff.name}: {diff.verdict}")
            out += [f"    {line}" for line in diff.lines]
        return out

    def report(self) -> str:
        out = []
        for upstream in self.inputs:  # in the order they were built
            out += upstream._files(" (an input, rebuilt)")
            out.append(f"  {upstream.artifact_id}: {upstream.verdict}")
        out += [f"{line} (not compared)" for line in self.unmatched]
        out += self._files()
        own = _worst([f.verdict for f in self.files])
        if self.inputs and own != self.verdict:
            out.append(f"  {self.artifact_id} itself: {own}")
        done = f" (with its {len(self.inputs)} rebuilt input(s))" if self.inputs else ""
        out.append(f"{self.artifact_id}{done}: {self.verdict}")
        return "\n".join(out)


# --------------------------------------------------------------------------- the config


def _sections(store: ArtifactStore, artifact: Artifact, seen: set[str]) -> dict[str, Any]:
    """The config sections of ``artifact`` and (first) of its inputs, recursively."""
    merged: dict[str, Any] = {}
    for record in artifact.manifest.inputs:
        if record.id in seen or not store.exists(record.kind, record.id):
            continue
        seen.add(record.id)
        upstream = store.open(record.kind, record.id, verify=False)
        merged.update(_sections(store, upstream, seen))
    for key, value in artifact.config.items():
        if isinstance(value, dict) and key in PerpConfig.model_fields:
            merged[key] = {**merged.get(key, {}), **value}
    return merged


def _render(value: Any) -> str:
    """A ``--set`` value (``perp_cli.config_text.parse_value`` reads it back)."""
    if value is None:
        return "none"
    return json.dumps(value)


def config_of(store: ArtifactStore, artifact: Artifact) -> tuple[PerpConfig, list[str]]:
    """The config the artifact was built under, and the ``--set`` items that give it."""
    sections = _sections(store, artifact, {artifact.id})
    sets = []
    for section, values in sorted(sections.items()):
        for key, value in sorted(values.items()):
            sets.append(f"{section}.{key}={_render(value)}")
    seed = artifact.manifest.seed
    return resolve_config([], sets, seed), sets


def stage_argv(artifact: Artifact) -> list[str]:
    """The ``perp`` command that builds an artifact of this kind with this config."""
    config = artifact.config
    kind = artifact.kind
    if kind == "pcp":
        if config.get("pcp", {}).get("source") == "authors":
            raise UserError(
                f"{artifact.id} is the authors' imported PCP, not a computation: there is "
                "nothing to rebuild (compare its source file with `perp import-pcp`)."
            )
        return ["train-pcp", "--delta", str(config["delta"])]
    if kind == "dataset":
        return ["collect", "--delta", str(config["delta"])]
    if kind == "dti":
        return ["train-dti"]
    if kind == "residual":
        return ["train-perp", "--delta", str(config["delta"]), "--variant", config["variant"]]
    if kind == "eval":
        policies = list(config["policies"])
        argv = ["eval", "--delta", str(config["delta"]), "--policy", policies[0]]
        return [*argv, "--baselines", ",".join(policies[1:])]
    raise UserError(
        f"{artifact.id} is a {kind}: a rendering of evals, not a computation; rerun "
        "`perp report` on its evals instead."
    )


def _expected_id(cfg: PerpConfig, store: ArtifactStore, artifact: Artifact) -> str:
    from perp_cli import pipeline
    from perp_cli.runtime import Run

    node = pipeline.node_of(artifact.kind, artifact.config)
    return pipeline.artifact_id(Run(cfg=cfg, store=store), node)


# --------------------------------------------------------------------------- the rebuild


def rebuild(
    store: ArtifactStore,
    artifact: Artifact,
    scratch: Path,
    inputs_too: bool = False,
    env: dict[str, str] | None = None,
    log: Callable[[str], None] = lambda line: None,
) -> Path:
    """Rebuild ``artifact`` into ``scratch``; the directory of the rebuilt copy."""
    command = stage_argv(artifact)  # first: a report or an import is refused here
    cfg, sets = config_of(store, artifact)
    expected = _expected_id(cfg, store, artifact)
    if expected != artifact.id:
        raise UserError(
            f"{artifact.id} cannot be rebuilt from its manifest: its config and inputs give "
            f"{expected} under this code (another code version made it, or an input is "
            "missing); check `python -m perp_cli.versions check` and the store."
        )
    argv = [*command, "--artifacts", str(scratch), "--no-progress", "--force"]
    for item in sets:
        argv += ["--set", item]
    if artifact.manifest.seed is not None:
        argv += ["--seed", str(artifact.manifest.seed)]
    child = dict(os.environ, **(env or {}))
    if inputs_too:
        # An artifact with no inputs (a trained PCP) has nothing to build first, and its
        # command takes no --build-missing.
        if artifact.manifest.inputs:
            argv.append("--build-missing")
        child["PERP_SHIPPED_STORE"] = ""
    else:
        layers = [store.root, *store.read_only]
        child["PERP_SHIPPED_STORE"] = os.pathsep.join(str(p) for p in layers)
    log(f"rebuilding {artifact.id}: perp {' '.join(command)} (+ its config)")
    done = subprocess.run(
        [sys.executable, "-m", "perp_cli", *argv],
        env=child,
        capture_output=True,
        text=True,
    )
    rebuilt = scratch / artifact.kind / artifact.id
    if done.returncode != 0 or not rebuilt.is_dir():
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise UserError(
            f"rebuilding {artifact.id} failed (exit {done.returncode}): {' / '.join(tail)}"
        )
    return rebuilt


# --------------------------------------------------------------------------- the comparison


def _float_verdict(abs_diff: float, rel_diff: float) -> str:
    if abs_diff == 0:
        return IDENTICAL
    return WITHIN if rel_diff <= RTOL else DIVERGED


def _worst(verdicts: list[str]) -> str:
    for verdict in (DIVERGED, WITHIN):
        if verdict in verdicts:
            return verdict
    return IDENTICAL


def _relative(a, b):
    import numpy as np

    scale = np.maximum(np.abs(a), np.abs(b))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(scale > 0, np.abs(a - b) / scale, 0.0)
    return float(np.nanmax(rel)) if rel.size else 0.0


def compare_tensors(name: str, original: dict, rebuilt: dict) -> FileDiff:
    import numpy as np

    lines, verdicts = [], []
    for key in sorted(set(original) | set(rebuilt)):
        if key not in original or key not in rebuilt:
            lines.append(f"{key}: only in the {'rebuilt' if key in rebuilt else 'original'}")
            verdicts.append(DIVERGED)
            continue
        a = np.asarray(original[key], dtype=np.float64)
        b = np.asarray(rebuilt[key], dtype=np.float64)
        if a.shape != b.shape:
            lines.append(f"{key}: shape {a.shape} against {b.shape}")
            verdicts.append(DIVERGED)
            continue
        abs_diff = float(np.max(np.abs(a - b))) if a.size else 0.0
        verdict = _float_verdict(abs_diff, _relative(a, b))
        verdicts.append(verdict)
        if verdict != IDENTICAL:
            lines.append(f"{key}: max |Δ| {abs_diff:.3g}, max relative {_relative(a, b):.3g}")
    return FileDiff(name, _worst(verdicts), lines)


def _zip_tensors(path: Path) -> dict:
    """The tensors of an SB3 zip's ``.pth`` members, read with ``weights_only`` (no pickle)."""
    import io
    import zipfile

    import torch

    tensors = {}
    with zipfile.ZipFile(path) as archive:
        for member in sorted(archive.namelist()):
            if member.endswith(".pth"):
                state = torch.load(io.BytesIO(archive.read(member)), weights_only=True)
                for key, value in _flat(state, member).items():
                    is_tensor = hasattr(value, "detach")
                    tensors[key] = value.detach().cpu().numpy() if is_tensor else value
    return tensors


def _flat(state: Any, prefix: str) -> dict:
    if isinstance(state, dict):
        out = {}
        for key, value in state.items():
            out.update(_flat(value, f"{prefix}/{key}"))
        return out
    if hasattr(state, "shape") or isinstance(state, int | float):
        return {prefix: state}
    return {}


def compare_parquet(name: str, original: Path, rebuilt: Path) -> FileDiff:
    import numpy as np
    import pandas as pd

    a, b = pd.read_parquet(original), pd.read_parquet(rebuilt)
    if list(a.columns) != list(b.columns) or len(a) != len(b):
        return FileDiff(name, DIVERGED, [f"shape {a.shape} against {b.shape}"])
    lines, verdicts = [], []
    for column in a.columns:
        if column in _WALL_COLUMNS:
            continue
        x, y = a[column].to_numpy(), b[column].to_numpy()
        if np.issubdtype(x.dtype, np.number) and np.issubdtype(y.dtype, np.number):
            x, y = x.astype(np.float64), y.astype(np.float64)
            same_nan = np.isnan(x) == np.isnan(y)
            if not same_nan.all():
                lines.append(f"{column}: missing values differ")
                verdicts.append(DIVERGED)
                continue
            keep = ~np.isnan(x)
            abs_diff = float(np.max(np.abs(x[keep] - y[keep]))) if keep.any() else 0.0
            rel = _relative(x[keep], y[keep])
            verdict = _float_verdict(abs_diff, rel)
            if verdict != IDENTICAL:
                lines.append(f"{column}: max |Δ| {abs_diff:.3g}, max relative {rel:.3g}")
        else:
            verdict = IDENTICAL if (x == y).all() else DIVERGED
            if verdict != IDENTICAL:
                lines.append(f"{column}: {int((x != y).sum())} values differ")
        verdicts.append(verdict)
    return FileDiff(name, _worst(verdicts), lines)


def eval_differences(original: Path, rebuilt: Path, confidence: float = 0.95) -> list[str]:
    """Per policy and metric: rebuilt − original, paired by rollout, with a t interval."""
    import pandas as pd

    from perp_cli.report.intervals import t_interval

    a, b = pd.read_parquet(original), pd.read_parquet(rebuilt)
    keys = ["policy", "delta", "rollout"]
    pairs = a.merge(b, on=keys, suffixes=("_original", "_rebuilt"))
    lines = []
    for policy, group in pairs.groupby("policy", sort=False):
        parts = []
        for metric in ("avg_speed", "speed_std"):
            if f"{metric}_original" not in group:
                continue
            diff = (group[f"{metric}_rebuilt"] - group[f"{metric}_original"]).to_numpy(float)
            low, high = t_interval(diff, confidence)
            ci = "" if math.isnan(low) else f" [{low:+.2g}, {high:+.2g}]"
            parts.append(f"{metric} {diff.mean():+.3g}{ci}")
        collided = int((group["collided_rebuilt"] != group["collided_original"]).sum())
        parts.append(f"{collided} rollouts changed collision")
        lines.append(f"{policy}: rebuilt − original " + ", ".join(parts))
    return lines


def compare(original: Artifact, rebuilt_dir: Path) -> list[FileDiff]:
    """Every data file of ``original`` against the rebuilt directory's."""
    from perp_cli.store import sha256_file

    diffs = []
    for record in original.manifest.files:
        name = record.path
        if name.startswith("tensorboard/") or "tfevents" in name:
            continue  # wall-clock stamps in every event: not data
        mine, theirs = original.path / name, rebuilt_dir / name
        if not theirs.is_file():
            diffs.append(FileDiff(name, DIVERGED, ["not in the rebuilt artifact"]))
            continue
        if sha256_file(theirs) == record.sha256:
            diffs.append(FileDiff(name, IDENTICAL))
            continue
        if name.endswith(".parquet"):
            diff = compare_parquet(name, mine, theirs)
            if diff.verdict != IDENTICAL and name.startswith("rollouts"):
                diff.lines += eval_differences(mine, theirs)
            diffs.append(diff)
        elif name.endswith(".zip"):
            diffs.append(compare_tensors(name, _zip_tensors(mine), _zip_tensors(theirs)))
        elif name.endswith((".pt", ".pth")):
            import torch

            a, b = (_flat(torch.load(p, weights_only=True), name) for p in (mine, theirs))
            diffs.append(compare_tensors(name, a, b))
        elif name.endswith(".npz"):
            import numpy as np

            with np.load(mine, allow_pickle=False) as x, np.load(theirs, allow_pickle=False) as y:
                diffs.append(compare_tensors(name, dict(x), dict(y)))
        elif name.endswith(".png"):
            continue  # a drawing of the data compared above
        else:
            diffs.append(FileDiff(name, DIVERGED, ["bytes differ"]))
    return diffs


def reproduce(
    store: ArtifactStore,
    artifact_id: str,
    inputs_too: bool = False,
    keep: Path | None = None,
    env: dict[str, str] | None = None,
    log: Callable[[str], None] = lambda line: None,
) -> Outcome:
    """Rebuild ``artifact_id`` and compare it with the store's (see the module)."""
    artifact = store.get(artifact_id)
    inputs, unmatched = [], []
    with tempfile.TemporaryDirectory(prefix="perp-reproduce-") as scratch:
        root = keep if keep is not None else Path(scratch)
        rebuilt = rebuild(store, artifact, root, inputs_too, env, log)
        files = compare(artifact, rebuilt)
        if inputs_too:
            inputs, unmatched = _compare_inputs(store, artifact, root)
    verdict = _worst([f.verdict for f in files] + [i.verdict for i in inputs])
    return Outcome(artifact.id, artifact.kind, verdict, files, keep, inputs, unmatched)


def _compare_inputs(
    store: ArtifactStore, artifact: Artifact, scratch: Path
) -> tuple[list[Outcome], list[str]]:
    """Each input of ``artifact``, all the way up, rebuilt in ``scratch`` (by
    ``--build-missing`` under the same ids: the artifact's id hashes theirs) against the
    store's; inputs first. An input the store does not hold (the shipped paper store leaves
    out its datasets) has nothing to be compared with, and is named instead."""
    outcomes: list[Outcome] = []
    unmatched: list[str] = []
    seen: set[str] = set()

    def walk(node: Artifact) -> None:
        for record in node.manifest.inputs:
            if record.id in seen:
                continue
            seen.add(record.id)
            if not store.exists(record.kind, record.id):
                unmatched.append(f"{record.kind} {record.id}: not in the store")
                continue
            original = store.open(record.kind, record.id)
            walk(original)
            rebuilt = scratch / record.kind / record.id
            if not rebuilt.is_dir():
                missing = FileDiff("(the artifact)", DIVERGED, ["not in the rebuilt store"])
                outcomes.append(Outcome(record.id, record.kind, DIVERGED, [missing]))
                continue
            files = compare(original, rebuilt)
            verdict = _worst([f.verdict for f in files])
            outcomes.append(Outcome(record.id, record.kind, verdict, files))

    walk(artifact)
    return outcomes, unmatched
