"""Write ``claims/README.md`` from the shipped claims store: no number in it is typed.

    python experiments/results/make_claims_readme.py [--from STORE] [--log FILE]

``--from STORE`` first copies the study's artifacts from the store that ran it (every
PCP, DTI, residual and eval of the plan, never its datasets or reports) and its job logs
into ``claims/``; ``--log`` is the output of ``perp study`` (copied to
``claims/logs/study.log``).

The claims table is ``perp report --claims experiments/claims.toml --format markdown``,
run as a user would (the shipped stores as read-only layers), so the README's table and the
command's output are the same bytes. Then per ego the tables over training seeds
(``perp_cli.study.ego_tables``), time–space diagrams of no advice, the PCP and PeRP on
seed 0's δ = 20 rollout 0 (the same episode in all three), the study's wall time per job
kind from its log, the store's size, which mode built it (``reproduce.why.store_mode``) and the
hand-written account in ``claims/NOTES.md``.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import pandas as pd

from perp_cli import study
from perp_cli.config import resolve_config
from perp_cli.report.figures import time_space, time_space_title
from perp_cli.reproduce.why import store_mode
from perp_cli.runtime import Run, open_store
from perp_cli.stages.evaluate import ROLLOUTS_FILE, TRAJECTORIES_FILE
from perp_cli.store import ArtifactStore

RESULTS = Path(__file__).resolve().parent
CLAIMS = RESULTS / "claims"
STUDY_FILE = RESULTS.parent / "claims.toml"
FIGURE_DELTA = 20


def study_markdown(study_file: Path, quick: bool = False, store: Path | None = None) -> str:
    """``perp report --claims STUDY --format markdown`` as a user runs it: the shipped stores
    as read-only layers under an empty store of the user's (or ``store``, a try's). Every
    store README of this folder prints its tables with it, so they are the command's bytes."""
    with tempfile.TemporaryDirectory() as empty:
        done = subprocess.run(
            ["perp", "report", "--claims", str(study_file), "--format", "markdown",
             "--artifacts", str(store or empty), *(["--quick"] if quick else [])],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
    return done.stdout


def diagrams(run: Run, spec: study.Study, jobs: list) -> list[str]:
    """One figure per ego: no advice (the baselines' eval), PCP and PeRP (seed 0's eval)."""
    out = []
    figures = CLAIMS / "figures"
    figures.mkdir(exist_ok=True)
    for ego in spec.egos:
        wanted = {f"{ego.name}/eval-d{FIGURE_DELTA}-s{spec.seeds[0]}": ("pcp", "perp"),
                  f"{ego.name}/baselines-d{FIGURE_DELTA}": ("human",)}  # fmt: skip
        frames, rollouts = [], []
        for job in jobs:
            if job.key in wanted:
                artifact = run.store.open("eval", job.artifact_id)
                trajectories = pd.read_parquet(artifact.file(TRAJECTORIES_FILE))
                frames.append(trajectories.loc[trajectories.policy.isin(wanted[job.key])])
                rollouts.append(pd.read_parquet(artifact.file(ROLLOUTS_FILE)))
        if not frames:
            continue
        cfg = study.ego_run(run, spec, ego).cfg
        name = f"time_space_{ego.name}_d{FIGURE_DELTA}.png"
        title = time_space_title(
            FIGURE_DELTA, cfg.eval.trajectory_rollout, pd.concat(rollouts, ignore_index=True)
        )
        time_space(
            pd.concat(frames, ignore_index=True),
            figures / name,
            cfg.scenario.circumference,
            f"{ego.name}: {title}",
            step_length=cfg.scenario.step_length,
        )
        out.append(f"![{ego.name}](figures/{name})")
    return out


def job_times(log: Path, keys: set[str]) -> str:
    """The study's wall time per job kind, from the lines `perp study` printed (the jobs of
    the shipped grid only: a run stopped part-way may have built others)."""
    if not log.is_file():
        return f"(no study log at {log})"
    text = log.read_text()
    walls: dict[str, list[float]] = defaultdict(list)
    for key, seconds in re.findall(r"^(\S+): built \S+ in ([0-9.]+) s$", text, re.M):
        if key not in keys:
            continue
        kind = re.sub(r"-d\d+.*$|-s\d+$", "", key.split("/", 1)[1])
        walls[kind].append(float(seconds))
    pattern = r"^study \S+: (\d+) jobs \((\d+) cached, (\d+) built\) in ([0-9.]+) s"
    total = re.findall(pattern, text, re.M)
    lines = ["| job | count | mean (s) | max (s) | sum (min) |", "|---|---|---|---|---|"]
    for kind, values in sorted(walls.items()):
        lines.append(
            f"| {kind} | {len(values)} | {sum(values) / len(values):.1f} | {max(values):.1f} | "
            f"{sum(values) / 60:.1f} |"
        )
    if total:
        _, cached, built, seconds = total[-1]
        lines += ["", f"Wall time of the last run: {float(seconds) / 3600:.2f} h for {built} "
                  f"jobs built ({cached} cached) on 2 lanes of a 2-core machine."]  # fmt: skip
    lines += ["", "Each job's wall time as `perp study` printed it, two jobs at a time; a "
              "job's own compute is in its manifest (`metrics.wall_seconds`)."]  # fmt: skip
    return "\n".join(lines)


SHIPPED_KINDS = ("pcp", "dti", "residual", "eval")


def copy_study(source: Path, jobs: list, log: Path | None) -> None:
    """The plan's shipped kinds from ``source`` into ``claims/`` (what is there stays)."""
    for job in jobs:
        if job.kind not in SHIPPED_KINDS:
            continue
        target = CLAIMS / job.kind / job.artifact_id
        if not target.exists():
            shutil.copytree(source / job.kind / job.artifact_id, target)
    logs = source / "logs" / "study" / "claims"
    if logs.is_dir():
        shutil.copytree(logs, CLAIMS / "logs" / "jobs", dirs_exist_ok=True)
    if log is not None:
        (CLAIMS / "logs").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(log, CLAIMS / "logs" / "study.log")


def size_of(path: Path) -> str:
    total = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return f"{total / 2**20:.1f} MiB"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="source", type=Path, help="the store that ran the study")
    parser.add_argument("--log", type=Path, help="the output of `perp study` to ship")
    args = parser.parse_args()
    spec = study.load(STUDY_FILE)
    run = Run(cfg=resolve_config(), store=open_store(CLAIMS, shipped=True))
    jobs = study.plan(run, spec)
    if args.source is not None:
        copy_study(args.source, jobs, args.log)
    notes = CLAIMS / "NOTES.md"
    parts = [
        f"# The paper's claims, on {len(spec.egos)} egos and {len(spec.seeds)} training seeds",
        "",
        "Generated by `python experiments/results/make_claims_readme.py` from this store. Made by",
        "",
        "```bash",
        "perp study experiments/claims.toml --jobs 2",
        "```",
        "",
        f"{len(jobs)} jobs: per ego (`experiments/egos/`) and training seed a PCP, two "
        "datasets, a DTI, V-RP, TA-RP and PeRP at δ = 20 and 50, trained on the twin with "
        "the fast TRPO update (`experiments/claims-config.toml`); per seed and δ a SUMO eval "
        "of those four, and per ego and δ one SUMO eval of the baselines (no advice, OSL, "
        "FollowerStopper, PI-Sat) on the same 50 episodes. The datasets and per-eval reports "
        f"are not shipped; the store is {size_of(CLAIMS)}. `perp artifacts show ID` gives each "
        "artifact's config, seeds, code versions and commit.",
        "",
        "## How it reproduces",
        "",
        store_mode(ArtifactStore(CLAIMS).manifests()),
        "",
        notes.read_text() if notes.is_file() else "",
        "",
        "## The claims table",
        "",
        "`perp report --claims experiments/claims.toml --format markdown` prints exactly this:",
        "",
        study_markdown(STUDY_FILE),
        "## Per ego, over training seeds",
        "",
        study.ego_tables(run, spec, jobs),
        f"## Time–space diagrams, δ = {FIGURE_DELTA}, training seed {spec.seeds[0]}",
        "",
        "The same episode (rollout 0: seed and driver in the title) under no advice, the PCP "
        "and PeRP; the advised car in black.",
        "",
        *diagrams(run, spec, jobs),
        "",
        "## Wall time",
        "",
        job_times(CLAIMS / "logs" / "study.log", {job.key for job in jobs}),
        "",
    ]
    (CLAIMS / "README.md").write_text("\n".join(parts))
    print(f"wrote {CLAIMS / 'README.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
