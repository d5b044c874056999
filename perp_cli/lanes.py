"""How a sweep's jobs run: the executors, and the one command each runs (design §6.4).

- ``local``: subprocesses on this machine;
- ``ray``: one Ray task per job (``ray.init()`` locally, or an existing cluster by
  address); the workers must see the store's path. Ray is the optional extra ``perp[ray]``.

Every executor runs ``run_command``, so a job's artifact cannot depend on where it ran.
This module knows no stage and no artifact: ``perp_cli.sweep`` schedules the jobs.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from perp_cli.errors import UserError

EXECUTORS: tuple[str, ...] = ("local", "ray")


class Job(Protocol):
    """What an executor reads of a grid's job (``perp_cli.sweep.Job``, which imports this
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


def local_executor(lanes: int) -> tuple[Submit, Callable[[], None]]:
    pool = cf.ThreadPoolExecutor(max_workers=lanes)

    def submit(job: Job, argv: list[str], log: str) -> cf.Future[Outcome]:
        return pool.submit(run_command, argv, log, None, job.artifact_id)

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
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    return run_command(argv, log, env, artifact_id)
