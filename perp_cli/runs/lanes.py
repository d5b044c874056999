"""How a sweep's jobs run: the executors, the lanes' cores, and the one command each runs
(design §6.4).

- ``local``: subprocesses on this machine, in ``--jobs`` lanes that split its cores
  (``split``): each lane's job runs with its share as the thread count of torch, numba and
  BLAS (``lane_environment``) and, in an eval, as its rollout workers (``eval.jobs``), so
  that the lanes together never run more busy threads than there are cores;
- ``ray``: one Ray task per job (``ray.init()`` locally, or an existing cluster by
  address), one CPU and one thread each; the workers must see the store's path. Ray is the
  optional extra ``perp[ray]``.

Every executor runs ``run_command``, so a job's artifact cannot depend on where it ran; the
lanes' settings are no part of any id (``eval.jobs`` is ``NotHashed``, and every trainer
pins torch to one thread itself). This module knows no stage and no artifact:
``perp_cli.runs.sweep`` schedules the jobs.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import queue
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from perp_cli.errors import UserError

EXECUTORS: tuple[str, ...] = ("local", "ray")
#: The thread counts a lane sets for its job: torch's (OpenMP, MKL), numpy's BLAS, numba's.
THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMBA_NUM_THREADS",
)


class Job(Protocol):
    """What an executor reads of a grid's job (``perp_cli.runs.sweep.Job``, which imports this
    module): the artifact it builds and its inputs' jobs."""

    @property
    def kind(self) -> str: ...
    @property
    def artifact_id(self) -> str: ...
    @property
    def argv(self) -> tuple[str, ...]: ...
    @property
    def needs(self) -> tuple[str, ...]: ...


@dataclass(frozen=True)
class Lane:
    """One lane of a local sweep: the cores its job may keep busy."""

    index: int
    cores: tuple[int, ...]

    @property
    def threads(self) -> int:
        return len(self.cores)


def machine_cores() -> tuple[int, ...]:
    """The cores this process may run on (its affinity: a container's or taskset's share)."""
    try:
        return tuple(sorted(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return tuple(range(os.cpu_count() or 1))


def split(cores: Sequence[int], lanes: int) -> tuple[Lane, ...]:
    """``lanes`` lanes over ``cores``: an even share each, the remainder to the first lanes;
    more lanes than cores get one core each, shared in turn."""
    cores = tuple(cores) or (0,)
    if lanes >= len(cores):
        return tuple(Lane(i, (cores[i % len(cores)],)) for i in range(lanes))
    share, extra = divmod(len(cores), lanes)
    out, start = [], 0
    for i in range(lanes):
        end = start + share + (i < extra)
        out.append(Lane(i, cores[start:end]))
        start = end
    return tuple(out)


def describe(lanes: Sequence[Lane], cores: Sequence[int]) -> str:
    """One line for the user: the cores used and each lane's share."""
    shares = sorted({lane.threads for lane in lanes})
    each = "/".join(map(str, shares))
    over = f", {len(lanes)} lanes sharing them" if len(lanes) > len(cores) else ""
    return (
        f"{len(lanes)} lane(s) on {len(cores)} core(s) ({_ranges(cores)}){over}: each lane's job "
        f"runs {each} thread(s) (torch, numba, BLAS) and an eval {each} rollout worker(s)"
    )


def _ranges(cores: Sequence[int]) -> str:
    parts, run = [], [cores[0]] if cores else []
    for core in cores[1:]:
        if core == run[-1] + 1:
            run.append(core)
        else:
            parts.append(run)
            run = [core]
    parts += [run] if run else []
    return ",".join(f"{r[0]}" if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in parts)


def lane_environment(threads: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` (this process's environment) with every thread count set to ``threads``;
    a lower count the user set stays (portable mode pins one thread again in its child)."""
    env = dict(os.environ if base is None else base)
    for name in THREAD_VARIABLES:
        mine = env.get(name, "")
        env[name] = str(min(threads, int(mine)) if mine.isdigit() and int(mine) > 0 else threads)
    return env


def lane_argv(job: Job, argv: Sequence[str], lane: Lane) -> list[str]:
    """``argv`` with an eval's rollout workers set to the lane's cores, after the job's own
    arguments and before the sweep's shared ones, so that a ``--set eval.jobs`` given to the
    sweep still wins."""
    argv = list(argv)
    if job.kind != "eval" or lane.threads < 2:
        return argv
    at = len(job.argv)
    return [*argv[:at], "--set", f"eval.jobs={lane.threads}", *argv[at:]]


@dataclass(frozen=True)
class Outcome:
    """How a job's process ended: its exit code, and whether it served its artifact rather
    than built it (another process built it while this one waited on the id's lease)."""

    code: int
    served: bool = False


def run_command(
    argv: Sequence[str], log: str, env: dict[str, str] | None = None, artifact_id: str = ""
) -> Outcome:
    """Run ``python -m perp_cli *argv`` with its output appended to ``log``; how it ended
    (served: it said ``cached: … <artifact_id>``, as every stage says of what it serves).

    The one thing every executor runs, so a job's artifact cannot depend on where it ran.
    """
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", encoding="utf-8") as out:
        out.write(f"== {time.strftime('%Y-%m-%d %H:%M:%S')} perp {' '.join(argv)}\n")
        out.flush()
        # Read through a pipe, not handed the file: two sweeps on one store append to one
        # log, and only this process's own lines say whether it built or served.
        child = subprocess.Popen(
            [sys.executable, "-m", "perp_cli", *argv],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            text=True,
            encoding="utf-8",
            errors="replace",
        )
        served = False
        assert child.stdout is not None
        for line in child.stdout:
            out.write(line)
            out.flush()
            served = served or (
                bool(artifact_id) and line.startswith("cached: ") and artifact_id in line
            )
        return Outcome(child.wait(), served)


Submit = Callable[[Job, list[str], str], "cf.Future[Outcome | int]"]


def local_executor(
    lanes: int, cores: Sequence[int] | None = None
) -> tuple[Submit, Callable[[], None]]:
    """Jobs in ``lanes`` subprocesses at a time, each in a free lane of ``cores`` (the
    machine's, ``machine_cores``)."""
    pool = cf.ThreadPoolExecutor(max_workers=lanes)
    free: queue.SimpleQueue[Lane] = queue.SimpleQueue()
    for lane in split(cores if cores is not None else machine_cores(), lanes):
        free.put(lane)

    def in_lane(job: Job, argv: list[str], log: str) -> Outcome:
        lane = free.get()  # as many lanes as the pool has threads: one is free
        try:
            env = lane_environment(lane.threads)
            return run_command(lane_argv(job, argv, lane), log, env, job.artifact_id)
        finally:
            free.put(lane)

    def submit(job: Job, argv: list[str], log: str) -> cf.Future[Outcome]:
        return pool.submit(in_lane, job, argv, log)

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

    def submit(job: Job, argv: list[str], log: str) -> cf.Future[Outcome]:
        return remote.remote(argv, log, list(job.needs), job.artifact_id).future()

    def close() -> None:
        if started:  # a Ray this sweep started; one the caller had running stays up
            ray.shutdown()

    return submit, close


def _ray_job(argv: list[str], log: str, needs: list[str], artifact_id: str) -> Outcome:
    """A Ray task: build ``artifact_id`` (its input jobs ``needs`` are done)."""
    return run_command(argv, log, lane_environment(1), artifact_id)
