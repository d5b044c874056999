"""``perp artifacts reproduce ID``: rebuild an artifact from its manifest and compare the bytes.

An id names a computation (its config, seed, code versions and inputs). Whether that
computation gives the same bytes elsewhere is a fact to measure, not to assume: this module
rebuilds the artifact in a scratch store and compares every data file with the original.

1. **The config.** A manifest keeps the config sections its stage hashes; its inputs'
   manifests keep theirs (a residual's PCP section lives in its PCP's manifest). Walking the
   inputs and merging their sections over perp's defaults gives a config under which the
   stage recomputes the very id (``config``); if it does not, the artifact cannot be rebuilt
   from what the store holds, and we say so instead of building something else.
2. **The rebuild.** The stage's own command runs in a fresh process (``python -m perp_cli``,
   ``--force`` into a scratch store) with the original store as a read-only layer, so its
   inputs are the original artifacts (``--inputs-too``: rebuilt as well, none taken from
   the store, and each rebuilt input is compared with the store's as the artifact is).
3. **The comparison** (``compare``). Per data file: identical bytes, or for each model
   tensor and each Parquet column the largest absolute and relative difference; for an
   eval, per policy, the rebuilt − original paired difference of its metrics with a t
   interval over the rollouts. Wall-clock fields and TensorBoard logs are not data and are
   skipped.

The verdict is ``identical``, ``within float tolerance`` (every difference ≤ ``RTOL``
relative) or ``diverged``; the exit codes are ``EXIT_CODES``. A rebuild that differs is
followed by why (``why``: the recorded environment against the rebuild's), and, asked,
by a verdict on behaviour (``behaviour``: the two artifacts on the same episodes or windows).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from perp_cli.config import EvalConfig
from perp_cli.errors import UserError
from perp_cli.runs.reproduce.compare import (  # noqa: F401  (the verdicts, for the package's users)
    BEHAVES_DIFFERENTLY,
    BEHAVES_SAME,
    DIVERGED,
    EXIT_CODES,
    IDENTICAL,
    RTOL,
    WITHIN,
    FileDiff,
    _worst,
    compare,
    compare_parquet,
    compare_tensors,
    eval_differences,
)
from perp_cli.runs.reproduce.config import (
    config_of,
    expected_id,
    refuse_what_is_not_computed,
    stage_argv,
)
from perp_cli.store import MANIFEST, Artifact, ArtifactStore, Manifest


@dataclass
class Outcome:
    """``verdict`` is the worst of the artifact's files and (``--inputs-too``) of each
    rebuilt input's, in ``inputs``; ``unmatched`` names inputs with no original to compare."""

    artifact_id: str
    kind: str
    verdict: str
    files: list[FileDiff]
    rebuilt_in: Path | None = None
    #: Why the rebuild differs (``why.explain``); empty when it is identical.
    reasons: list[str] = field(default_factory=list)
    #: The lines of the verdict on behaviour, when asked (``behaviour``).
    behaviour: list[str] = field(default_factory=list)
    behaviour_verdict: str | None = None
    inputs: list[Outcome] = field(default_factory=list)
    unmatched: list[str] = field(default_factory=list)

    def _files(self, role: str = "") -> list[str]:
        out = [f"{self.kind} {self.artifact_id}{role}:"]
        for diff in self.files:
            out.append(f"  {diff.name}: {diff.verdict}")
            out += [f"    {line}" for line in diff.lines]
        return out

    def report(self) -> str:
        out = []
        for upstream in self.inputs:  # in the order they were built
            out += upstream._files(" (an input, rebuilt)")
            out.append(f"  {upstream.artifact_id}: {upstream.verdict}")
        out += [f"{line} (not compared)" for line in self.unmatched]
        out += self._files()
        own = _worst([f.verdict for f in self.files])
        if self.inputs and own != self.verdict:
            out.append(f"  {self.artifact_id} itself: {own}")
        if self.reasons:
            out.append("  why it differs:")
            out += [f"    {line}" for line in self.reasons]
        if self.behaviour:
            out.append("  behaviour:")
            out += [f"    {line}" for line in self.behaviour]
        verdict = self.verdict
        if self.behaviour_verdict is not None:
            verdict += f"; {self.behaviour_verdict}"
        done = f" (with its {len(self.inputs)} rebuilt input(s))" if self.inputs else ""
        out.append(f"{self.artifact_id}{done}: {verdict}")
        return "\n".join(out)

    @property
    def exit_code(self) -> int:
        """The bytes' verdict's code, or ``BEHAVES_DIFFERENTLY``'s when behaviour was judged so."""
        if self.behaviour_verdict is not None and self.behaviour_verdict != BEHAVES_SAME:
            return EXIT_CODES[BEHAVES_DIFFERENTLY]
        return EXIT_CODES[self.verdict]


# --------------------------------------------------------------------------- the rebuild


def rebuild(
    store: ArtifactStore,
    artifact: Artifact,
    scratch: Path,
    inputs_too: bool = False,
    env: dict[str, str] | None = None,
    log: Callable[[str], None] = lambda line: None,
) -> Path:
    """Rebuild ``artifact`` into ``scratch``; the directory of the rebuilt copy."""
    refuse_what_is_not_computed(artifact)  # first: before any input is read
    cfg, sets = config_of(store, artifact)
    expected = expected_id(cfg, store, artifact)
    if expected != artifact.id:
        raise UserError(
            f"{artifact.id} cannot be rebuilt from its manifest: its config and inputs give "
            f"{expected} under this code (another code version made it, or an input is "
            "missing); check `perp versions check` and the store."
        )
    command = stage_argv(cfg, store, artifact)
    argv = [*command, "--artifacts", str(scratch), "--no-progress", "--force"]
    for item in sets:
        argv += ["--set", item]
    if artifact.manifest.seed is not None:
        argv += ["--seed", str(artifact.manifest.seed)]
    child = dict(os.environ, **(env or {}))
    if inputs_too:
        # An artifact with no inputs (a trained PCP) has nothing to build first, and its
        # command takes no --build-missing.
        if artifact.manifest.inputs:
            argv.append("--build-missing")
        child["PERP_SHIPPED_STORE"] = ""
    else:
        layers = [store.root, *store.read_only]
        child["PERP_SHIPPED_STORE"] = os.pathsep.join(str(p) for p in layers)
    log(f"rebuilding {artifact.id}: perp {' '.join(command)} (+ its config)")
    done = subprocess.run(
        [sys.executable, "-m", "perp_cli", *argv],
        env=child,
        capture_output=True,
        text=True,
    )
    rebuilt = scratch / artifact.kind / artifact.id
    if done.returncode != 0 or not rebuilt.is_dir():
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise UserError(
            f"rebuilding {artifact.id} failed (exit {done.returncode}): {' / '.join(tail)}"
        )
    return rebuilt


def reproduce(
    store: ArtifactStore,
    artifact_id: str,
    inputs_too: bool = False,
    keep: Path | None = None,
    env: dict[str, str] | None = None,
    log: Callable[[str], None] = lambda line: None,
    behaviour: bool = False,
    episodes: EvalConfig | None = None,
) -> Outcome:
    """Rebuild ``artifact_id`` and compare it with the store's (see the module); with
    ``behaviour``, judge it on ``episodes`` too (a policy's: an eval's protocol, None: the
    config's)."""
    from perp_cli.runs.reproduce import why

    artifact = store.get(artifact_id)
    if behaviour:
        from perp_cli.runs.reproduce import behaviour as judging

        judging.check_kind(artifact)  # before minutes of rebuilding
    with tempfile.TemporaryDirectory(prefix="perp-reproduce-") as scratch:
        root = keep if keep is not None else Path(scratch)
        rebuilt = rebuild(store, artifact, root, inputs_too, env, log)
        files = compare(artifact, rebuilt)
        inputs, unmatched = _compare_inputs(store, artifact, root) if inputs_too else ([], [])
        verdict = _worst([f.verdict for f in files] + [i.verdict for i in inputs])
        outcome = Outcome(artifact.id, artifact.kind, verdict, files, keep)
        outcome.inputs, outcome.unmatched = inputs, unmatched
        if _worst([f.verdict for f in files]) != IDENTICAL:
            # The rebuild's manifest was written by the process that computed it: it
            # records the environment its floats came from (pinned, in portable mode).
            made = Manifest.model_validate_json((rebuilt / MANIFEST).read_text(encoding="utf-8"))
            outcome.reasons = why.explain(artifact.manifest, made.environment)
        if behaviour:
            log(f"judging the behaviour of {artifact.id} against its rebuild")
            verdict, lines = judging.judge(store, artifact, root, episodes)
            outcome.behaviour_verdict, outcome.behaviour = verdict, lines
    return outcome


def _compare_inputs(
    store: ArtifactStore, artifact: Artifact, scratch: Path
) -> tuple[list[Outcome], list[str]]:
    """Each input of ``artifact``, all the way up, rebuilt in ``scratch`` (by
    ``--build-missing`` under the same ids: the artifact's id hashes theirs) against the
    store's; inputs first. An input the store does not hold (the shipped paper store leaves
    out its datasets) has nothing to be compared with, and is named instead."""
    outcomes: list[Outcome] = []
    unmatched: list[str] = []
    seen: set[str] = set()

    def walk(node: Artifact) -> None:
        for record in node.manifest.inputs:
            if record.id in seen:
                continue
            seen.add(record.id)
            if not store.exists(record.kind, record.id):
                unmatched.append(f"{record.kind} {record.id}: not in the store")
                continue
            original = store.open(record.kind, record.id)
            walk(original)
            rebuilt = scratch / record.kind / record.id
            if not rebuilt.is_dir():
                missing = FileDiff("(the artifact)", DIVERGED, ["not in the rebuilt store"])
                outcomes.append(Outcome(record.id, record.kind, DIVERGED, [missing]))
                continue
            files = compare(original, rebuilt)
            verdict = _worst([f.verdict for f in files])
            outcomes.append(Outcome(record.id, record.kind, verdict, files))

    walk(artifact)
    return outcomes, unmatched
