"""The comparison of a rebuilt artifact with the original, file by file (design §8.1).

Per data file: identical bytes, or for each model tensor and each Parquet column the largest
absolute and relative difference; for an eval, per policy, the rebuilt − original paired
difference of its metrics with a t interval over the rollouts. Wall-clock fields and
TensorBoard logs are not data and are skipped. The verdicts and their exit codes are here,
so that the rebuild (the package) and the verdict on behaviour (``behaviour``) read them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from perp_cli.store import Artifact

IDENTICAL, WITHIN, DIVERGED = "identical", "within float tolerance", "diverged"
BEHAVES_SAME, BEHAVES_DIFFERENTLY = "behaves the same", "behaves differently"
EXIT_CODES = {IDENTICAL: 0, WITHIN: 3, DIVERGED: 4, BEHAVES_DIFFERENTLY: 5}
#: Relative difference below which a float is taken as the same number computed another way.
RTOL = 1e-6
#: Columns that measure the machine, not the result.
_WALL_COLUMNS = ("wall_seconds", "wall_time", "seconds")


@dataclass
class FileDiff:
    name: str
    verdict: str
    lines: list[str] = field(default_factory=list)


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
