"""Writing a store: per-id leases and locks, staging directories, publishing (design §8.3).

A build holds its id's lease (``perp_cli.store.lease``: which process builds it, renewed
while it runs, dead when its holder is) and, inside it, the id's flock. An artifact is
made in a private staging directory inside the store (``.tmp/``, on the same filesystem so
that the final rename is atomic), its manifest written last, everything fsynced, then
renamed into place: a crash, a Ctrl-C or a concurrent build never leaves half an artifact.
Staging directories that a killed build (SIGKILL, power loss) left are *orphaned* and
removed by the next build (``clean_orphaned_staging``). Resume checkpoints live apart
(``.resume/<id>/``), outliving a failed build. This module reads no artifact and decides
nothing about what to build: ``ArtifactStore.build`` does.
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

from perp_cli import __version__
from perp_cli.config import canonical_json, sha256_of
from perp_cli.errors import ArtifactValueError, UserError
from perp_cli.store.lease import Holder, Leases
from perp_cli.store.manifest import (
    MANIFEST,
    Artifact,
    FileRecord,
    Manifest,
    environment,
    git_info,
    sha256_file,
)
from perp_cli.store.manifest_rules import is_any_artifact_id
from perp_cli.store.versions import code_versions

#: Staging directories, named ``<id>-<random>`` so that cleaning finds the lock of each.
_STAGING = ".tmp"
_LOCKS = ".locks"
_LEASES = ".leases"
#: Resume checkpoints of interrupted trainings, one directory per artifact id: apart from
#: the staging directories, which a failure or a Ctrl-C removes.
_RESUME = ".resume"


class Publisher:
    """Puts finished artifacts into the store at ``root``; see the module docstring."""

    def __init__(self, root: Path, lease_seconds: float | None = None) -> None:
        self.root = root
        self.leases = Leases(root / _LEASES, lease_seconds)

    def ensure_writable(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            (self.root / _STAGING).mkdir(exist_ok=True)
            (self.root / _LOCKS).mkdir(exist_ok=True)
            (self.root / _LEASES).mkdir(exist_ok=True)
            probe = tempfile.NamedTemporaryFile(dir=self.root / _STAGING, delete=True)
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

    def lease(
        self, artifact_id: str, on_wait: Callable[[Holder], None] | None = None
    ) -> contextlib.AbstractContextManager[Holder]:
        """Held while ``artifact_id`` is built: which process builds it, across hosts; a
        holder that dies frees it within the lease's length (``perp_cli.store.lease``)."""
        return self.leases.hold(artifact_id, on_wait)

    @contextlib.contextmanager
    def lock(self, artifact_id: str) -> Iterator[None]:
        """Held while ``artifact_id`` is built: one builder at a time, across processes."""
        with (self.root / _LOCKS / f"{artifact_id}.lock").open("a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def stage_and_publish(
        self,
        kind: str,
        artifact_id: str,
        make: Callable[[Path], dict[str, Any]],
        *,
        config: dict[str, Any],
        seed: int | None,
        inputs: Sequence[Artifact],
        command: Sequence[str] | None,
    ) -> None:
        """Run ``make(staging) -> metrics``, write the manifest, publish; under the id's lock.

        Whatever happens inside ``make`` (an exception, a KeyboardInterrupt), the staging
        directory is removed and nothing is published; the resume directory stays for the
        next build, and is removed once published."""
        staging = Path(tempfile.mkdtemp(prefix=f"{artifact_id}-", dir=self.root / _STAGING))
        try:
            # mkdtemp's 0700 would stay the artifact's: a store is shared as the umask says.
            staging.chmod(shared_mode(directory=True))
            metrics = make(staging)
            manifest = _manifest(staging, kind, artifact_id, metrics, config, seed, inputs, command)
            (staging / MANIFEST).write_text(manifest.model_dump_json(indent=2) + "\n")
            _fsync_tree(staging)
            self._publish(staging, kind, artifact_id)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        # Published: nothing is left to resume.
        shutil.rmtree(self.resume_dir(artifact_id), ignore_errors=True)

    def _publish(self, staging: Path, kind: str, artifact_id: str) -> None:
        target = self.root / kind / artifact_id
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.exists():
            # --force: move the old one aside first so the swap never leaves no artifact
            # for longer than two renames, and never a mixed one. Named like a staging
            # directory so that clean_orphaned_staging sees it under this id's lock.
            trash = Path(tempfile.mkdtemp(prefix=f"{artifact_id}-", dir=self.root / _STAGING))
            target.rename(trash / "old")
            staging.rename(target)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            staging.rename(target)
        fsync_dir(target.parent)

    def clean_orphaned_staging(self) -> None:
        """Remove staging directories left by builds that were killed (SIGKILL, power loss)."""
        scratch = self.root / _STAGING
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


def shared_mode(directory: bool = False) -> int:
    """The mode a plain ``open()`` or ``mkdir()`` gives under this process's umask (0644 and
    0755 under the usual 022): what perp's files get, where ``tempfile`` would give 0600."""
    umask = os.umask(0)
    os.umask(umask)
    return (0o777 if directory else 0o666) & ~umask


def _manifest(
    staging: Path,
    kind: str,
    artifact_id: str,
    metrics: dict[str, Any],
    config: dict[str, Any],
    seed: int | None,
    inputs: Sequence[Artifact],
    command: Sequence[str] | None,
) -> Manifest:
    """The manifest of the files ``make`` wrote into ``staging``: written last."""
    files = [
        FileRecord(
            path=path.relative_to(staging).as_posix(),
            sha256=sha256_file(path),
            bytes=path.stat().st_size,
        )
        for path in sorted(staging.rglob("*"))
        if path.is_file() and path.name != MANIFEST
    ]
    return Manifest(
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


def _fsync_tree(directory: Path) -> None:
    for path in sorted(directory.rglob("*")):
        if path.is_file():
            with path.open("rb") as handle:
                os.fsync(handle.fileno())
    fsync_dir(directory)


def fsync_dir(directory: Path) -> None:
    """Make a rename or a new entry in ``directory`` durable (the directory's own fsync)."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
