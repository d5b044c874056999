"""Whether an artifact is stale (design §8.3): a pure function of manifests.

An artifact is stale when one of its inputs, directly or further up, was rebuilt with
different files after it was made: the input's manifest sha256 no longer matches the one
recorded, and neither does its content sha256. This module reads no file: the caller hands
it each input's current manifest through ``Upstream`` (the reader looks it up in its layers),
so the rule can be read, and tested, apart from where manifests live.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from perp_cli.errors import ArtifactError
from perp_cli.store.manifest import InputRecord, Manifest, content_sha256


@dataclass(frozen=True)
class Upstream:
    """An input as it stands now: its manifest and the sha256 of its ``manifest.json``."""

    manifest: Manifest
    manifest_sha256: str


#: ``record -> Upstream``, None when the input is absent (the shipped store leaves out the
#: DTI's datasets: it cannot be checked and does not count); raises ``ArtifactError`` when
#: its manifest cannot be read, which makes what stands on it stale with that sentence.
Lookup = Callable[[InputRecord], "Upstream | None"]


def stale_reasons(manifest: Manifest, lookup: Lookup) -> list[str]:
    """Why the artifact of ``manifest`` is stale: one line per input, direct or further
    upstream, rebuilt with different files after it was used; [] when it is not. A rebuild
    that made the same files (same ``content_sha256``) leaves it valid."""
    return _walk(manifest, lookup, {})


def _walk(manifest: Manifest, lookup: Lookup, seen: dict[str, list[str]]) -> list[str]:
    if manifest.id in seen:
        return seen[manifest.id]
    seen[manifest.id] = []  # a cycle (no store perp writes has one) ends here
    problems: list[str] = []
    for record in manifest.inputs:
        try:
            upstream = lookup(record)
        except ArtifactError as exc:
            problems.append(str(exc))
            continue
        if upstream is None:
            continue
        rebuilt = upstream.manifest_sha256 != record.manifest_sha256
        if rebuilt and record.content_sha256 != content_sha256(upstream.manifest):
            problems.append(
                f"{manifest.kind} artifact {manifest.id}: input {record.kind} {record.id} "
                f"was rebuilt after it was used, with different files."
            )
            continue
        if _walk(upstream.manifest, lookup, seen):
            problems.append(
                f"{manifest.kind} artifact {manifest.id}: its input {record.kind} "
                f"{record.id} is stale ({seen[upstream.manifest.id][0]})"
            )
    seen[manifest.id] = problems
    return problems
