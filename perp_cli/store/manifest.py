"""What an artifact is: its manifest, its id, and the provenance every build records.

The manifest is plain JSON validated by pydantic on every read: the kind and id, the
resolved config and its hash, the seed, the inputs (each by id, manifest hash and content
hash), every file with its sha256, the code versions, the commit, the packages and the
machine. ``artifact_id`` is the one rule that names an artifact (design §8); what a manifest
read from disk may say is ``perp_cli.store.manifest_rules``. This module must not import torch,
libsumo or stable-baselines3.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import platform
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from perp_cli.config import sha256_of
from perp_cli.errors import ArtifactError, ArtifactValueError
from perp_cli.store.kinds import KIND_NAMES
from perp_cli.store.manifest_rules import (
    MANIFEST,
    check_id,
    file_path_problem,
    inside,
    parse_config,
)
from perp_cli.store.versions import code_versions

SCHEMA_VERSION = 1
#: The kinds, in dependency order but for ``drive`` (``perp_cli.store.kinds``).
KINDS: tuple[str, ...] = KIND_NAMES
Kind = Literal[KIND_NAMES]


class FileRecord(BaseModel):
    model_config = ConfigDict(extra="forbid")
    path: str
    sha256: str
    bytes: int = Field(ge=0)


class InputRecord(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Kind
    id: str
    manifest_sha256: str
    #: ``content_sha256`` of the input when it was used: a rebuild that made the same files
    #: (a dataset re-collected on a fresh machine) leaves what stands on it valid. None in
    #: records made before it was kept; for those any rebuild counts.
    content_sha256: str | None = None


class GitInfo(BaseModel):
    model_config = ConfigDict(extra="forbid")
    commit: str | None = None
    dirty: bool | None = None


class Environment(BaseModel):
    model_config = ConfigDict(extra="forbid")
    python: str
    platform: str
    sumo: str | None = None
    torch: str | None = None
    stable_baselines3: str | None = None
    sb3_contrib: str | None = None
    gymnasium: str | None = None
    numpy: str | None = None
    pyarrow: str | None = None
    #: The processor and numpy's SIMD dispatch level: float32 kernels (OpenBLAS's, numpy's
    #: tanh) are chosen per CPU, so a residual advisor's last bit, and with it a rollout's
    #: last digits, can differ between machines (design §8.1). None in older manifests.
    cpu: str | None = None


class Manifest(BaseModel):
    """What an artifact is and how it was made; plain JSON, validated on every read."""

    model_config = ConfigDict(extra="forbid")
    schema_version: int = SCHEMA_VERSION
    kind: Kind
    id: str
    created_utc: str
    perp_version: str
    command: list[str]
    git: GitInfo
    config: dict[str, Any]
    config_sha256: str
    seed: int | None
    inputs: list[InputRecord]
    files: list[FileRecord]
    environment: Environment
    metrics: dict[str, Any]
    #: The component versions hashed into the id (None in artifacts made before they were).
    code_versions: dict[str, int] | None = None


@dataclass(frozen=True)
class Artifact:
    """An artifact on disk whose files matched its manifest when it was opened."""

    path: Path
    manifest: Manifest

    @property
    def id(self) -> str:
        return self.manifest.id

    @property
    def kind(self) -> str:
        return self.manifest.kind

    @property
    def config(self) -> dict[str, Any]:
        return self.manifest.config

    @property
    def settings(self) -> BaseModel:
        """The config parsed by its kind's model (``manifest_rules``): every value typed and
        every default filled in, where ``config`` is the JSON as written (and hashed)."""
        return parse_config(self.kind, self.id, self.manifest.config)

    @property
    def manifest_sha256(self) -> str:
        return sha256_file(self.path / MANIFEST)

    def file(self, name: str) -> Path:
        """The path of one of the artifact's files; an error if the manifest does not list it."""
        if not any(record.path == name for record in self.manifest.files):
            raise ArtifactError(
                f"{self.kind} artifact {self.id} has no file '{name}': it was made by another "
                f"version of perp; rebuild it with --force."
            )
        path = self.path / name
        if not inside(self.path, path):
            raise ArtifactValueError(
                f"{self.kind} artifact {self.id}: its file '{name}' is a link out of the "
                "artifact's directory, which perp never writes: it is refused and not read."
            )
        return path

    def ref(self) -> InputRecord:
        return InputRecord(
            kind=self.kind,
            id=self.id,
            manifest_sha256=self.manifest_sha256,
            content_sha256=content_sha256(self.manifest),
        )


def check_manifest(manifest: Manifest) -> None:
    """Every rule of ``perp_cli.store.manifest_rules`` that the manifest alone can be held to: its
    id, its files' paths, its inputs' ids and its config (here, beside ``Manifest``, so that
    the rules never import the manifest)."""
    label = f"{manifest.kind} artifact {manifest.id}"
    check_id(manifest.kind, manifest.id, label)
    for record in manifest.files:
        problem = file_path_problem(record.path)
        if problem is not None:
            raise ArtifactValueError(
                f"{label}: its {MANIFEST} lists the file {record.path!r}, which {problem}; "
                "perp never writes that: the artifact is refused and nothing outside it is read."
            )
    for record in manifest.inputs:
        check_id(record.kind, record.id, f"{label}: input")
    parse_config(manifest.kind, manifest.id, manifest.config)


def content_sha256(manifest: Manifest) -> str:
    """One hash of an artifact's files (each path and sha256): what it holds, not when or
    by which command it was made."""
    lines = sorted(f"{record.path}\t{record.sha256}\n" for record in manifest.files)
    return hashlib.sha256("".join(lines).encode()).hexdigest()


def artifact_id(
    kind: str, config: dict[str, Any], inputs: Sequence[Artifact | str], prefix: str
) -> str:
    """``<prefix>-<12 hex>``: a hash of the kind, the resolved config, the versions of the
    code that makes this kind (``perp_cli.store.versions``) and the input ids.

    Inputs may be given as ids, so that every stage can compute the id it would build, and
    find it, without opening (or even having) its inputs. Paths, times and machine facts are
    left out on purpose: they do not change what an artifact holds, and an id that depended
    on them would never be found again.
    """
    payload = {
        "kind": kind,
        "config": config,
        "code": code_versions(kind),
        "inputs": sorted(a if isinstance(a, str) else a.id for a in inputs),
    }
    return f"{prefix}-{sha256_of(payload)[:12]}"


# --------------------------------------------------------------------------- provenance


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def environment() -> Environment:
    return Environment(
        python=platform.python_version(),
        platform=platform.platform(),
        sumo=_version("eclipse-sumo") or _version("libsumo"),
        torch=_version("torch"),
        stable_baselines3=_version("stable-baselines3"),
        sb3_contrib=_version("sb3-contrib"),
        gymnasium=_version("gymnasium"),
        numpy=_version("numpy"),
        pyarrow=_version("pyarrow"),
        cpu=_cpu(),
    )


@functools.cache  # the machine does not change within a process; a sweep writes many manifests
def _cpu() -> str | None:
    """``"<model name>; numpy SIMD <targets>"``, what is known of it."""
    model = platform.processor() or None
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    simd = None
    with contextlib.suppress(ImportError, AttributeError):
        from numpy._core import _multiarray_umath as umath  # private, so guarded

        features = umath.__cpu_features__
        simd = " ".join(t for t in umath.__cpu_dispatch__ if features.get(t)) or "baseline"
    parts = [part for part in (model, simd and f"numpy SIMD {simd}") if part]
    return "; ".join(parts) or None


def git_info() -> GitInfo:
    """The commit of the perp source tree, and whether it had uncommitted changes."""
    source = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "-C", str(source), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(source), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return GitInfo()
    return GitInfo(commit=commit or None, dirty=bool(status.strip()))
