"""``perp sweep``: every artifact of a δ × training seed × variant grid, in dependency order.

The store is content-addressed, so the stages already form a graph of pure functions of
(config, input ids): ``plan`` lists it as jobs, each the ``perp`` command that builds one
artifact, with the id that command will build (computed by the stage's own id function, so
the sweep and a hand-typed command always agree) and the jobs it needs. ``execute`` runs
the jobs whose inputs are done, ``lanes`` at a time, on an executor:

- ``local``: subprocesses on this machine;
- ``ray``: one Ray task per job (``ray.init()`` locally, or an existing cluster by
  address); the workers must see the store's path. Ray is the optional extra ``perp[ray]``.

Either way a job is the same ``perp`` command, so the ids, weights and metrics cannot
depend on the executor; two workers never build one id at once (the store's lock), and a
job killed mid-build leaves nothing half-written (the store's staging). An artifact already
in the store and not stale is not rebuilt, so rerunning a sweep builds only what is missing.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from perp_cli.errors import UserError
from perp_cli.runtime import Run

EXECUTORS: tuple[str, ...] = ("local", "ray")
#: The ``seed`` of a job that trains nothing (a study's eval of the baselines, one for every
#: training seed: they pair with each on the same episodes), and the ``training_seed`` of its
#: rollouts where they count once. Below every training seed (those are ≥ 0), so a plan
#: sorted by seed builds it first; it is no root seed, so no id or command holds it.
BASELINES_SEED = -1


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
    if node.kind == "pcp":
        return (0, node.delta)
    return (1, 0) if node.kind in ("dataset", "dti") else (2, 0)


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


def run_command(argv: Sequence[str], log: str, env: dict[str, str] | None = None) -> int:
    """Run ``python -m perp_cli *argv`` with its output appended to ``log``; its exit code.

    The one thing every executor runs, so a job's artifact cannot depend on where it ran.
    """
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", encoding="utf-8") as out:
        out.write(f"== {time.strftime('%Y-%m-%d %H:%M:%S')} perp {' '.join(argv)}\n")
        out.flush()
        return subprocess.call(
            [sys.executable, "-m", "perp_cli", *argv],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )


Submit = Callable[[Job, list[str], str], "cf.Future[int]"]


def local_executor(lanes: int) -> tuple[Submit, Callable[[], None]]:
    pool = cf.ThreadPoolExecutor(max_workers=lanes)

    def submit(job: Job, argv: list[str], log: str) -> cf.Future[int]:
        return pool.submit(run_command, argv, log)

    return submit, lambda: pool.shutdown(wait=True, cancel_futures=True)


def ray_executor(address: str | None, lanes: int) -> tuple[Submit, Callable[[], None]]:
    try:
        import ray
    except ImportError:
        raise UserError(
            "--executor ray needs Ray: pip install -e '.[ray]' (or pip install 'ray>=2.9'), "
            "or use --executor local."
        ) from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=lanes, include_dashboard=False, log_to_driver=False)
    # One CPU per task: each job is one single-threaded perp process.
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_job)

    def submit(job: Job, argv: list[str], log: str) -> cf.Future[int]:
        return remote.remote(argv, log, list(job.needs), job.artifact_id).future()

    def close() -> None:
        if started:  # a Ray this sweep started; one the caller had running stays up
            ray.shutdown()

    return submit, close


def _ray_job(argv: list[str], log: str, needs: list[str], artifact_id: str) -> int:
    """A Ray task: build ``artifact_id`` (its input jobs ``needs`` are done)."""
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    return run_command(argv, log, env)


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
    the grid's state after every change and each finished job's wall time."""
    from perp_cli.stages.common import existing
    from perp_cli.store.reader import new_store

    progress = Progress(total=len(jobs), label=label)
    done: set[str] = set()
    for job in jobs:
        if not run.force and existing(run, job.kind, job.artifact_id) is not None:
            done.add(job.key)
            progress.cached += 1
    failed: set[str] = set()
    futures: dict[cf.Future[int], tuple[Job, float]] = {}
    # The jobs' own processes find the store made (their logs are in it): say it here, once.
    new = not run.store.root.exists()
    while True:
        blocked = {j.key for j in jobs if j.key not in failed and failed & set(j.needs)}
        for key in sorted(blocked):
            failed.add(key)
            progress.failed.append(f"{key} (needs a failed job)")
        settled = done | failed | progress.running
        waiting = [j for j in jobs if j.key not in settled]
        ready = [j for j in waiting if set(j.needs) <= done]
        while ready and len(futures) < lanes:
            if new:
                say(new_store(run.store.root))
                new = False
            job = ready.pop(0)
            argv = [*job.argv, *shared, *(["--force"] if run.force else [])]
            future = submit(job, argv, str(logs / f"{job.key}.log"))
            futures[future] = (job, time.monotonic())
            progress.running.add(job.key)
        if not futures:
            break
        # Said once the free lanes are filled again, so "running" counts what runs.
        say(progress.line(lanes))
        finished, _ = cf.wait(futures, return_when=cf.FIRST_COMPLETED)
        for future in finished:
            job, began = futures.pop(future)
            progress.running.discard(job.key)
            try:
                code = future.result()
            except Exception as exc:  # a Ray worker that died, or an executor failure
                code, why = -1, f"{type(exc).__name__}: {exc}"
            else:
                why = f"exit {code}"
            if code == 0:
                done.add(job.key)
                progress.done += 1
                progress.walls.append(time.monotonic() - began)
                say(f"{job.key}: built {job.artifact_id} in {progress.walls[-1]:.1f} s")
            else:
                failed.add(job.key)
                progress.failed.append(f"{job.key} ({why}; see {logs / (job.key + '.log')})")
    say(progress.line(lanes))
    return progress


def grid_rollouts(run: Run, jobs: Sequence[Job]):
    """The rollouts of every eval of the grid, with a ``training_seed`` column."""
    import pandas as pd

    from perp_cli import table_schemas
    from perp_cli.stages.evaluate import ROLLOUTS_FILE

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
    from perp_cli.report import seeds
    from perp_cli.report.tables import display_name

    pct = f"{confidence:.0%}"
    lines = [
        "## Over training seeds: average speed of all vehicles (m/s), mean of per-seed means "
        f"[{pct} t CI]",
        "",
        "| δ | policy | seeds | mean | CI | std over seeds | worst–best seed | collisions |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in seeds.over_seeds(rollouts, confidence=confidence).itertuples():
        ci = "–" if r.n_seeds < 2 else f"[{r.ci_low:.3f}, {r.ci_high:.3f}]"
        std = "–" if r.n_seeds < 2 else f"{r.std_over_seeds:.3f}"
        lines.append(
            f"| {r.delta} | {display_name(r.policy)} | {r.n_seeds} | {r.mean:.3f} | {ci} | "
            f"{std} | {r.seed_min_mean:.3f}–{r.seed_max_mean:.3f} | "
            f"{r.collisions}/{r.n_rollouts} |"
        )
    paired = seeds.paired_over_seeds(rollouts if paired is None else paired, confidence=confidence)
    lines += [
        "",
        f"## Policy − PCP, paired within each seed's eval, mean over seeds [{pct} t CI]",
        "",
        "| δ | policy | seeds | pairs | mean difference | CI | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in paired.itertuples():
        ci = "–" if r.n_seeds < 2 else f"[{r.ci_low:+.3f}, {r.ci_high:+.3f}]"
        lines.append(
            f"| {r.delta} | {display_name(r.policy)} | {r.n_seeds} | {r.n_pairs} | "
            f"{r.mean_diff:+.3f} | {ci} | {r.verdict} |"
        )
    lines += [
        "",
        "## Best of the seeds (the paper's view; chosen on this evaluation, so optimistic)",
        "",
        "| δ | policy | best seed | its mean | collisions |",
        "|---|---|---|---|---|",
    ]
    for r in seeds.best_of_seeds(rollouts).itertuples():
        seed = "one eval" if r.training_seed == BASELINES_SEED else r.training_seed
        lines.append(
            f"| {r.delta} | {display_name(r.policy)} | {seed} | {r.mean:.3f} | "
            f"{r.collisions}/{r.n_rollouts} |"
        )
    lines += ["", f"From {', '.join(evals)}."]
    return "\n".join(lines) + "\n"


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
