"""Write ``headroom/README.md`` from the shipped headroom store: no number in it is typed.

    python experiments/results/make_headroom_readme.py [--log FILE] [--quick]

The study is built in place (``perp study experiments/headroom.toml --jobs 2 --artifacts
experiments/results/headroom``); this script first keeps only what ships (the plan's evals
and the job logs: never the per-eval reports or the locks a build leaves) and copies
``--log``, the output of ``perp study``, to ``headroom/logs/study.log``.

The headroom tables are ``perp report --claims experiments/headroom.toml --format markdown``,
run as a user would (the shipped stores as read-only layers), so the README's tables and the
command's output are the same bytes. Then, per ego, a heatmap of each advice's gain over no
advice (driver cell × k), and where advice could help and where it could not, read off the
same gains; which mode built the store (``reproduce.why.store_mode``) and its size.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import pandas as pd
from make_claims_readme import size_of, study_markdown  # this folder's, shared

from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import Run, open_store
from perp_cli.report.figures import headroom_heatmap
from perp_cli.report.tables import display_name, policy_rank
from perp_cli.runs import headroom, study
from perp_cli.runs.reproduce.why import store_mode
from perp_cli.store import ArtifactStore

RESULTS = Path(__file__).resolve().parent
STORE = RESULTS / "headroom"
STUDY_FILE = RESULTS.parent / "headroom.toml"
#: What the store ships besides this script's own README and figures.
SHIPPED = ("eval", "logs", "figures", "README.md")


def tables_markdown(quick: bool, store: Path) -> str:
    """The headroom tables as a user gets them (a try's store, not shipped, as the user's)."""
    shipped = store == RESULTS / "headroom"
    tables = study_markdown(STUDY_FILE, quick, None if shipped else store)
    if "Headroom: what advice could do" not in tables:  # never ship a README without them
        raise SystemExit("perp report --claims printed no headroom table")
    return tables


def keep_shipped(jobs: list, log: Path | None) -> list[str]:
    """Remove what does not ship (reports, locks, evals the plan no longer names) and copy
    the study's log; the names removed."""
    removed = []
    for path in sorted(STORE.iterdir()):
        if path.name not in SHIPPED:
            shutil.rmtree(path) if path.is_dir() else path.unlink()
            removed.append(path.name)
    wanted = {j.artifact_id for j in jobs}
    for path in sorted((STORE / "eval").glob("*")):
        if path.name not in wanted:
            shutil.rmtree(path)
            removed.append(path.name)
    if log is not None:
        (STORE / "logs").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(log, STORE / "logs" / "study.log")
    return removed


def _where(rows: pd.DataFrame, drivers: list[str]) -> str:
    """The cells of ``rows`` in words: "every driver but perfect at k = 1, 4 and 8"."""

    def who(names: tuple[str, ...]) -> str:
        if len(names) == len(drivers):
            return "every driver"
        missing = [d for d in drivers if d not in names]
        if len(missing) <= 2 < len(names):
            return f"every driver but {' and '.join(missing)}"
        return ", ".join(names)

    counts: dict[tuple[str, ...], list[int]] = {}
    for k, mine in rows.groupby("advised", sort=True):
        counts.setdefault(tuple(d for d in drivers if d in set(mine.driver)), []).append(int(k))
    parts = []
    for names, ks in counts.items():
        at = ", ".join(map(str, ks[:-1])) + f" and {ks[-1]}" if len(ks) > 1 else str(ks[0])
        parts.append(f"{who(names)} at k = {at}")
    return "; ".join(parts)


def _span(rows: pd.DataFrame) -> str:
    low, high = rows.mean_diff.min(), rows.mean_diff.max()
    return f"{low:+.2f} m/s" if len(rows) == 1 else f"{low:+.2f} to {high:+.2f} m/s"


def where_it_helps(
    ego: str, gains: pd.DataFrame, bound: dict[int, float], drivers: list[str]
) -> list[str]:
    """Per advice: where its gain's CI lies above 0 and where below, and its crashes; then
    the cells where no advice of the study gains, and why (its crashes, or the driver)."""
    bounds = sorted({round(b, 3) for b in bound.values()})
    at = "at every k" if len(bounds) == 1 else ", ".join(f"k = {k}" for k in sorted(bound))
    lines = [
        f"On **{ego}** the uniform-flow bound (v_eq − no advice) is "
        f"{', '.join(f'{b:+.2f}' for b in bounds)} m/s {at}: no advice at all can add more.",
        "",
    ]
    cells = len(set(zip(gains.driver, gains.advised, strict=True)))
    for policy in sorted(set(gains.policy), key=policy_rank):
        mine = gains.loc[gains.policy == policy]
        helps, hurts = mine.loc[mine.ci_low > 0], mine.loc[mine.ci_high < 0]
        text = f"- **{display_name(policy)}** gains in {len(helps)} of {cells} cells"
        text += f" ({_span(helps)}: {_where(helps, drivers)})" if len(helps) else ""
        text += f"; it costs speed in {len(hurts)}"
        text += f" ({_span(hurts)}: {_where(hurts, drivers)})" if len(hurts) else ""
        text += f"; {mine.collisions.sum()} of {mine.n_rollouts.sum()} of its rollouts crashed."
        lines.append(text)
    by_cell = gains.groupby(["driver", "advised"], sort=False)
    none = by_cell.filter(lambda c: not (c.ci_low > 0).any())
    lines.append("")
    if none.empty:
        lines.append("In every cell some advice here gains over no advice.")
        return lines
    crashed, run = int(none.collisions.sum()), int(none.n_rollouts.sum())
    where = _where(none.drop_duplicates(["driver", "advised"]), drivers)
    lines.append(f"No advice here gains ({where}), though the oracles know each driver's trait.")
    if crashed > run / 2:
        lines.append(
            f"There {crashed} of the advice's {run} rollouts crashed: without SUMO's safe-speed "
            "cap a constant or FollowerStopper's advice drives into the waves, so what advice "
            "could do there is bounded by safety, and a learned policy must first learn not to "
            "crash."
        )
    else:
        lines.append(
            "There the driver's imprecision, not the advisor, is the limit: a learned policy "
            "that fails to beat no advice there says nothing about learning."
        )
    return lines


def rollouts(run: Run, jobs: list) -> str:
    """The evals' episode count, from their configs (one number, or each one seen)."""
    counts = {run.store.open("eval", j.artifact_id, verify=False).config["eval"]["rollouts"]
              for j in jobs}  # fmt: skip
    return " or ".join(map(str, sorted(counts)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, help="the output of `perp study` to ship")
    parser.add_argument("--quick", action="store_true", help="the study's --quick grid (a try)")
    parser.add_argument("--store", type=Path, help="write into another store (a try)")
    args = parser.parse_args()
    global STORE
    STORE = args.store or STORE
    spec = study.load(STUDY_FILE, quick=args.quick)
    run = Run(cfg=resolve_config(), store=open_store(STORE, shipped=True))
    jobs = headroom.plan(run, spec)
    if args.store is None:  # a try's store is the user's; the shipped one ships its plan
        for name in keep_shipped(jobs, args.log):
            print(f"removed {name}: it does not ship", file=sys.stderr)
    drivers = [name for name, _ in spec.drivers]
    per_ego = []
    for ego in spec.egos:
        for delta in spec.deltas:
            gains, bound, _, _ = headroom.gains(run, spec, jobs, ego, delta)
            figure = f"headroom_{ego.name}_d{delta}.png"
            title = f"{ego.name}, δ = {delta}: gain over no advice (m/s; * CI excludes 0)"
            headroom_heatmap(gains, STORE / "figures" / figure, drivers, title)
            per_ego += [
                f"### {ego.name}, δ = {delta}",
                "",
                f"![gain over no advice, {ego.name}](figures/{figure})",
                "",
                *where_it_helps(ego.name, gains, bound, drivers),
                "",
            ]
    parts = [
        f"# Headroom: what advice could do, {len(spec.egos)} egos × k ∈ "
        f"{{{', '.join(map(str, spec.advised))}}} × {len(spec.drivers)} driver models",
        "",
        "Generated by `python experiments/results/make_headroom_readme.py` from this store. "
        "Made by",
        "",
        "```bash",
        "perp study experiments/headroom.toml --jobs 2 --artifacts experiments/results/headroom",
        "```",
        "",
        f"{len(jobs)} SUMO evals and nothing trained: per ego (`experiments/egos/`) and count k "
        "of advised cars one eval of no advice and, per driver cell, one eval of OSL and the "
        "two oracles (OSL and FollowerStopper minus each car's trait: advice that knows the "
        "driver, which no deployed advice can) judged under that driver model (design §2.2), "
        f"all on the same {rollouts(run, jobs)} episodes "
        "(`experiments/headroom-config.toml`). "
        + store_mode(ArtifactStore(STORE).manifests())
        + f" The store is {size_of(STORE)}.",
        "",
        "## The headroom tables",
        "",
        "`perp report --claims experiments/headroom.toml --format markdown` prints exactly this:",
        "",
        tables_markdown(args.quick, STORE),
        "## Where advice could help",
        "",
        *per_ego,
    ]
    (STORE / "README.md").write_text("\n".join(parts))
    print(f"wrote {STORE / 'README.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
