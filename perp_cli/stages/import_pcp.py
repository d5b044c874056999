"""``perp import-pcp DIR``: the authors' released PCPs as ``pcp`` artifacts.

Each ``hc_<δ>/model-<N>.pth`` of the release becomes the PCP of hold length δ under
``pcp.source = "authors"``, so that collect, train-perp and eval stand on it exactly as on a
PCP perp trained. The manifest records where the weights came from (the file, its sha256,
the release's config.yaml). The authors' code carries no licence: perp never ships these
weights; the artifacts live in the user's own store only.

An imported PCP's id depends on its hold length alone (nothing in perp's config made it), so
a second import with other weights under the same id is refused unless ``--force``; then
everything built on the old weights is stale and is rebuilt or refused, never served.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import Run
from perp_cli.stages import train_pcp
from perp_cli.stages.common import build
from perp_cli.store import Artifact

RELEASE_CONFIG_FILE = "release_config.yaml"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def import_pcps(run: Run, directory: Path, deltas: list[int] | None = None) -> list[Artifact]:
    """Import the release's PCP of each of ``deltas`` (every δ it holds, by default)."""
    from perp_cli.policies import authors

    if run.cfg.pcp.source != "authors":
        raise UserError("import-pcp makes PCPs for pcp.source = 'authors' only.")
    release = authors.find_release(directory)
    wanted = deltas or sorted(release)
    missing = [d for d in wanted if d not in release]
    if missing:
        raise UserError(
            f"{directory} has no hc_{missing[0]}/ (it holds δ = "
            f"{', '.join(map(str, sorted(release)))}): pass --delta with one of those."
        )
    return [_import_one(run, delta, release[delta]) for delta in wanted]


def _import_one(run: Run, delta: int, checkpoint: Path) -> Artifact:
    from perp_cli.policies import authors

    weights = authors.read_checkpoint(checkpoint)  # refuses a bad file before any write
    source_sha = _sha256(checkpoint)
    aid = train_pcp.pcp_id(run, delta)
    if run.store.exists("pcp", aid) and not run.force:
        held = run.store.open("pcp", aid)
        if held.manifest.metrics.get("source_sha256") != source_sha:
            raise UserError(
                f"pcp {aid} already holds other imported weights "
                f"({held.manifest.metrics.get('source_file')}): pass --force to replace them "
                "(what was built on the old ones is then rebuilt, never reused)."
            )
        run.log(f"cached: pcp {aid} (the same weights)")
        return held

    def make(target: Path) -> dict:
        authors.save_weights(weights, target / authors.WEIGHTS_FILE)
        release_config = checkpoint.parent / "config.yaml"
        if release_config.is_file():
            shutil.copyfile(release_config, target / RELEASE_CONFIG_FILE)
        return {
            "source": "authors",
            "source_file": str(checkpoint.resolve()),
            "source_sha256": source_sha,
        }

    artifact, _ = build(run, "pcp", aid, train_pcp.pcp_config(run, delta), [], make)
    run.log(f"imported pcp {aid} from {checkpoint}")
    return artifact
