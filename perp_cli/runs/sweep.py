"""``perp sweep``: every artifact of a δ × training seed × variant grid, in dependency order.

The store is content-addressed, so the stages already form a graph of pure functions of
(config, input ids): ``plan`` lists it as jobs, each the ``perp`` command that builds one
artifact, with the id that command will build (computed by the stage's own id function, so
the sweep and a hand-typed command always agree) and the jobs it needs. ``execute`` runs
the jobs whose inputs are done, ``lanes`` at a time, on an executor (``perp_cli.runs.lanes``):
local subprocesses or one Ray task per job.

Either way a job is the same ``perp`` command, so the ids, weights and metrics cannot
depend on the executor; no two processes build one id at once (the store's lease on it, of
this sweep's or another's: a job whose id another process holds waits, its lane given to a
job nobody builds, and is then served), and a job killed mid-build leaves nothing
half-written (the store's staging). An artifact already in the store and not stale is not
rebuilt, so rerunning a sweep builds only what is missing.
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import Run
from perp_cli.report.seed_tables import ONE_EVAL
from perp_cli.runs.lanes import EXECUTORS, Outcome, Submit, local_executor, ray_executor
from perp_cli.store.kinds import KINDS

#: The ``seed`` of a job that trains nothing (a study's eval of the baselines, one for every
#: training seed: they pair with each on the same episodes), and the ``training_seed`` of its
#: rollouts where they count once. Below every training seed (those are ≥ 0), so a plan
#: sorted by seed builds it first; it is no root seed, so no id or command holds it.
BASELINES_SEED = ONE_EVAL

__all__ = [
    "BASELINES_SEED",
    "EXECUTORS",
    "Job",
    "Progress",
    "execute",
    "grid_rollouts",
    "local_executor",
    "parse_seeds",
    "plan",
    "ray_executor",
    "seed_run",
    "summary",
    "summary_of",
]


@dataclass(frozen=True)
class Job:
    """One ``perp`` command of the grid and the artifact it builds."""

    key: str  # unique in the grid, e.g. "perp-d20-s1"
    kind: str
    artifact_id: str
    argv: tuple[str, ...]  # after "perp", without the sweep's shared options
    needs: tuple[str, ...] = ()
    seed: int = 0  # the training seed, or BASELINES_SEED
    delta: int | None = None


def seed_run(run: Run, seed: int) -> Run:
    """``run`` with the root seed ``seed`` (what ``--seed`` sets)."""
    return replace(run, cfg=run.cfg.model_copy(update={"seed": seed}))


def plan(
    run: Run,
    deltas: Sequence[int],
    seeds: Sequence[int],
    variants: Sequence[str],
    baselines: Sequence[str],
) -> list[Job]:
    """Every job of the grid, each after the jobs it needs: per training seed, the residuals
    of ``variants`` and the eval at every δ, and all they stand on (``perp_cli.pipeline``)."""
    from perp_cli import pipeline
    from perp_cli.names import RESIDUAL_POLICIES

    if run.cfg.pcp.source != "trained":
        raise UserError(
            "perp sweep trains a PCP per training seed: drop --set pcp.source=authors, or "
            "run the authors' PCPs with perp train-perp and perp eval."
        )
    # A residual among the baselines is trained like a variant: the eval needs it.
    variants = [*variants, *(b for b in baselines if b in RESIDUAL_POLICIES and b not in variants)]
    policies = ["pcp", *variants, *(b for b in baselines if b not in ("pcp", *variants))]
    targets = [
        node
        for d in deltas
        for node in (*(pipeline.residual(d, v) for v in variants), pipeline.evaluation(d, policies))
    ]
    jobs: list[Job] = []
    for seed in seeds:
        r = seed_run(run, seed)
        for node in sorted(pipeline.closure(r, targets), key=_training_first):
            jobs.append(
                Job(
                    f"{node.label}-s{seed}",
                    node.kind,
                    pipeline.artifact_id(r, node),
                    (*pipeline.argv(r, node), "--seed", str(seed)),
                    tuple(f"{i.label}-s{seed}" for i in pipeline.inputs(r, node)),
                    seed,
                    node.delta,
                )
            )
    return jobs


def _training_first(node) -> tuple[int, int]:
    """A seed's PCPs (by δ), then the DTI's datasets and the DTI, then each δ's residuals and
    eval in the grid's order (a stable sort keeps the rest as the graph lists them)."""
    order = KINDS[node.kind].training_order
    return (order, node.delta) if node.kind == "pcp" else (order, 0)


@dataclass
class Progress:
    """The grid's state, for the one status line printed after every change."""

    total: int
    label: str = "sweep"
    done: int = 0
    cached: int = 0
    failed: list[str] = field(default_factory=list)
    running: set[str] = field(default_factory=set)
    walls: list[float] = field(default_factory=list)
    started: float = field(default_factory=time.monotonic)

    def line(self, lanes: int) -> str:
        left = self.total - self.done - self.cached - len(self.failed) - len(self.running)
        eta = ""
        if self.walls:
            mean = sum(self.walls) / len(self.walls)
            eta = f", ~{_clock(mean * (left + len(self.running)) / lanes)} left"
        return (
            f"{self.label}: {self.done + self.cached}/{self.total} done ({self.cached} cached), "
            f"{len(self.running)} running, {left} waiting"
            + (f", {len(self.failed)} failed" if self.failed else "")
            + f", {_clock(time.monotonic() - self.started)} elapsed{eta}"
        )


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"


#: What a grid's jobs skip: an eval's own report (tables, figures and the report artifact,
#: 2 s of a quick eval job's 9), which the grid, reading its evals itself, never shows.
_NO_REPORT = {"eval": ("--no-report",)}
#: Seconds between looks at the leases of jobs another process is building.
LEASE_POLL_SECONDS = 1.0


def job_argv(job: Job, shared: Sequence[str], force: bool = False) -> list[str]:
    """The command line a grid runs for ``job``: its own, what the grid's jobs skip, the
    grid's shared options (store, flags), ``--force`` if the grid was forced."""
    return [*job.argv, *_NO_REPORT.get(job.kind, ()), *shared, *(["--force"] if force else [])]


def execute(
    run: Run,
    jobs: Sequence[Job],
    shared: Sequence[str],
    submit: Submit,
    lanes: int,
    logs: Path,
    say: Callable[[str], None],
    label: str = "sweep",
) -> Progress:
    """Run every job whose artifact is missing or stale, each once its needs are done; say
    the grid's state after every change and each finished job's wall time. A job whose id
    another process holds the lease of (another sweep on this store) waits without a lane,
    and is served when that process publishes it."""
    from perp_cli.stages.common import existing

    progress = Progress(total=len(jobs), label=label)
    grid = _Grid(run, jobs, progress, say)
    for job in jobs:
        if not run.force and existing(run, job.kind, job.artifact_id) is not None:
            grid.done.add(job.key)
            progress.cached += 1
    futures: dict[cf.Future, tuple[Job, float]] = {}
    while True:
        grid.block_failed()
        deferred = served = False
        for job in grid.ready():
            if len(futures) >= lanes:
                break
            if grid.held_elsewhere(job):
                deferred = True
                continue
            if grid.served(job):
                served = True  # the jobs that need it may be ready now
                continue
            argv = job_argv(job, shared, run.force)
            grid.say_new_store()
            futures[submit(job, argv, str(logs / f"{job.key}.log"))] = (job, time.monotonic())
            progress.running.add(job.key)
            grid.changed = True
        if served:
            continue
        if not futures and not deferred:
            break
        if grid.changed:  # once the free lanes are filled again: "running" counts what runs
            say(progress.line(lanes))
            grid.changed = False
        if not futures:
            time.sleep(LEASE_POLL_SECONDS)
            continue
        timeout = LEASE_POLL_SECONDS if deferred else None
        finished, _ = cf.wait(futures, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        for future in finished:
            grid.settle(*futures.pop(future), future, logs)
    say(progress.line(lanes))
    return progress


class _Grid:
    """``execute``'s state between two looks: which jobs are done, failed or waiting on
    another process's lease."""

    def __init__(self, run: Run, jobs: Sequence[Job], progress: Progress, say) -> None:
        self.run, self.jobs, self.progress, self.say = run, jobs, progress, say
        self.done: set[str] = set()
        self.failed: set[str] = set()
        self.deferred: set[str] = set()
        self.changed = True
        self.watch = run.store.publisher.leases.watch()
        # The jobs' own processes find the store made (their logs are in it): say it here.
        self.new = not run.store.root.exists()

    def say_new_store(self) -> None:
        from perp_cli.store.reader import new_store

        if self.new:
            self.say(new_store(self.run.store.root))
            self.new = False

    def block_failed(self) -> None:
        for job in self.jobs:
            if job.key not in self.failed and self.failed & set(job.needs):
                self.failed.add(job.key)
                self.progress.failed.append(f"{job.key} (needs a failed job)")
                self.changed = True

    def ready(self) -> list[Job]:
        settled = self.done | self.failed | self.progress.running
        return [j for j in self.jobs if j.key not in settled and set(j.needs) <= self.done]

    def held_elsewhere(self, job: Job) -> bool:
        """Whether another process is building ``job``'s id now (said once per job)."""
        holder = None if self.run.force else self.watch.holder(job.artifact_id)
        if holder is not None and job.key not in self.deferred:
            self.say(f"{job.key}: {holder.says()} is building {job.artifact_id}; it waits")
            self.deferred.add(job.key)
        return holder is not None

    def served(self, job: Job) -> bool:
        """Whether ``job``'s artifact was published meanwhile (by a lease this waited on)."""
        from perp_cli.stages.common import existing

        if self.run.force or not self.run.store.exists(job.kind, job.artifact_id):
            return False
        if existing(self.run, job.kind, job.artifact_id) is None:
            return False
        self.done.add(job.key)
        self.progress.cached += 1
        self.say(f"{job.key}: {job.artifact_id} built by another process: served")
        self.changed = True
        return True

    def settle(self, job: Job, began: float, future: cf.Future, logs: Path) -> None:
        self.progress.running.discard(job.key)
        self.changed = True
        try:
            result = future.result()
        except Exception as exc:  # a Ray worker that died, or an executor failure
            outcome, why = Outcome(-1), f"{type(exc).__name__}: {exc}"
        else:
            outcome = result if isinstance(result, Outcome) else Outcome(int(result))
            why = f"exit {outcome.code}"
        wall = time.monotonic() - began
        if outcome.code == 0 and outcome.served:
            self.done.add(job.key)
            self.progress.cached += 1
            self.say(
                f"{job.key}: {job.artifact_id} built by another process: served in {wall:.1f} s"
            )
        elif outcome.code == 0:
            self.done.add(job.key)
            self.progress.done += 1
            self.progress.walls.append(wall)
            self.say(f"{job.key}: built {job.artifact_id} in {wall:.1f} s")
        else:
            self.failed.add(job.key)
            self.progress.failed.append(f"{job.key} ({why}; see {logs / (job.key + '.log')})")


def grid_rollouts(run: Run, jobs: Sequence[Job]):
    """The rollouts of every eval of the grid, with a ``training_seed`` column."""
    import pandas as pd

    from perp_cli.stages.evaluate import ROLLOUTS_FILE
    from perp_cli.store import table_schemas

    frames = []
    for job in jobs:
        if job.kind != "eval":
            continue
        artifact = run.store.open("eval", job.artifact_id)
        frame = table_schemas.read(
            artifact, ROLLOUTS_FILE, table_schemas.ROLLOUTS, "perp eval --force"
        )
        frames.append(frame.assign(training_seed=job.seed))
    if not frames:
        raise UserError("the sweep has no eval to report: give it at least one δ.")
    return pd.concat(frames, ignore_index=True)


def summary(run: Run, jobs: Sequence[Job], confidence: float = 0.95) -> str:
    """The report over training seeds, as markdown: means over seeds, paired differences
    against the PCP, and the labelled best-of-seeds view (design §6.4)."""
    evals = [j.artifact_id for j in jobs if j.kind == "eval"]
    return summary_of(grid_rollouts(run, jobs), evals, confidence)


def summary_of(rollouts, evals: Sequence[str], confidence: float = 0.95, paired=None) -> str:
    """``summary`` of rollouts already read (a ``training_seed`` column), from ``evals``;
    the paired table from ``paired`` where given (a study's baselines, evaluated once,
    repeated under every seed they pair with)."""
    from perp_cli.report.formats import render
    from perp_cli.report.seed_tables import best_of_seeds_table, over_seeds_table, paired_table

    pct = f"{confidence:.0%}"
    tables = (
        over_seeds_table(
            rollouts,
            "over-seeds",
            "Over training seeds: average speed of all vehicles (m/s), mean of per-seed means "
            f"[{pct} t CI]",
            confidence=confidence,
        ),
        paired_table(
            rollouts if paired is None else paired,
            "paired-over-seeds",
            f"Policy − PCP, paired within each seed's eval, mean over seeds [{pct} t CI]",
            confidence,
        ),
        best_of_seeds_table(
            rollouts,
            "best-of-seeds",
            "Best of the seeds (the paper's view; chosen on this evaluation, so optimistic)",
        ),
    )
    return render(tables, "markdown") + f"\nFrom {', '.join(evals)}.\n"


def parse_seeds(raw: str) -> list[int]:
    """``"0-4"`` → [0, 1, 2, 3, 4]; ``"0,3,7"`` → [0, 3, 7]; ranges and lists mix."""
    seeds: list[int] = []
    for part in raw.split(","):
        part = part.strip()
        try:
            if "-" in part:
                first, last = part.split("-", 1)
                lo, hi = int(first), int(last)
                if hi < lo:
                    raise ValueError
                seeds += range(lo, hi + 1)
            else:
                seeds.append(int(part))
        except ValueError:
            raise UserError(
                f"--seeds got {raw!r}: give seeds as a range and/or list, e.g. 0-4 or 0,3,7."
            ) from None
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds got {raw!r}: seeds must be distinct and ≥ 0.")
    return seeds
