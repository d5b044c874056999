"""Paired rollouts of advisory policies on the ring (design §6): the library behind ``perp eval``.

A ``PolicySpec`` is everything one rollout of a policy needs — the env's keyword arguments
and how to turn an observation into the env's action — and pickles into worker processes,
where each rollout starts its own SUMO (libsumo runs one simulation per process).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class PolicySpec:
    """``act``: "none" (no advice: the ego drives IDM), "constant" (``advice`` m/s every
    decision), "controller" (``advisor(obs)`` m/s, a wave damper), "pcp" (``advisor.action``)
    or "residual" (``advisor.residual``). An ``oracle`` spec knows the driver: its constant
    or controller advice less the car's trait now (design §6.6), which no deployed advice can
    know, so that it says what advice could do."""

    name: str
    act: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    advisor: Any = None
    advice: float | None = None
    oracle: bool = False

    def action(self, obs: np.ndarray, trait_mu: float = 0.0):
        """The env's action for ``obs``; ``trait_mu`` is the car's trait now (an oracle's
        only use of it)."""
        if self.act == "none":
            return 0
        if self.act == "pcp":
            return self.advisor.action(obs)
        if self.act == "residual":
            return np.array([self.advisor.residual(obs)], dtype=np.float32)
        speed = self.advice if self.act == "constant" else self.advisor(obs)
        if self.oracle:
            speed = speed - trait_mu
        return np.array([speed], dtype=np.float32)

    @property
    def env_action(self) -> str:
        return {
            "none": "none",
            "constant": "speed",
            "controller": "speed",
            "pcp": "pcp",
            "residual": "residual",
        }[self.act]


@dataclass(frozen=True)
class RolloutTask:
    policy: PolicySpec
    delta: int
    rollout: int
    seed: int
    trait_mu: float
    warmup_steps: int
    horizon: int
    trajectory: bool
    #: The driver model (``perp_cli.sim.driver.DRIVERS``) and its ``[driver]`` parameters.
    driver: str = "trait"
    driver_params: Any = None


def run_rollout(task: RolloutTask) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
    """One rollout: its design §6.2 metrics and, if asked, every vehicle's trajectory."""
    from perp_cli.seeding import derive_seed
    from perp_cli.sim import RingEnv
    from perp_cli.sim.driver import DRIVERS

    spec = task.policy
    for advisor in (spec.advisor, spec.env_kwargs.get("base_policy")):
        # Every rollout starts its advisor afresh: a wave damper's memory and a sampled
        # policy's stream depend on the rollout alone, never on which process ran it.
        if hasattr(advisor, "reset"):
            advisor.reset()
        if hasattr(advisor, "reseed"):
            advisor.reseed(derive_seed(task.seed, "advice"))
    has_trait = DRIVERS[task.driver].uses_trait
    kwargs = {
        **spec.env_kwargs,
        "hold_length": task.delta,
        "warmup_steps": task.warmup_steps,
        "horizon": task.horizon,
        "driver": task.driver,
        "driver_params": task.driver_params,
        # A driver without a trait (perfect) takes none; the rollout's row then says 0.
        "trait_mu": task.trait_mu if has_trait else None,
        "action": spec.env_action,
        "record": "all",
        "trajectory": task.trajectory,
    }
    scenario = kwargs.get("scenario")
    if scenario is not None and scenario.advised > 1:
        info = _several_advised(spec, kwargs, task.seed)
    else:
        env = RingEnv(**kwargs)
        try:
            obs, info = env.reset(seed=task.seed)
            done = False
            while not done:
                action = spec.action(obs, info["trait_mu"])
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
        finally:
            env.close()
    row = {
        "policy": spec.name,
        "delta": task.delta,
        "rollout": task.rollout,
        "seed": task.seed,
        "trait_mu": task.trait_mu if has_trait else 0.0,
        **info["metrics"],
    }
    return row, info.get("trajectory") if task.trajectory else None


def _several_advised(spec: PolicySpec, kwargs: dict[str, Any], seed: int) -> dict[str, Any]:
    """One rollout with ``scenario.advised`` advised cars, each running the policy on its own
    observation (a stateful advisor, such as a wave damper, once per car); the ego's last
    info. The rollout's trait is the ego's; every other car's is drawn for it."""
    import copy

    from perp_cli.sim.parallel_env import RingParallelEnv

    trait_mu = kwargs.pop("trait_mu")
    env = RingParallelEnv(**kwargs)
    specs = {agent: copy.deepcopy(spec) for agent in env.possible_agents}
    chosen = [trait_mu] + [None] * (len(specs) - 1)
    try:
        obs, infos = env.reset(seed=seed, options={"trait_mu": chosen})
        while env.agents:
            actions = {
                agent: specs[agent].action(obs[agent], infos[agent]["trait_mu"])
                for agent in env.agents
            }
            obs, _, _, _, infos = env.step(actions)
    finally:
        env.close()
    info = infos[env.possible_agents[0]]
    # Which cars crashed: SUMO's ids of both sides (``advised_<i>`` for an advised car,
    # ``ego`` for the first, ``human_<i>`` for an IDM car), "" when none crashed. Only a
    # rollout with several advised cars has the column, so a one-car eval's bytes stay.
    info["metrics"] = info["metrics"] | {"collided_vehicles": " ".join(info["colliding_ids"])}
    return info


def run_rollouts(
    tasks: list[RolloutTask], jobs: int, on_done: Callable[[], None] | None = None
) -> list[tuple[dict[str, Any], dict[str, np.ndarray] | None]]:
    """Every task's result in the order of ``tasks``, on ``jobs`` processes."""
    results = []
    for result in _iterate(tasks, jobs):
        results.append(result)
        if on_done is not None:
            on_done()
    return results


def _iterate(tasks: list[RolloutTask], jobs: int) -> Iterator:
    if jobs <= 1:
        yield from map(run_rollout, tasks)
        return
    # forkserver: workers never inherit a live libsumo or torch's thread pools. Workers
    # ignore Ctrl-C: the parent alone is interrupted, and leaving the `with` ends the pool,
    # instead of every worker printing a KeyboardInterrupt traceback.
    with (
        _one_thread_each(),
        mp.get_context("forkserver").Pool(
            jobs, initializer=_ignore_interrupts, maxtasksperchild=50
        ) as pool,
    ):
        yield from pool.imap(run_rollout, tasks, chunksize=1)


#: The thread counts of torch (OpenMP, MKL), numpy's BLAS and numba.
_THREADS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_each() -> Iterator[None]:
    """Rollout workers started meanwhile run one thread each: the pool is the rollouts'
    parallelism, sized to the cores (``eval.jobs``, a sweep lane's share), and a worker's
    own thread pools would only make more busy threads than cores. The libraries read
    these once, when a worker (or the forkserver it is forked from) loads them."""
    saved = {name: os.environ.get(name) for name in _THREADS}
    os.environ.update(dict.fromkeys(_THREADS, "1"))
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _ignore_interrupts() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
