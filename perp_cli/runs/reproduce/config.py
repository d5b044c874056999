"""The config an artifact was built under, and the command that builds it, from its manifest
(step 1 of ``perp_cli.runs.reproduce``).

A manifest keeps the config sections its stage hashes; its inputs' manifests keep theirs (a
residual's PCP section lives in its PCP's manifest). Walking the inputs and merging their
sections over perp's defaults gives a config under which the stage recomputes the very id
(``expected_id``). Both the rebuild and the verdict on behaviour read it here.
"""

from __future__ import annotations

import json
from typing import Any

from perp_cli.config import PerpConfig, resolve_config
from perp_cli.errors import UserError
from perp_cli.store import Artifact, ArtifactStore
from perp_cli.store.kinds import KINDS


def _sections(store: ArtifactStore, artifact: Artifact, seen: set[str]) -> dict[str, Any]:
    """The config sections of ``artifact`` and (first) of its inputs, recursively."""
    merged: dict[str, Any] = {}
    for record in artifact.manifest.inputs:
        # A drive (a DTI's dti.drives) is data with a config of its own, not a stage's.
        if record.id in seen or record.kind == "drive" or not store.exists(record.kind, record.id):
            continue
        seen.add(record.id)
        upstream = store.open(record.kind, record.id, verify=False)
        merged.update(_sections(store, upstream, seen))
    for key, value in artifact.config.items():
        if isinstance(value, dict) and key in PerpConfig.model_fields:
            merged[key] = {**merged.get(key, {}), **value}
    return merged


def _render(value: Any) -> str:
    """A ``--set`` value (``perp_cli.config.text.parse_value`` reads it back)."""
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


def refuse_what_is_not_computed(artifact: Artifact) -> None:
    """One sentence for an artifact no stage computes from its config: the authors' imported
    PCP, a drive (recorded from a person), a tune (a search) and a report (a rendering)."""
    if artifact.kind == "pcp" and artifact.config.get("pcp", {}).get("source") == "authors":
        raise UserError(
            f"{artifact.id} is the authors' imported PCP, not a computation: there is "
            "nothing to rebuild (compare its source file with `perp import-pcp`)."
        )
    spec = KINDS[artifact.kind]
    if not spec.rebuilt:  # recorded (a drive), a search (a tune) or a rendering (a report)
        raise UserError(f"{artifact.id} is a {artifact.kind}: {spec.about}; {spec.instead}")


def stage_argv(cfg: PerpConfig, store: ArtifactStore, artifact: Artifact) -> list[str]:
    """The ``perp`` command that builds ``artifact`` under ``cfg``: the stage graph's own
    (``pipeline.argv`` of its node), as a plan line or a sweep runs it."""
    from perp_cli import pipeline
    from perp_cli.pipeline.runtime import Run

    node = pipeline.node_of(artifact.kind, artifact.config)
    return list(pipeline.argv(Run(cfg=cfg, store=store), node))


def expected_id(cfg: PerpConfig, store: ArtifactStore, artifact: Artifact) -> str:
    """The id the stage computes for ``artifact``'s node under ``cfg``: the artifact's own
    when ``cfg`` is the config it was built under."""
    from perp_cli import pipeline
    from perp_cli.pipeline.runtime import Run

    node = pipeline.node_of(artifact.kind, artifact.config)
    return pipeline.artifact_id(Run(cfg=cfg, store=store), node)
