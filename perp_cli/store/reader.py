"""Reading a store: its layers, opening an artifact, verifying its files (design §8.1, §8.6).

A store is ``<root>/<kind>/<id>/`` directories, each a ``manifest.json`` and the files it
lists, with read-only layers under the root (the shipped stores). Every read checks the
manifest against ``perp_cli.store.manifest_rules`` before any path is made of an id or a file
name, and ``open`` checks each file's size and sha256. This module writes nothing (the
publisher does) and decides no staleness (``staleness.stale_reasons`` does, over the
manifests this reader hands it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from pydantic import ValidationError

from perp_cli.errors import ArtifactError, ArtifactValueError, UserError
from perp_cli.store.manifest import (
    KINDS,
    MANIFEST,
    Artifact,
    InputRecord,
    Manifest,
    check_manifest,
    sha256_file,
)
from perp_cli.store.manifest_rules import (
    check_id,
    id_prefix_error,
    inside,
    is_artifact_id,
    is_id_prefix,
)
from perp_cli.store.staleness import Upstream, stale_reasons


def missing_store(root: Path) -> str:
    """What every command says of a user's store that does not exist (a mistyped path)."""
    return (
        f"artifact store {root} does not exist: check the path given to --artifacts or "
        "PERP_ARTIFACTS (a command that builds something creates it)"
    )


def new_store(root: Path) -> str:
    """What a build says, once, when it creates the store: a mistyped --artifacts or
    PERP_ARTIFACTS would otherwise rebuild everything in silence."""
    return (
        f"new store at {root.resolve()} (it did not exist: if you meant another, check "
        "--artifacts or PERP_ARTIFACTS)"
    )


class StoreReader:
    """The artifacts of a root directory and its read-only layers, read and verified."""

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

    # ----------------------------------------------------------------- layers

    def path_of(self, kind: str, artifact_id: str) -> Path:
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

    def _where(self) -> str:
        if not self.read_only:
            return str(self.root)
        return f"{self.root} (or the read-only {', '.join(map(str, self.read_only))})"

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

    # ----------------------------------------------------------------- opening

    def exists(self, kind: str, artifact_id: str) -> bool:
        return (self.path_of(kind, artifact_id) / MANIFEST).is_file()

    def open(self, kind: str, artifact_id: str, verify: bool = True) -> Artifact:
        """Open one artifact, checking its manifest and (by default) every file's sha256."""
        directory = self.path_of(kind, artifact_id)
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
            if is_artifact_id(kind, artifact_id) and self.path_of(kind, artifact_id).is_dir():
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
        if not self.root.exists():  # a mistyped path: the mistake is the user's (exit 2)
            raise UserError(f"no artifact {artifact_id}: {missing_store(self.root)}.")
        raise ArtifactError(
            f"no artifact {artifact_id} in {self._where()}: `perp artifacts list` shows what "
            "is there."
        )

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

    # ----------------------------------------------------------------- listing, verifying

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

    def size_bytes(self, manifest: Manifest) -> int:
        return sum(record.bytes for record in manifest.files)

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

    # ----------------------------------------------------------------- staleness

    def upstream(self, record: InputRecord) -> Upstream | None:
        """An input's manifest as it stands now, for ``stale_reasons`` (None: absent)."""
        directory = self.path_of(record.kind, record.id)
        path = directory / MANIFEST
        if not path.is_file():
            return None
        digest = sha256_file(path)
        return Upstream(self._read_manifest(directory, record.kind, record.id), digest)

    def stale_inputs(self, artifact: Artifact) -> list[str]:
        """Why ``artifact`` is stale ([] if it is not): see ``staleness.stale_reasons``."""
        return stale_reasons(artifact.manifest, self.upstream)

    def stale(self) -> list[str]:
        """One line per stale artifact in the store (its first reason)."""
        lines = []
        for directory in self._artifact_dirs(None):
            try:
                manifest = self._read_manifest(directory, directory.parent.name, directory.name)
            except ArtifactError:
                continue  # verify reports it
            reasons = stale_reasons(manifest, self.upstream)
            if reasons:
                lines.append(reasons[0])
        return lines
