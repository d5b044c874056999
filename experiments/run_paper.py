"""The paper's whole protocol on this machine, resumable: every stage is an artifact, so a
rerun skips what is done (a job whose artifact another process is building waits on the
store's lock, then finds it cached).

The jobs form a graph: a PCP per δ; its dataset; one DTI on the five datasets; V-RP and
TA-RP on their PCP; PeRP on its PCP and the DTI; an eval per δ; a report. A job starts as
soon as its inputs are done, ``--lanes`` at a time (default 2, the two cores), the first
ready one in priority order: δ = 1 costs 5 to 10 times any other δ, so its PCP starts first
and its residuals and eval come last (a run cut short has every other δ complete).

    python experiments/run_paper.py                 # our PCPs, into experiments/results/paper
    python experiments/run_paper.py --authors DIR   # the authors' released PCPs, imported from
                                                    # DIR, into experiments/results/authors
    python experiments/run_paper.py --deltas 10,20  # a subset (the DTI still needs all five)

Logs: <store>/logs/<job>.out|.err (plain progress lines every 30 s) and
<store>/logs/jobs.log (one line per job: its exit status and wall time).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DELTAS = (1, 10, 20, 50, 100)
VARIANTS = ("perp", "vrp", "tarp")
BASELINES = "human,osl,fs,pi,pcp,vrp,tarp"


def jobs(
    deltas: list[int], authors: Path | None, dti_deltas: tuple[int, ...] = DELTAS
) -> list[tuple[str, list[str], list[str]]]:
    """(name, perp arguments, names of the jobs it needs), in priority order."""
    graph: list[tuple[str, list[str], list[str]]] = []
    if authors is not None:
        graph.append(("import-pcp", ["import-pcp", str(authors)], []))
        pcp = {d: ["import-pcp"] for d in DELTAS}
    else:
        needed = sorted(set(deltas) | set(dti_deltas))  # a δ no stage reads is not trained
        graph += [(f"pcp-d{d}", ["train-pcp", "--delta", str(d)], []) for d in needed]
        pcp = {d: [f"pcp-d{d}"] for d in needed}
    # Datasets only for the DTI's hold lengths: nothing else reads them.
    graph += [(f"collect-d{d}", ["collect", "--delta", str(d)], pcp[d]) for d in dti_deltas]
    graph.append(("dti", ["train-dti"], [f"collect-d{d}" for d in dti_deltas]))
    # δ = 1 last: its three residuals alone take as long as all the other δ together.
    for d in sorted(deltas, key=lambda d: d == 1):
        for v in VARIANTS:
            needs = pcp[d] + (["dti"] if v == "perp" else [])
            graph.append((f"{v}-d{d}", ["train-perp", "--delta", str(d), "--variant", v], needs))
        graph.append(
            (
                f"eval-d{d}",
                ["eval", "--delta", str(d), "--policy", "perp", "--baselines", BASELINES],
                [*pcp[d], *(f"{v}-d{d}" for v in VARIANTS)],
            )
        )
    graph.append(("report", ["report", "--latest", "--compare-paper"], [
        f"eval-d{d}" for d in deltas
    ]))  # fmt: skip
    return graph


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--authors", type=Path, help="the authors' release (hc_<δ>/model-N.pth)")
    parser.add_argument("--lanes", type=int, default=2)
    parser.add_argument("--deltas", default=",".join(map(str, DELTAS)))
    parser.add_argument("--store", type=Path, help="another store directory")
    parser.add_argument(
        "--dti-deltas",
        help="hold lengths whose datasets the DTI trains on (dti.deltas) [all five]",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override for every stage, e.g. eval.rollouts=50 (repeatable)",
    )
    args = parser.parse_args()
    deltas = [int(d) for d in args.deltas.split(",")]
    default = ROOT / "experiments" / "results" / ("authors" if args.authors else "paper")
    store = args.store or default
    logs = store / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    common = ["--config", str(ROOT / "experiments" / "paper.toml"), "--artifacts", str(store)]
    common += ["--no-shipped"]
    if args.authors:
        common += ["--set", "pcp.source=authors"]
    dti_deltas = DELTAS
    if args.dti_deltas:
        dti_deltas = tuple(int(d) for d in args.dti_deltas.split(","))
        common += ["--set", f"dti.deltas={list(dti_deltas)}"]

    for override in args.set:
        common += ["--set", override]

    graph = jobs(deltas, args.authors, dti_deltas)
    done: set[str] = set()
    failed: set[str] = set()
    running: set[str] = set()
    lock = threading.Condition()

    def work(name: str, argv: list[str]) -> None:
        started = time.time()
        # Appended, never truncated: a rerun that finds the artifact cached must not erase
        # the log of the run that built it.
        with open(logs / f"{name}.out", "a") as out, open(logs / f"{name}.err", "a") as err:
            header = f"== {time.strftime('%Y-%m-%d %H:%M:%S')} perp {' '.join(argv)}\n"
            for log in (out, err):
                log.write(header)
                log.flush()
            rc = subprocess.call(["perp", *argv, *common], stdout=out, stderr=err, cwd=ROOT)
        with open(logs / "jobs.log", "a") as log:
            log.write(f"{name} rc={rc} wall_s={time.time() - started:.0f}\n")
        with lock:
            running.discard(name)
            (done if rc == 0 else failed).add(name)
            lock.notify_all()

    with lock:
        while True:
            while blocked := {n for n, _, needs in graph if failed & set(needs)} - failed:
                failed |= blocked  # what stands on a failed job cannot run
            todo = [j for j in graph if j[0] not in done | failed | running]
            if not todo and not running:
                break
            ready = [j for j in todo if set(j[2]) <= done]
            while ready and len(running) < args.lanes:
                name, argv, _ = ready.pop(0)
                running.add(name)
                threading.Thread(target=work, args=(name, argv), daemon=True).start()
            lock.wait()
    if failed:
        print(f"failed or not run: {', '.join(sorted(failed))} (see {logs})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
