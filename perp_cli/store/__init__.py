"""The content-addressed artifact store (design §8).

Every stage's result is an artifact: ``<root>/<kind>/<id>/`` holding ``manifest.json`` and
the files it lists. The id is a hash of what made it (kind, resolved config, code versions,
input ids), so the same inputs find the same artifact and nothing is rebuilt. What a
manifest holds and how an id is made: ``perp_cli.store.manifest``; what it may say:
``perp_cli.store.manifest_rules``. The store is three concerns, one module each:

- ``reader``: the layers, ``open`` and ``verify`` (every read checks the files' sha256);
- ``staleness``: whether an input was rebuilt since, a pure function of manifests;
- ``publisher``: leases and locks (``lease``: who builds an id now), staging directories
  and the atomic rename into place.

``ArtifactStore`` here is the reader plus the one decision that needs all three: ``build``
serves the artifact if it is there and not stale, else makes and publishes it; whether it is
stale is worked out once per build (``lookup``).

This package must not import torch, libsumo or stable-baselines3.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from perp_cli.store.lease import Holder
from perp_cli.store.manifest import (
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
from perp_cli.store.manifest_rules import check_id
from perp_cli.store.publisher import Publisher
from perp_cli.store.reader import StoreReader, new_store
from perp_cli.store.staleness import stale_reasons

__all__ = [
    "KINDS",
    "MANIFEST",
    "SCHEMA_VERSION",
    "Artifact",
    "ArtifactStore",
    "Environment",
    "FileRecord",
    "Found",
    "GitInfo",
    "InputRecord",
    "Kind",
    "Manifest",
    "StoreReader",
    "artifact_id",
    "content_sha256",
    "environment",
    "git_info",
    "sha256_file",
    "stale_reasons",
]

#: What identifies one published manifest file: a rebuild renames a new directory into
#: place, so its manifest is another file. Compared within one process, never hashed.
_Stamp = tuple[int, int, int]


@dataclass(frozen=True)
class Found:
    """An artifact the store has, opened and verified, and why it is stale ([]: it is not;
    a stale artifact is never served, design §8.3)."""

    artifact: Artifact
    stale: tuple[str, ...]


class ArtifactStore(StoreReader):
    """A directory of artifacts with read-only layers under it; see the package docstring."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """The reader's arguments: the root, its read-only layers, ``on_read_only``."""
        super().__init__(*args, **kwargs)
        self.publisher = Publisher(self.root)
        # The last stale verdict of each id, handed by ``lookup`` to the ``build`` that
        # follows it (``common.require`` finds an input stale, then builds it) so that the
        # walk over its inputs is done once; taken only while the manifest is the same file.
        self._verdicts: dict[str, tuple[_Stamp, Found]] = {}

    # ----------------------------------------------------------------- serving

    def lookup(self, kind: str, artifact_id: str) -> Found | None:
        """The artifact, verified, with why it is stale; None if the store lacks it."""
        stamp = self._stamp(kind, artifact_id)
        if stamp is None:
            return None
        artifact = self.open(kind, artifact_id)
        found = Found(artifact, tuple(self.stale_inputs(artifact)))
        if found.stale:
            self._verdicts[artifact_id] = (stamp, found)
        return found

    def servable(self, kind: str, artifact_id: str) -> Artifact | None:
        """The artifact if the store has it and it is not stale, else None."""
        found = self.lookup(kind, artifact_id)
        return None if found is None or found.stale else found.artifact

    def _stamp(self, kind: str, artifact_id: str) -> _Stamp | None:
        try:
            stat = os.stat(self.path_of(kind, artifact_id) / MANIFEST)
        except (FileNotFoundError, NotADirectoryError):
            return None
        return (stat.st_ino, stat.st_mtime_ns, stat.st_size)

    def _verdict(self, kind: str, artifact_id: str) -> tuple[_Stamp | None, Found | None]:
        """``lookup``, or the stale verdict it just gave for this very manifest."""
        stamp = self._stamp(kind, artifact_id)
        handed = self._verdicts.pop(artifact_id, None)
        if stamp is None:
            return None, None
        if handed is not None and handed[0] == stamp:
            return stamp, handed[1]
        return stamp, self.lookup(kind, artifact_id)

    # ----------------------------------------------------------------- building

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
        log: Callable[[str], None] | None = None,
    ) -> tuple[Artifact, bool]:
        """The artifact ``artifact_id``, built by ``make(tmpdir) -> metrics`` unless it exists
        and is not stale (an input rebuilt since it was made: then it is rebuilt, and
        ``log`` is told why).

        Returns ``(artifact, cached)``. ``make`` writes the artifact's files into the
        directory it is given. Whatever happens inside ``make`` (an exception, a
        KeyboardInterrupt), nothing is published; ``resume_dir(artifact_id)`` stays for the
        next build, and is removed once published.
        """
        if kind not in KINDS:
            raise ValueError(f"unknown artifact kind {kind!r}")
        check_id(kind, artifact_id)
        new = not self.root.exists()
        self.publisher.ensure_writable()
        if new and log is not None:
            log(new_store(self.root))
        self.publisher.clean_orphaned_staging()
        stamp, found = (None, None) if force else self._verdict(kind, artifact_id)
        if found is not None and not found.stale:
            return found.artifact, True
        if found is not None and log is not None:
            log(f"rebuilding {artifact_id}: {found.stale[0]}")

        def waiting(holder: Holder) -> None:
            if log is not None:
                log(
                    f"waiting for {kind} {artifact_id}: {holder.says()} is building it "
                    f"(its lease lasts {holder.seconds:g} s unrenewed); then it is served"
                )

        with self.publisher.lease(artifact_id, waiting), self.publisher.lock(artifact_id):
            # Another process may have published the same id while we waited: look again
            # only then (its manifest is another file), not for every build.
            if not force and self._stamp(kind, artifact_id) != stamp:
                cached = self.servable(kind, artifact_id)
                if cached is not None:
                    return cached, True
            self.publisher.stage_and_publish(
                kind, artifact_id, make, config=config, seed=seed, inputs=inputs, command=command
            )
        return self.open(kind, artifact_id), False

    def resume_dir(self, artifact_id: str) -> Path:
        """Where a build of ``artifact_id`` keeps what an interrupted run resumes from."""
        return self.publisher.resume_dir(artifact_id)

    def _ensure_writable(self) -> None:
        self.publisher.ensure_writable()
