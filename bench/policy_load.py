"""How long loading a trained policy takes: perp's way against SB3's ``TRPO.load``.

perp's way (``pcp.load``, ``residual.load``) reads the zip's ``policy.pth`` with
``torch.load(weights_only=True)`` and builds the numpy actor from the manifest's config;
the old way was ``MLPActor.from_sb3(TRPO.load(zip))``, which unpickles the zip's ``data``
member and builds a whole SB3 model first. Both are timed in the same run, on the same
artifacts (opened, and their hashes checked, once beforehand), in alternating order so
that neither gets the warmer cache, after one untimed load of each (imports, first-call
costs). Prints, per kind, the median load time of each way and their ratio (old / new).

The old way runs whatever a zip's ``data`` member holds: point it at a store you trust
(the shipped one, by default). Usage:

    python bench/policy_load.py [--store experiments/results/paper] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from perp_cli.policies import pcp, residual
from perp_cli.policies.mlp import MLPActor
from perp_cli.store import ArtifactStore


def _old(artifact):
    from sb3_contrib import TRPO

    return MLPActor.from_sb3(TRPO.load(artifact.file("model.zip"), device="cpu"))


def _new(artifact):
    return (pcp if artifact.kind == "pcp" else residual).load(artifact)


def _seconds(load, artifact) -> float:
    started = time.perf_counter()
    load(artifact)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--store", default="experiments/results/paper")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    store = ArtifactStore(args.store)
    print(f"store {args.store}, {args.repeats} rounds, median per load")
    print(f"{'kind':<9} {'artifacts':>9} {'new (ms)':>9} {'old TRPO.load (ms)':>19} {'old/new':>8}")
    for kind in ("pcp", "residual"):
        artifacts = [a for a in store.find(kind) if a.config.get("source") != "authors"]
        if not artifacts:
            continue
        _new(artifacts[0]), _old(artifacts[0])  # imports and first-call costs, untimed
        new, old = [], []
        for round_ in range(args.repeats):
            for artifact in artifacts:
                pair = [(_new, new), (_old, old)]
                for load, times in pair if round_ % 2 == 0 else pair[::-1]:
                    times.append(_seconds(load, artifact))
        new_ms, old_ms = statistics.median(new) * 1e3, statistics.median(old) * 1e3
        ratio = old_ms / new_ms
        print(f"{kind:<9} {len(artifacts):>9} {new_ms:>9.2f} {old_ms:>19.2f} {ratio:>7.1f}×")


if __name__ == "__main__":
    main()
