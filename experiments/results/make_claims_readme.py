"""Write ``claims/README.md`` from the shipped claims store: no number in it is typed.

    python experiments/results/make_claims_readme.py [--study NAME] [--from STORE] [--log FILE]

``--study NAME`` is the study of ``experiments/NAME.toml`` shipped in ``NAME/``: ``claims``
(the paper's recipe, the default) or ``claims-tuned`` (the tuned PCP recipe).

``--from STORE`` first copies the study's artifacts from the store that ran it (every
PCP, DTI, residual and eval of the plan, never its datasets or reports) and its job logs
into ``claims/``; ``--log`` is the output of ``perp study`` (copied to
``claims/logs/`` under its own name: ``study.log`` for the first build, ``study-*.log`` for
a later one on top of it).

The claims table is ``perp report --claims experiments/claims.toml --format markdown``,
run as a user would (the shipped stores as read-only layers), so the README's table and the
command's output are the same bytes. Then per ego the tables over training seeds
(``perp_cli.runs.study.ego_tables``), time–space diagrams of no advice, the PCP and PeRP on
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

from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import Run, open_store
from perp_cli.report.figures import time_space, time_space_title
from perp_cli.runs import study
from perp_cli.runs.reproduce.why import store_mode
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


def wanted_trajectories(run: Run, jobs: list, wanted: dict[str, tuple[str, ...]]):
    """The trajectories of the policies ``wanted`` names per job key, and those evals'
    rollouts (for the diagram's title), each concatenated (empty frames if none)."""
    frames, rollouts = [pd.DataFrame()], [pd.DataFrame()]
    for job in jobs:
        if job.key in wanted:
            artifact = run.store.open("eval", job.artifact_id)
            trajectories = pd.read_parquet(artifact.file(TRAJECTORIES_FILE))
            frames.append(trajectories.loc[trajectories.policy.isin(wanted[job.key])])
            rollouts.append(pd.read_parquet(artifact.file(ROLLOUTS_FILE)))
    return pd.concat(frames, ignore_index=True), pd.concat(rollouts, ignore_index=True)


def diagrams(run: Run, spec: study.Study, jobs: list) -> list[str]:
    """One figure per ego: no advice (the baselines' eval), PCP and PeRP (seed 0's eval)."""
    out = []
    figures = CLAIMS / "figures"
    figures.mkdir(exist_ok=True)
    for ego in spec.egos:
        wanted = {f"{ego.name}/eval-d{FIGURE_DELTA}-s{spec.seeds[0]}": ("pcp", "perp"),
                  f"{ego.name}/baselines-d{FIGURE_DELTA}": ("human",)}  # fmt: skip
        frames, rollouts = wanted_trajectories(run, jobs, wanted)
        if frames.empty:
            continue
        cfg = study.ego_run(run, spec, ego).cfg
        name = f"time_space_{ego.name}_d{FIGURE_DELTA}.png"
        title = time_space_title(FIGURE_DELTA, cfg.eval.trajectory_rollout, rollouts)
        time_space(
            frames,
            figures / name,
            cfg.scenario.circumference,
            f"{ego.name}: {title}",
            step_length=cfg.scenario.step_length,
        )
        out.append(f"![{ego.name}](figures/{name})")
    return out


LANES = 2


def _walls(text: str, keys: set[str]) -> dict[str, list[float]]:
    """Per job kind (pcp, dataset, dti, perp, …, eval), the wall seconds of each job built."""
    walls: dict[str, list[float]] = defaultdict(list)
    # A key may hold spaces (a robustness study's cells: "human-gap/2 lanes, 40 cars/…").
    for key, seconds in re.findall(r"^(.+?): built \S+ in ([0-9.]+) s$", text, re.M):
        if key in keys:
            walls[_kind(key)].append(float(seconds))
    return walls


def _kind(key: str) -> str:
    job = key.rsplit("/", 1)[1]
    return "eval" if job.startswith("baselines-") else re.sub(r"-d\d+.*$|-s\d+$", "", job)


def job_times(logs: list[Path], keys: set[str]) -> str:
    """Per build of the store (one log each, oldest first), its wall time per job kind from
    the lines `perp study` printed (the jobs of the shipped grid only: a run stopped part-way
    may have built others); then the whole plan from an empty store, projected from the last
    build's mean per kind (the current code on this machine) as the plan's jobs of each kind
    times that mean, over the lanes."""
    out = []
    walls: dict[str, list[float]] = {}
    for log in logs:
        text = log.read_text()
        walls = _walls(text, keys)
        lines = [f"### `logs/{log.name}`", "", "| job | count | mean (s) | max (s) | sum (min) |",
                 "|---|---|---|---|---|"]  # fmt: skip
        for kind, values in sorted(walls.items()):
            lines.append(
                f"| {kind} | {len(values)} | {sum(values) / len(values):.1f} | "
                f"{max(values):.1f} | {sum(values) / 60:.1f} |"
            )
        pattern = r"^study \S+: (\d+) jobs \((\d+) cached, (\d+) built\) in ([0-9.]+) s"
        total = re.findall(pattern, text, re.M)
        if total:
            _, cached, built, seconds = total[-1]
            minutes = float(seconds) / 60
            lines += ["", f"Wall time of this run: {minutes:.1f} min for {built} jobs built "
                      f"({cached} cached) on {LANES} lanes of a 2-core machine."]  # fmt: skip
        out.append("\n".join(lines))
    if not out:
        return "(no study log in logs/)"
    counts: dict[str, int] = defaultdict(int)
    for key in keys:
        counts[_kind(key)] += 1
    projected = sum(n * sum(walls[k]) / len(walls[k]) for k, n in counts.items() if walls.get(k))
    unknown = sorted(k for k in counts if not walls.get(k))
    out.append(
        f"From an empty store, the whole plan ({len(keys)} jobs) would take about "
        f"{projected / LANES / 60:.0f} min on {LANES} lanes: each kind's count in the plan "
        f"times its mean in the last build, over the lanes (a lane's wait for the other's "
        f"inputs is not counted: the plan starts each seed's PCPs first, so there is little)"
        + (f"; no timing for {', '.join(unknown)}." if unknown else ".")
    )
    out.append("Each job's wall time as `perp study` printed it, two jobs at a time; a "
               "job's own compute is in its manifest (`metrics.wall_seconds`).")  # fmt: skip
    return "\n\n".join(out)


def study_logs() -> list[Path]:
    """The builds' logs, the first build's (``study.log``) first, then by name."""
    logs = CLAIMS / "logs"
    later = sorted(p for p in logs.glob("study-*.log"))
    return [p for p in (logs / "study.log", *later) if p.is_file()]


SHIPPED_KINDS = ("pcp", "dti", "residual", "eval")


def copy_study(source: Path, jobs: list, log: Path | None) -> None:
    """The plan's shipped kinds from ``source`` into ``claims/`` (what is there stays)."""
    for job in jobs:
        if job.kind not in SHIPPED_KINDS:
            continue
        target = CLAIMS / job.kind / job.artifact_id
        if not target.exists():
            shutil.copytree(source / job.kind / job.artifact_id, target)
    logs = source / "logs" / "study" / STUDY_FILE.stem
    # A job's log from an earlier build stays: a later one that rebuilt a dataset (never
    # shipped) does not overwrite the log of the build that shipped what stands on it.
    for path in sorted(logs.rglob("*")) if logs.is_dir() else ():
        target = CLAIMS / "logs" / "jobs" / path.relative_to(logs)
        if path.is_file() and not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, target)
    if log is not None:
        (CLAIMS / "logs").mkdir(parents=True, exist_ok=True)
        # A later build's log goes beside the first's, under its own name (study-*.log).
        shutil.copyfile(log, CLAIMS / "logs" / log.name)


def configs_text(spec: study.Study) -> str:
    """The study's shared configs as the README names them: `experiments/claims-config.toml`."""
    names = [f"`{path.relative_to(RESULTS.parent.parent)}`" for path in spec.configs]
    return ", ".join(names)


def size_of(path: Path) -> str:
    total = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return f"{total / 2**20:.1f} MiB"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="source", type=Path, help="the store that ran the study")
    parser.add_argument("--log", type=Path, help="the output of `perp study` to ship")
    parser.add_argument("--study", default="claims", help="claims | claims-tuned")
    args = parser.parse_args()
    global CLAIMS, STUDY_FILE  # every function here reads the one study this run writes
    CLAIMS, STUDY_FILE = RESULTS / args.study, RESULTS.parent / f"{args.study}.toml"
    if not STUDY_FILE.is_file():
        raise SystemExit(f"no study file {STUDY_FILE}")
    spec = study.load(STUDY_FILE)
    run = Run(cfg=resolve_config(), store=open_store(CLAIMS, shipped=True))
    jobs = study.plan(run, spec)
    if args.source is not None:
        copy_study(args.source, jobs, args.log)
    notes = CLAIMS / "NOTES.md"
    parts = [
        f"# The paper's claims, on {len(spec.egos)} egos and {len(spec.seeds)} training seeds"
        + ("" if args.study == "claims" else f" ({args.study})"),
        "",
        "Generated by `python experiments/results/make_claims_readme.py"
        + ("" if args.study == "claims" else f" --study {args.study}")
        + "` from this store. Made by",
        "",
        "```bash",
        f"perp study experiments/{STUDY_FILE.name} --jobs 2",
        "```",
        "",
        f"{len(jobs)} jobs: per ego (`experiments/egos/`) and training seed a PCP, two "
        "datasets, a DTI, V-RP, TA-RP and PeRP at δ = 20 and 50, trained on the twin with "
        f"the fast TRPO update ({configs_text(spec)}); per seed and δ a SUMO eval "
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
        f"`perp report --claims experiments/{STUDY_FILE.name} --format markdown` prints "
        "exactly this:",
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
        job_times(study_logs(), {job.key for job in jobs}),
        "",
    ]
    (CLAIMS / "README.md").write_text("\n".join(parts))
    print(f"wrote {CLAIMS / 'README.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
