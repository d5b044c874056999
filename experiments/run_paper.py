"""The paper's whole protocol on this machine, resumable: every stage is an artifact, so a
rerun skips what is done.

Phases follow the dependency graph: one DTI is trained on the datasets of all five hold
lengths, so no PeRP can start before every PCP is done. Inside a phase, jobs run ``--lanes``
at a time (default 2, the two cores), costliest first, each a logged ``perp`` command.

    python experiments/run_paper.py                 # our PCPs, into experiments/results/paper
    python experiments/run_paper.py --authors DIR   # the authors' released PCPs, imported from
                                                    # DIR, into experiments/results/authors
    python experiments/run_paper.py --phases train  # train only; "eval" evaluates and reports

Logs: <store>/logs/<job>.out|.err and <store>/logs/jobs.log (one line per job: its exit
status and wall time).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DELTAS = (1, 10, 20, 50, 100)  # δ = 1 costs 5 to 10 times the others: first, so it ends in time
VARIANTS = ("perp", "vrp", "tarp")
BASELINES = "osl,human,fs,pi,pcp,vrp,tarp"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--authors", type=Path, help="the authors' release (hc_<δ>/model-N.pth)")
    parser.add_argument("--phases", default="train,eval", help="train, eval or both")
    parser.add_argument("--lanes", type=int, default=2)
    parser.add_argument("--deltas", default=",".join(map(str, DELTAS)))
    args = parser.parse_args()
    deltas = [int(d) for d in args.deltas.split(",")]
    store = ROOT / "experiments" / "results" / ("authors" if args.authors else "paper")
    (store / "logs").mkdir(parents=True, exist_ok=True)
    common = ["--config", str(ROOT / "experiments" / "paper.toml"), "--artifacts", str(store)]
    common += ["--no-progress", "--no-shipped"]
    if args.authors:
        common += ["--set", "pcp.source=authors"]

    def job(name: str, *argv: str) -> int:
        started = time.time()
        with (
            open(store / "logs" / f"{name}.out", "w") as out,
            open(store / "logs" / f"{name}.err", "w") as err,
        ):
            rc = subprocess.call(["perp", *argv, *common], stdout=out, stderr=err, cwd=ROOT)
        with open(store / "logs" / "jobs.log", "a") as log:
            log.write(f"{name} rc={rc} wall_s={time.time() - started:.0f}\n")
        return rc

    def phase(jobs: list[tuple[str, ...]]) -> None:
        with ThreadPoolExecutor(args.lanes) as pool:
            codes = list(pool.map(lambda j: job(*j), jobs))
        failed = [j[0] for j, rc in zip(jobs, codes, strict=True) if rc != 0]
        if failed:
            sys.exit(f"failed: {', '.join(failed)} (see {store / 'logs'})")

    phases = set(args.phases.split(","))
    if "train" in phases:
        if args.authors:
            phase([("import-pcp", "import-pcp", str(args.authors))])
        else:
            phase([(f"pcp-d{d}", "train-pcp", "--delta", str(d)) for d in deltas])
        phase([(f"collect-d{d}", "collect", "--delta", str(d)) for d in deltas])
        phase([("dti", "train-dti")])
        phase(
            [
                (f"{v}-d{d}", "train-perp", "--delta", str(d), "--variant", v)
                for d in deltas
                for v in VARIANTS
            ]
        )
    if "eval" in phases:
        phase(
            [
                (f"eval-d{d}", "eval", "--delta", str(d), "--policy", "perp",
                 "--baselines", BASELINES)
                for d in deltas
            ]
        )  # fmt: skip
        evals = []
        for d in deltas:
            lines = (store / "logs" / f"eval-d{d}.err").read_text().splitlines()
            evals += [ln.split()[-1] for ln in lines if ln.startswith(("evaluated:", "cached:"))]
        phase([("report", "report", *evals, "--compare-paper")])
    return 0


if __name__ == "__main__":
    sys.exit(main())
