"""Write ``penetration/README.md`` from the shipped penetration store: no number in it is typed.

    python experiments/results/make_penetration_readme.py [--from STORE] [--log FILE]

``--from STORE`` first copies the study's artifacts from the store that ran it (every PCP,
DTI, residual and eval of the plan that no other shipped store holds; never datasets or
reports) and its job logs into ``penetration/``, and removes what the plan no longer names;
``--log`` is the output of ``perp study`` (copied to ``penetration/logs/study.log``).

The penetration tables are ``perp report --claims experiments/penetration.toml --format
markdown``, run as a user would (the shipped stores as read-only layers), so the README's
tables and the command's output are the same bytes. Then, per ego, what grows with the
number of advised cars k and what does not (each learned policy's and baseline's paired
difference to no advice at every k, with its verdict, and its collisions), the speed
against k, a time–space diagram at the largest k, the store's size, which mode built it
(``reproduce.why.store_mode``) and the hand-written account in ``penetration/NOTES.md``.
"""

from __future__ import annotations

import argparse
import functools
import shutil
import sys
from pathlib import Path

import pandas as pd
from make_claims_readme import size_of, study_markdown  # this folder's, shared

from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import Run, open_store
from perp_cli.policies.osl import equilibrium_speed
from perp_cli.report.builders import bootstrap_resamples
from perp_cli.report.figures import speed_vs_advised, time_space, time_space_title
from perp_cli.report.penetration import penetration_summary
from perp_cli.report.tables import display_name, paired_differences, policy_rank
from perp_cli.runs import study
from perp_cli.runs.reproduce.why import store_mode
from perp_cli.stages.evaluate import ROLLOUTS_FILE, TRAJECTORIES_FILE
from perp_cli.store import ArtifactStore

RESULTS = Path(__file__).resolve().parent
STORE = RESULTS / "penetration"
STUDY_FILE = RESULTS.parent / "penetration.toml"
SHIPPED_KINDS = ("pcp", "dti", "residual", "eval")


@functools.cache
def _read(path: Path) -> pd.DataFrame:
    """A Parquet table of the store, read once however many sections use it (never
    modified by them)."""
    return pd.read_parquet(path)


def _evals(run: Run, spec: study.Study, jobs: list, ego, k: int, delta: int) -> list:
    prefix = f"{study.prefix(ego, k)}/"
    return [
        run.store.open("eval", j.artifact_id)
        for j in jobs
        if j.kind == "eval" and j.delta == delta and j.key.startswith(prefix)
    ]


def growth(run: Run, spec: study.Study, jobs: list, ego, delta: int) -> tuple[str, pd.DataFrame]:
    """Per policy, the paired difference to no advice at every k (mean, verdict) and the
    collisions: a markdown table, and the summary behind the figure."""
    by_k = {
        k: pd.concat(
            [_read(a.file(ROLLOUTS_FILE)) for a in _evals(run, spec, jobs, ego, k, delta)],
            ignore_index=True,
        )
        for k in spec.advised
    }
    e = run.cfg.eval
    configs = [a.config for k in spec.advised for a in _evals(run, spec, jobs, ego, k, delta)]
    resamples = bootstrap_resamples(e.bootstrap_resamples, configs)
    summary, diffs = penetration_summary(
        by_k, confidence=e.confidence, resamples=resamples, seed=run.cfg.seed
    )
    head = "| policy | " + " | ".join(f"k = {k}" for k in spec.advised) + " |"
    lines = [head, "|---|" + "---|" * len(spec.advised)]
    for policy in sorted(set(summary["policy"]), key=policy_rank):
        cells = []
        for k in spec.advised:
            row = summary.loc[(summary.policy == policy) & (summary.advised == k)]
            diff = (
                diffs.loc[(diffs.policy == policy) & (diffs.advised == k)] if len(diffs) else diffs
            )
            crashes = f"{int(row.collisions.iloc[0])}/{int(row.n_rollouts.iloc[0])} crashed"
            if policy == "human" or diff.empty:
                cells.append(f"{row.avg_speed_mean.iloc[0]:.3f} m/s, {crashes}")
            else:
                d = diff.iloc[0]
                cells.append(f"{d.mean_diff:+.3f} ({d.verdict}), {crashes}")
        lines.append(f"| {display_name(policy)} | " + " | ".join(cells) + " |")
    return "\n".join(lines), summary


def per_seed(run: Run, spec: study.Study, jobs: list, ego, delta: int) -> str:
    """Per learned policy and k, each training seed's paired difference to no advice (its
    50 pairs alone, with its verdict): whether the pooled verdict holds seed by seed."""
    e = run.cfg.eval
    configs = [a.config for k in spec.advised for a in _evals(run, spec, jobs, ego, k, delta)]
    resamples = bootstrap_resamples(e.bootstrap_resamples, configs)
    stats = {"confidence": e.confidence, "resamples": resamples, "seed": run.cfg.seed}
    cells: dict[tuple[str, int], list[str]] = {}
    for k in spec.advised:
        mine = [j for j in jobs if j.kind == "eval" and j.delta == delta
                and j.key.startswith(f"{study.prefix(ego, k)}/")]  # fmt: skip
        rollouts = {j.key: _read(run.store.open("eval", j.artifact_id).file(ROLLOUTS_FILE))
                    for j in mine}  # fmt: skip
        human = pd.concat(r.loc[r.policy == "human"] for r in rollouts.values())
        for j in sorted((j for j in mine if "/baselines-" not in j.key), key=lambda j: j.seed):
            pairs = pd.concat([human, rollouts[j.key]], ignore_index=True)
            for d in paired_differences(pairs, baseline="human", **stats).to_dict("records"):
                cells.setdefault((d["policy"], k), []).append(
                    f"s{j.seed} {d['mean_diff']:+.3f} ({d['verdict']})"
                )
    lines = ["| policy | " + " | ".join(f"k = {k}" for k in spec.advised) + " |",
             "|---|" + "---|" * len(spec.advised)]  # fmt: skip
    for policy in sorted({p for p, _ in cells}, key=policy_rank):
        row = ("<br>".join(cells.get((policy, k), ["–"])) for k in spec.advised)
        lines.append(f"| {display_name(policy)} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def diagram(run: Run, spec: study.Study, jobs: list, ego, delta: int) -> str | None:
    """No advice, the PCP and PeRP at the largest k on seed 0's rollout 0 (one episode)."""
    k = max(spec.advised)
    frames, rollouts = [], []
    for artifact in _evals(run, spec, jobs, ego, k, delta):
        if not any(f.path == TRAJECTORIES_FILE for f in artifact.manifest.files):
            continue
        seed = artifact.config.get("seed")
        if seed not in (None, spec.seeds[0]) and "human" not in artifact.config["policies"]:
            continue
        trajectories = pd.read_parquet(artifact.file(TRAJECTORIES_FILE))
        frames.append(trajectories.loc[trajectories.policy.isin(("human", "pcp", "perp"))])
        rollouts.append(_read(artifact.file(ROLLOUTS_FILE)))
    if not frames:
        return None
    cfg = study.ego_run(run, spec, ego, k).cfg
    from perp_cli.sim.network import advised_indices

    name = f"time_space_{ego.name}_k{k}_d{delta}.png"
    title = time_space_title(delta, cfg.eval.trajectory_rollout, pd.concat(rollouts))
    time_space(
        pd.concat(frames, ignore_index=True).drop_duplicates(["policy", "step", "vehicle"]),
        STORE / "figures" / name,
        cfg.scenario.circumference,
        f"{ego.name}, k = {k}: {title}",
        step_length=cfg.scenario.step_length,
        advised=tuple(advised_indices(cfg.scenario.num_vehicles, k)[1:]),
    )
    return f"![{ego.name}, k = {k}](figures/{name})"


def copy_study(source: Path, jobs: list, log: Path | None) -> None:
    """The plan's shipped kinds from ``source`` (what another shipped store holds stays
    there: the one-car PCPs and datasets of the claims study), its job logs and ``log``."""
    wanted = [(j.kind, j.artifact_id) for j in jobs if j.kind in SHIPPED_KINDS]
    for kind, aid in wanted:
        if (source / kind / aid).is_dir() and not (STORE / kind / aid).exists():
            shutil.copytree(source / kind / aid, STORE / kind / aid)
    if (source / "logs" / "study" / "penetration").is_dir():
        shutil.copytree(
            source / "logs" / "study" / "penetration", STORE / "logs" / "jobs", dirs_exist_ok=True
        )
    if log is not None:
        (STORE / "logs").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(log, STORE / "logs" / "study.log")


def prune_unplanned(jobs: list) -> list[str]:
    """Remove what the study's plan no longer names (an eval whose code version moved on):
    the shipped store holds exactly the plan's artifacts. The ids removed."""
    wanted = {(j.kind, j.artifact_id) for j in jobs}
    removed = []
    for kind in SHIPPED_KINDS:
        for path in sorted((STORE / kind).glob("*")):
            if (kind, path.name) not in wanted:
                shutil.rmtree(path)
                removed.append(path.name)
    return removed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="source", type=Path, help="the store that ran the study")
    parser.add_argument("--log", type=Path, help="the output of `perp study` to ship")
    parser.add_argument("--quick", action="store_true", help="the study's --quick grid (a try)")
    args = parser.parse_args()
    spec = study.load(STUDY_FILE, quick=args.quick)
    STORE.mkdir(exist_ok=True)
    run = Run(cfg=resolve_config(), store=open_store(STORE, shipped=True))
    jobs = study.plan(run, spec)
    if args.source is not None:
        copy_study(args.source, jobs, args.log)
        if not args.quick:  # a quick plan names few of the full store's artifacts
            for name in prune_unplanned(jobs):
                print(f"removed {name}: the plan no longer names it", file=sys.stderr)
    (STORE / "figures").mkdir(exist_ok=True)
    notes = STORE / "NOTES.md"
    per_ego = []
    for ego in spec.egos:
        for delta in spec.deltas:
            table, summary = growth(run, spec, jobs, ego, delta)
            optimal = equilibrium_speed(study.ego_run(run, spec, ego).cfg.scenario)
            figure = f"speed_vs_advised_{ego.name}_d{delta}.png"
            speed_vs_advised(summary, STORE / "figures" / figure, optimal)
            per_ego += [
                f"### {ego.name}, δ = {delta}",
                "",
                "Paired difference of the fleet's average speed to no advice at the same k "
                "(m/s; verdict from its 95% bootstrap CI, training seeds pooled), and the "
                "rollouts with a crash; no advice's own row is its speed.",
                "",
                table,
                "",
                "Each training seed alone (s0, s1, …: its 50 pairs with the same no-advice "
                "rollouts, m/s, with its verdict):",
                "",
                per_seed(run, spec, jobs, ego, delta),
                "",
                f"![speed against k, {ego.name}](figures/{figure})",
                "",
                diagram(run, spec, jobs, ego, delta) or "",
                "",
            ]
    parts = [
        f"# Several advised drivers: k ∈ {{{', '.join(map(str, spec.advised))}}} on "
        f"{len(spec.egos)} egos, {len(spec.seeds)} training seeds",
        "",
        "Generated by `python experiments/results/make_penetration_readme.py` from this store. "
        "Made by",
        "",
        "```bash",
        "perp study experiments/penetration.toml --jobs 2",
        "```",
        "",
        f"{len(jobs)} jobs: per ego (`experiments/egos/`), count k of advised cars and training "
        "seed a PCP, a dataset, a DTI and PeRP at δ = 20, trained on the twin with the fast "
        "TRPO update and a row per advised car (`experiments/claims-config.toml`, "
        "`experiments/penetration-config.toml`); per seed and k a SUMO eval of the PCP and "
        "PeRP with every advised car running the policy, and per ego and k one SUMO eval of "
        "no advice, OSL and FollowerStopper (each advised car running the controller) on the "
        "same 50 episodes. k = 1's PCPs and datasets are the claims study's "
        "(`experiments/results/claims/`, the same ids). Datasets and per-eval reports are "
        f"not shipped; the store is {size_of(STORE)}.",
        "",
        "## How it reproduces",
        "",
        store_mode(ArtifactStore(STORE).manifests()),
        "",
        notes.read_text() if notes.is_file() else "",
        "",
        "## The penetration tables",
        "",
        "`perp report --claims experiments/penetration.toml --format markdown` prints exactly "
        "this:",
        "",
        study_markdown(STUDY_FILE, args.quick),
        "## What grows with k",
        "",
        *per_ego,
    ]
    (STORE / "README.md").write_text("\n".join(parts))
    print(f"wrote {STORE / 'README.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
