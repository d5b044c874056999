"""The content-addressed artifact store (design §8).

Every stage's result is an artifact: ``<root>/<kind>/<id>/`` holding ``manifest.json`` and
the files it lists. The id is a hash of what made it (kind, resolved config, code versions,
input ids), so the same inputs find the same artifact and nothing is rebuilt. Builds happen
in a private temporary directory inside the store and are renamed into place only when
complete, under a per-id lock, so a crash, a Ctrl-C or a concurrent build never leaves half
an artifact. Every read verifies the files against the manifest's sha256. What a manifest
holds and how an id is made: ``perp_cli.manifest``; what it may say (ids perp writes, file
paths inside the artifact, a config the CLI's models parse): ``perp_cli.manifest_rules``,
checked on every read before any path is made of an id or a file name, so a store from
elsewhere can neither point perp outside itself nor hand a stage a value it cannot use.

This module must not import torch, libsumo or stable-baselines3.
Over 400 lines on purpose: one class whose reads, verification, staleness and builds share
the store's layout, layers and lock; split, that one invariant would span modules.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from perp_cli import __version__
from perp_cli.config import canonical_json, sha256_of
from perp_cli.errors import ArtifactError, ArtifactValueError, UserError
from perp_cli.manifest import (
    KINDS,
    MANIFEST,
    SCHEMA_VERSION,
    Artifact,
    Environment,
    FileRecord,
    GitInfo,
    InputRecord,
    Kind,
    Manifest,
    artifact_id,
    content_sha256,
    environment,
    git_info,
    sha256_file,
)
from perp_cli.manifest_rules import (
    check_id,
    check_manifest,
    id_prefix_error,
    inside,
    is_any_artifact_id,
    is_artifact_id,
    is_id_prefix,
)
from perp_cli.versions import code_versions

__all__ = [
    "KINDS",
    "MANIFEST",
    "SCHEMA_VERSION",
    "Artifact",
    "ArtifactStore",
    "Environment",
    "FileRecord",
    "GitInfo",
    "InputRecord",
    "Kind",
    "Manifest",
    "artifact_id",
    "content_sha256",
    "environment",
    "git_info",
]

#: Scratch space inside the store: on the same filesystem, so the final rename is atomic.
_TMP = ".tmp"
_LOCKS = ".locks"
#: Resume checkpoints of interrupted trainings, one directory per artifact id: apart from
#: the staging directories, which a failure or a Ctrl-C removes.
_RESUME = ".resume"


def _fsync_tree(directory: Path) -> None:
    for path in sorted(directory.rglob("*")):
        if path.is_file():
            with path.open("rb") as handle:
                os.fsync(handle.fileno())
    _fsync_dir(directory)


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- the store


class ArtifactStore:
    """A directory of artifacts; see the module docstring."""

    def __init__(
        self,
        root: Path | str,
        read_only: Sequence[Path | str] = (),
        on_read_only: Callable[[Path], None] | None = None,
    ) -> None:
        """``read_only`` stores are layers under ``root``: every read looks in ``root`` first,
        then in each layer (the shipped store of trained policies, say); everything built is
        written to ``root`` alone. ``on_read_only(layer)`` is called the first time an
        artifact is read from a layer, so that a command can say once that it used it."""
        self.root = Path(root).expanduser()
        self.read_only = [Path(p) for p in read_only if Path(p).resolve() != self.root.resolve()]
        self._on_read_only = on_read_only
        self._layers_used: set[Path] = set()
        if self.root.exists() and not self.root.is_dir():
            raise UserError(
                f"artifact store {self.root} is a file, not a directory: pass another path "
                f"with --artifacts or PERP_ARTIFACTS."
            )

    # ----------------------------------------------------------------- reading

    def _dir(self, kind: str, artifact_id: str) -> Path:
        """Where an artifact is read from: the first layer that has it (else under root).
        Only an id perp writes is ever made into a path (never ``../../tmp/x``)."""
        check_id(kind, artifact_id)
        own = self.root / kind / artifact_id
        if own.is_dir():
            return own
        for root in self.read_only:
            if (root / kind / artifact_id).is_dir():
                return root / kind / artifact_id
        return own

    def layer_of(self, path: Path) -> Path | None:
        """The read-only layer an artifact directory lies in, or None for the user's store."""
        for root in self.read_only:
            if path.parent.parent == root:
                return root
        return None

    def _note_layer(self, path: Path) -> None:
        layer = self.layer_of(path)
        if layer is not None and layer not in self._layers_used:
            self._layers_used.add(layer)
            if self._on_read_only is not None:
                self._on_read_only(layer)

    def exists(self, kind: str, artifact_id: str) -> bool:
        return (self._dir(kind, artifact_id) / MANIFEST).is_file()

    def open(self, kind: str, artifact_id: str, verify: bool = True) -> Artifact:
        """Open one artifact, checking its manifest and (by default) every file's sha256."""
        directory = self._dir(kind, artifact_id)
        if not directory.is_dir():
            raise ArtifactError(f"no {kind} artifact {artifact_id} in {self._where()}.")
        artifact = Artifact(directory, self._read_manifest(directory, kind, artifact_id))
        if verify:
            problems = self._file_problems(artifact)
            if problems:
                raise ArtifactError(
                    f"{problems[0]} Rebuild it: rerun the command that made it "
                    f"(`{' '.join(artifact.manifest.command)}`) with --force."
                )
        self._note_layer(directory)
        return artifact

    def get(self, artifact_id: str, verify: bool = True) -> Artifact:
        """Open an artifact by id (ids are unique across kinds) or by a unique id prefix."""
        if not is_id_prefix(artifact_id):
            raise UserError(id_prefix_error(artifact_id))
        for kind in KINDS:
            if is_artifact_id(kind, artifact_id) and self._dir(kind, artifact_id).is_dir():
                return self.open(kind, artifact_id, verify=verify)
        matches = sorted(
            {(p.parent.name, p.name) for p in self._artifact_dirs(None)
             if p.name.startswith(artifact_id)}
        )  # fmt: skip
        if len(matches) == 1:
            return self.open(*matches[0], verify=verify)
        if matches:
            shown = ", ".join(name for _, name in matches[:5])
            raise UserError(
                f"{artifact_id!r} is the start of {len(matches)} artifact ids ({shown}"
                f"{', ...' if len(matches) > 5 else ''}): give more of the id."
            )
        raise ArtifactError(
            f"no artifact {artifact_id} in {self._where()}: `perp artifacts list` shows what "
            "is there."
        )

    def _where(self) -> str:
        if not self.read_only:
            return str(self.root)
        return f"{self.root} (or the read-only {', '.join(map(str, self.read_only))})"

    def _read_manifest(self, directory: Path, kind: str, artifact_id: str) -> Manifest:
        check_id(kind, artifact_id, f"the directory {directory}")
        path = directory / MANIFEST
        # perp renames directories into place and never makes links: one is a way out.
        if directory.is_symlink() or path.is_symlink():
            raise ArtifactValueError(
                f"{kind} artifact {artifact_id}: {directory if directory.is_symlink() else path}"
                " is a link, which perp never writes: it is refused and not followed."
            )
        try:
            manifest = Manifest.model_validate_json(path.read_bytes())
        except FileNotFoundError:
            raise ArtifactError(
                f"{kind} artifact {artifact_id} has no {MANIFEST}: "
                f"delete {directory} and rebuild it."
            ) from None
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"]) or "(top level)"
            raise ArtifactError(
                f"{kind} artifact {artifact_id} has an invalid {MANIFEST} "
                f"({where}: {first['msg']}): delete {directory} and rebuild it."
            ) from None
        if manifest.id != artifact_id or manifest.kind != kind:
            raise ArtifactError(
                f"{kind} artifact {artifact_id}: its {MANIFEST} says "
                f"{manifest.kind} {manifest.id}; the directory was renamed or copied over: "
                f"delete it and rebuild it."
            )
        check_manifest(manifest)
        return manifest

    def _file_problems(self, artifact: Artifact) -> list[str]:
        problems = []
        for record in artifact.manifest.files:
            path = artifact.path / record.path
            label = f"{artifact.kind} artifact {artifact.id}: file '{record.path}'"
            if not inside(artifact.path, path):
                # Never hashed nor said whether it exists: that would answer for any path.
                problems.append(f"{label} is a link out of its artifact's directory.")
            elif not path.is_file():
                problems.append(f"{label} is missing.")
            elif path.stat().st_size != record.bytes or sha256_file(path) != record.sha256:
                problems.append(f"{label} does not match its sha256 in the manifest (edited?).")
        return problems

    def manifests(self, kind: str | None = None) -> list[Manifest]:
        """Every readable manifest (files not hashed), oldest first; broken ones are skipped."""
        found = []
        for directory in self._artifact_dirs(kind):
            try:
                found.append(self._read_manifest(directory, directory.parent.name, directory.name))
            except ArtifactError:
                continue
        return sorted(found, key=lambda m: (m.created_utc, m.id))

    def find(self, kind: str, where: Callable[[Manifest], bool] | None = None) -> list[Artifact]:
        """Verified artifacts of a kind that satisfy ``where``, oldest first."""
        return [self.open(kind, m.id) for m in self.manifests(kind) if where is None or where(m)]

    def _artifact_dirs(self, kind: str | None) -> Iterator[Path]:
        seen: set[tuple[str, str]] = set()
        for root in (self.root, *self.read_only):
            for k in (kind,) if kind else KINDS:
                base = root / k
                if not base.is_dir():
                    continue
                for path in sorted(p for p in base.iterdir() if p.is_dir()):
                    if (k, path.name) not in seen:
                        seen.add((k, path.name))
                        yield path

    def verify(self, artifact_id: str | None = None) -> tuple[int, list[str]]:
        """(artifacts checked, problems): every problem names the artifact and the file.

        Staleness is not a problem here (``stale()`` lists it): a stale artifact is intact,
        only never served, and is rebuilt the next time a command asks for it."""
        if artifact_id is not None:
            directories = [self.get(artifact_id, verify=False).path]
        else:
            directories = list(self._artifact_dirs(None))
        problems: list[str] = []
        for directory in directories:
            try:
                artifact = Artifact(
                    directory,
                    self._read_manifest(directory, directory.parent.name, directory.name),
                )
            except ArtifactError as exc:
                problems.append(str(exc))
                continue
            problems.extend(self._file_problems(artifact))
        return len(directories), problems

    def stale(self) -> list[str]:
        """One line per stale artifact in the store (see ``stale_inputs``)."""
        lines = []
        for directory in self._artifact_dirs(None):
            try:
                manifest = self._read_manifest(directory, directory.parent.name, directory.name)
            except ArtifactError:
                continue  # verify reports it
            reasons = self._stale(manifest, {})
            if reasons:
                lines.append(reasons[0])
        return lines

    def stale_inputs(self, artifact: Artifact) -> list[str]:
        """Why ``artifact`` is stale: one line per input, direct or further upstream, that was
        rebuilt (``--force``) with different files after what stands on it was made from
        it. A stale artifact is never served; a rebuild that made the same files (same
        ``content_sha256``) leaves it valid. An input that is absent (the shipped store
        leaves out the DTI's datasets) cannot be checked and is not counted."""
        return self._stale(artifact.manifest, {})

    def _stale(self, manifest: Manifest, seen: dict[str, list[str]]) -> list[str]:
        if manifest.id in seen:
            return seen[manifest.id]
        seen[manifest.id] = []
        problems: list[str] = []
        for record in manifest.inputs:
            directory = self._dir(record.kind, record.id)
            path = directory / MANIFEST
            if not path.is_file():
                continue
            rebuilt = sha256_file(path) != record.manifest_sha256
            try:
                upstream = self._read_manifest(directory, record.kind, record.id)
            except ArtifactError as exc:
                problems.append(str(exc))
                continue
            if rebuilt and record.content_sha256 != content_sha256(upstream):
                problems.append(
                    f"{manifest.kind} artifact {manifest.id}: input {record.kind} {record.id} "
                    f"was rebuilt after it was used, with different files."
                )
                continue
            if self._stale(upstream, seen):
                problems.append(
                    f"{manifest.kind} artifact {manifest.id}: its input {record.kind} "
                    f"{record.id} is stale ({seen[upstream.id][0]})"
                )
        seen[manifest.id] = problems
        return problems

    def size_bytes(self, manifest: Manifest) -> int:
        return sum(record.bytes for record in manifest.files)

    # ----------------------------------------------------------------- writing

    def _ensure_writable(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            (self.root / _TMP).mkdir(exist_ok=True)
            (self.root / _LOCKS).mkdir(exist_ok=True)
            probe = tempfile.NamedTemporaryFile(dir=self.root / _TMP, delete=True)
            probe.close()
        except (NotADirectoryError, FileExistsError):
            raise UserError(
                f"artifact store {self.root} is not a directory (a file is in its path): pass "
                f"another path with --artifacts or PERP_ARTIFACTS."
            ) from None
        except OSError as exc:  # permissions, a read-only filesystem, a full disk
            raise UserError(
                f"artifact store {self.root} is not writable ({exc.strerror or exc}): fix it "
                f"or pass another path with --artifacts or PERP_ARTIFACTS."
            ) from None

    def resume_dir(self, artifact_id: str) -> Path:
        """Where a build of ``artifact_id`` keeps what an interrupted run resumes from (design
        §8.3): it outlives a failed build and is removed when the artifact is published."""
        if not is_any_artifact_id(artifact_id):
            raise ArtifactValueError(
                f"{artifact_id!r} is not an artifact id perp writes: no resume directory is "
                "made of it."
            )
        return self.root / _RESUME / artifact_id

    @contextlib.contextmanager
    def _lock(self, artifact_id: str) -> Iterator[None]:
        with (self.root / _LOCKS / f"{artifact_id}.lock").open("a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def build(
        self,
        kind: Kind,
        artifact_id: str,
        *,
        config: dict[str, Any],
        seed: int | None,
        inputs: Sequence[Artifact],
        make: Callable[[Path], dict[str, Any]],
        force: bool = False,
        command: Sequence[str] | None = None,
    ) -> tuple[Artifact, bool]:
        """The artifact ``artifact_id``, built by ``make(tmpdir) -> metrics`` unless it exists
        and is not stale (an input rebuilt since it was made: then it is rebuilt).

        Returns ``(artifact, cached)``. ``make`` writes the artifact's files into the
        directory it is given. Whatever happens inside ``make`` (an exception, a
        KeyboardInterrupt), the temporary directory is removed and nothing is published;
        ``resume_dir(artifact_id)`` stays for the next build, and is removed once published.
        """
        if kind not in KINDS:
            raise ValueError(f"unknown artifact kind {kind!r}")
        check_id(kind, artifact_id)
        self._ensure_writable()
        self.clean_stale()
        if not force and (cached := self._servable(kind, artifact_id)) is not None:
            return cached, True
        with self._lock(artifact_id):
            # Another process may have finished the same build while we waited.
            if not force and (cached := self._servable(kind, artifact_id)) is not None:
                return cached, True
            staging = Path(tempfile.mkdtemp(prefix=f"{artifact_id}-", dir=self.root / _TMP))
            try:
                metrics = make(staging)
                self._write_manifest(
                    staging, kind, artifact_id, config, seed, inputs, metrics, command
                )
                _fsync_tree(staging)
                self._publish(staging, kind, artifact_id)
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)
                raise
            # Published: nothing is left to resume.
            shutil.rmtree(self.resume_dir(artifact_id), ignore_errors=True)
        return self.open(kind, artifact_id), False

    def _servable(self, kind: str, artifact_id: str) -> Artifact | None:
        """The stored artifact if it exists and none of its inputs was rebuilt since."""
        if not self.exists(kind, artifact_id):
            return None
        artifact = self.open(kind, artifact_id)
        return None if self.stale_inputs(artifact) else artifact

    def _write_manifest(
        self,
        staging: Path,
        kind: str,
        artifact_id: str,
        config: dict[str, Any],
        seed: int | None,
        inputs: Sequence[Artifact],
        metrics: dict[str, Any],
        command: Sequence[str] | None,
    ) -> None:
        files = [
            FileRecord(
                path=path.relative_to(staging).as_posix(),
                sha256=sha256_file(path),
                bytes=path.stat().st_size,
            )
            for path in sorted(staging.rglob("*"))
            if path.is_file() and path.name != MANIFEST
        ]
        manifest = Manifest(
            kind=kind,
            id=artifact_id,
            created_utc=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            perp_version=__version__,
            command=list(command if command is not None else ["perp", *sys.argv[1:]]),
            git=git_info(),
            config=config,
            config_sha256=sha256_of(config),
            seed=seed,
            inputs=[a.ref() for a in inputs],
            files=files,
            environment=environment(),
            metrics=json.loads(canonical_json(metrics)),
            code_versions=code_versions(kind),
        )
        (staging / MANIFEST).write_text(manifest.model_dump_json(indent=2) + "\n")

    def _publish(self, staging: Path, kind: str, artifact_id: str) -> None:
        target = self.root / kind / artifact_id
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.exists():
            # --force: move the old one aside first so the swap never leaves no artifact
            # for longer than two renames, and never a mixed one.
            # Named like a staging directory so that clean_stale sees it under this id's lock.
            trash = Path(tempfile.mkdtemp(prefix=f"{artifact_id}-", dir=self.root / _TMP))
            target.rename(trash / "old")
            staging.rename(target)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            staging.rename(target)
        _fsync_dir(target.parent)

    def clean_stale(self) -> None:
        """Remove scratch directories left by builds that were killed (SIGKILL, power loss)."""
        scratch = self.root / _TMP
        if not scratch.is_dir():
            return
        for entry in scratch.iterdir():
            lock = self.root / _LOCKS / f"{entry.name.rsplit('-', 1)[0]}.lock"
            # Only when nobody holds the build's lock: a live build must keep its staging.
            if lock.exists():
                with lock.open("a") as handle:
                    try:
                        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except BlockingIOError:
                        continue
                    shutil.rmtree(entry, ignore_errors=True)
                    fcntl.flock(handle, fcntl.LOCK_UN)
            else:
                shutil.rmtree(entry, ignore_errors=True)
