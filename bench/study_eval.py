"""An eval rollout's wall time alone and inside a study, by phase (issue #36, design §6.4).

Prints, measured in one run:

1. The claims study's eval job (``perp study experiments/claims.toml``'s ``human-gap/
   eval-d20-s0``: seed 0's PCP, V-RP, TA-RP and PeRP from the shipped claims store, SUMO
   rollouts of 600 + 4,000 steps, ``--rollouts`` of the 50 per policy) run as the study runs
   it, ``perp eval`` in a lane's process with the lane's environment (``perp_cli.runs.lanes``):
   alone; beside the other lane's eval (δ = 50), as late in a study; beside the other lane's
   PCP training (the twin and the fast update), as early in one; and beside that training
   without the lanes' thread pins (how studies ran before them). Per rollout, split by phase:
   SUMO's start, the warm-up, the hold's sim steps, the recorders (every speed and the CO2
   each step, the episode's metrics), the trajectories' frames, the policy's and the DTI's
   inference per decision and the rest of the env's Python; per job, the process start-up
   (interpreter and imports), the set-up before the first rollout and the Parquet writes;
   and the inside/alone speed ratio (alone's wall ÷ inside's; goal ≥ 0.85).
2. The env in eval mode (``record="all"``) against bare libsumo steps/s, measured as
   ``bench/sim_throughput.py`` measures them, and the ratio (goal ≥ 0.85).

Machines that run other work meanwhile make every figure noisy: each condition is run
``--rounds`` times and the median printed. ``--profile DIR`` also writes a cProfile of
each eval job there and prints the top functions of the one beside the training. Usage:

    python bench/study_eval.py [--rollouts 5] [--rounds 2] [--steps 10000] [--profile DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# This checkout's perp, for this process and the jobs it starts (not another install's).
sys.path.insert(0, str(REPO))
CLAIMS = REPO / "experiments" / "claims.toml"
#: Per rollout (divided by the rollouts), then per job; each phase's own time, nested
#: phases taken out (the hold's steps exclude the recorders called inside them).
ROLLOUT_PHASES = (
    "SUMO start",
    "warm-up",
    "steps",
    "recorders (speeds, CO2, metrics)",
    "trajectories",
    "policy + DTI inference",
    "env, other",
)
JOB_PHASES = ("process start-up", "job set-up", "Parquet write", "job, other")
#: name → (label, the other lane's job, whether the lanes' thread pins are on).
CONDITIONS: dict[str, tuple[str, str, bool]] = {
    "alone": ("alone", "", True),
    "eval": ("beside an eval", "eval", True),
    "pcp": ("beside train-pcp", "pcp", True),
    "perp": ("beside train-perp", "perp", True),
    "pcp-unpinned": ("train-pcp, no pins", "pcp", False),
    "perp-unpinned": ("train-perp, no pins", "perp", False),
}


# --------------------------------------------------------------------- inside a job


class Phases:
    """Self time per phase of wrapped functions (a nested phase's time is its own)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._stack: list[list[float]] = []
        self.first_rollout: float | None = None

    def wrap(self, owner, name: str, phase: str) -> None:
        original = getattr(owner, name)
        stack, seconds, calls = self._stack, self.seconds, self.calls

        def timed(*args, **kwargs):
            frame = [0.0]
            stack.append(frame)
            began = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - began
                stack.pop()
                seconds[phase] = seconds.get(phase, 0.0) + elapsed - frame[0]
                calls[phase] = calls.get(phase, 0) + 1
                if stack:
                    stack[-1][0] += elapsed

        setattr(owner, name, timed)

    def install(self) -> None:
        from perp_cli.pipeline import rollouts
        from perp_cli.sim import metrics, network, ring_env, sumo, sumo_ring
        from perp_cli.stages import evaluate

        run_rollout = rollouts.run_rollout

        def first(*args, **kwargs):
            if self.first_rollout is None:
                self.first_rollout = time.time()
            return run_rollout(*args, **kwargs)

        rollouts.run_rollout = first
        self.wrap(rollouts, "run_rollout", "env, other")
        self.wrap(sumo.Simulation, "start", "SUMO start")
        self.wrap(sumo_ring.SumoRing, "_warm_up", "warm-up")
        self.wrap(network, "populate", "warm-up")
        self.wrap(sumo_ring.SumoRing, "hold", "steps")
        self.wrap(sumo_ring.SumoRing, "recorder", "recorders (speeds, CO2, metrics)")
        self.wrap(metrics.FleetRecorder, "record", "recorders (speeds, CO2, metrics)")
        self.wrap(metrics.FleetRecorder, "episode", "recorders (speeds, CO2, metrics)")
        self.wrap(evaluate, "_trajectory_frame", "trajectories")
        self.wrap(rollouts.PolicySpec, "action", "policy + DTI inference")
        self.wrap(ring_env.RingEnv, "_decide", "policy + DTI inference")
        self.wrap(evaluate, "_write_parquet", "Parquet write")


def child(out: Path, profile: str, argv: list[str]) -> None:
    """One eval job, timed by phase; its figures go to ``out`` as JSON."""
    entered = time.time()
    from perp_cli.cli import app

    phases = Phases()
    phases.install()
    began = time.time()
    profiler = None
    if profile:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    try:
        app(argv, standalone_mode=False)
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(profile)
    ended = time.time()
    spawned = float(os.environ["BENCH_SPAWNED"])
    calls = phases.calls.get("env, other", 0)
    out.write_text(
        json.dumps(
            {
                "rollouts": calls,
                "python_start": entered - spawned,
                "imports": began - entered,
                "set_up": (phases.first_rollout or ended) - began,
                "job": ended - began,
                "seconds": phases.seconds,
            }
        )
    )


# --------------------------------------------------------------------- the lanes


def eval_argv(delta: int, rollouts: int, store: Path) -> list[str]:
    """The study's command of seed 0's eval at ``delta`` (ego human-gap), on ``store``."""
    from perp_cli.runs.sweep import job_argv

    job = _study_job(f"human-gap/eval-d{delta}-s0")
    shared = ["--artifacts", str(store), "--no-progress", "--set", f"eval.rollouts={rollouts}"]
    return job_argv(job, shared)


def train_argv(kind: str, store: Path) -> list[str]:
    """The study's training of seed 0's PCP or PeRP at δ = 20 (its inputs shipped), with more
    iterations than it ever finishes: it trains for as long as the eval beside it runs."""
    from perp_cli.runs.sweep import job_argv

    job = _study_job(f"human-gap/{kind}-d20-s0")
    more = "pcp.iterations" if kind == "pcp" else "residual.iterations"
    return job_argv(job, ["--artifacts", str(store), "--no-progress", "--set", f"{more}=100000"])


def _study_job(key: str):
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import Run, open_store
    from perp_cli.runs import study

    spec = study.load(CLAIMS)
    run = Run(cfg=resolve_config([], []), store=open_store(Path(tempfile.gettempdir())), command=[])
    return next(job for job in study.plan(run, spec) if job.key == key)


def lane_env(pinned: bool) -> dict[str, str]:
    """Each lane's environment with two lanes on this machine: the lanes' pins, or (not
    ``pinned``) this process's own, as lanes ran before them."""
    from perp_cli.runs import lanes

    share = lanes.split(lanes.machine_cores(), 2)[0].threads
    return lanes.lane_environment(share) if pinned else dict(os.environ)


def spawn(argv: list[str], env: dict[str, str], out: Path | None, profile: str = ""):
    if out is None:  # a neighbour: the plain command
        command = [sys.executable, "-m", "perp_cli", *argv]
    else:
        command = [sys.executable, __file__, "--child", str(out), "--child-profile", profile]
        command += ["--", *argv]
    path = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    env = dict(env, PYTHONPATH=path, BENCH_SPAWNED=repr(time.time()))
    return subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def measure(condition: str, rollouts: int, work: Path, profile: str) -> dict:
    """One run of the δ = 20 eval job under ``condition``; its figures."""
    store, out = Path(tempfile.mkdtemp(dir=work)), work / f"{condition}-{time.time_ns()}.json"
    _, beside, pinned = CONDITIONS[condition]
    env = lane_env(pinned)
    neighbour = None
    if beside == "eval":
        neighbour = spawn(eval_argv(50, rollouts, Path(tempfile.mkdtemp(dir=work))), env, None)
    elif beside:
        neighbour = spawn(train_argv(beside, Path(tempfile.mkdtemp(dir=work))), env, None)
        time.sleep(8.0)  # past its start-up and loading: training
    subject = spawn(eval_argv(20, rollouts, store), env, out, profile)
    _, err = subject.communicate()
    if neighbour is not None:
        if beside == "eval":
            neighbour.communicate()
        else:
            neighbour.kill()
            neighbour.communicate()
    if subject.returncode != 0:
        raise SystemExit(f"the eval job failed ({condition}):\n{err.decode()[-3000:]}")
    return json.loads(out.read_text())


def per_phase(figures: dict) -> dict[str, float]:
    """Seconds per rollout (rollout phases, the wall) and per job (job phases)."""
    n = max(figures["rollouts"], 1)
    seconds = figures["seconds"]
    out = {phase: seconds.get(phase, 0.0) / n for phase in ROLLOUT_PHASES}
    out["rollout wall"] = sum(out.values())
    out["process start-up"] = figures["python_start"] + figures["imports"]
    out["job set-up"] = figures["set_up"]
    out["Parquet write"] = seconds.get("Parquet write", 0.0)
    inside = sum(seconds.get(phase, 0.0) for phase in (*ROLLOUT_PHASES, "Parquet write"))
    out["job, other"] = figures["job"] - figures["set_up"] - inside
    return out


def rollout_table(runs: dict[str, list[dict]]) -> list[str]:
    med = {
        c: {k: statistics.median(per_phase(f)[k] for f in fs) for k in per_phase(fs[0])}
        for c, fs in runs.items()
    }
    head = f"{'phase':34s}" + "".join(f"{CONDITIONS[c][0]:>21s}" for c in runs)
    lines = [head, "per rollout (s)"]
    for phase in (*ROLLOUT_PHASES, "rollout wall"):
        lines.append(f"  {phase:32s}" + "".join(f"{med[c][phase]:21.3f}" for c in runs))
    lines.append("per job (s)")
    for phase in JOB_PHASES:
        lines.append(f"  {phase:32s}" + "".join(f"{med[c][phase]:21.2f}" for c in runs))
    alone = med["alone"]["rollout wall"]
    lines.append(
        f"{'speed inside / alone':34s}"
        + "".join(f"{alone / med[c]['rollout wall']:21.2f}" for c in runs)
        + "   (goal ≥ 0.85)"
    )
    return lines


def env_against_bare(steps: int, rounds: int) -> list[str]:
    """bench/sim_throughput.py's (a) bare libsumo and (c) RingEnv record="all", and c/a."""
    sys.path.insert(0, str(REPO / "bench"))
    import sim_throughput

    bare, env = [], []
    for r in range(rounds):
        bare.append(sim_throughput.bare(steps, seed=r))
        env.append(sim_throughput.env(steps, 20, "all", seed=r))
    ratio = statistics.median(e / b for e, b in zip(env, bare, strict=True))
    step, speeds, co2 = reads_cost(steps)
    ceiling = step / (step + speeds + co2)
    return [
        f"bare libsumo.simulationStep()       median {statistics.median(bare):>8,.0f} sim steps/s",
        f"RingEnv eval mode (record='all')    median {statistics.median(env):>8,.0f} sim steps/s",
        f"eval mode / bare = {ratio:.3f}  (median of per-round ratios; goal ≥ 0.85)",
        f"what eval mode must read per sim step: SUMO's step {step:.1f} µs, the 40 speeds "
        f"{speeds:.1f} µs, the CO2 of the 4 arcs {co2:.1f} µs: those reads alone allow "
        f"{ceiling:.3f} of bare; the env's own Python is the rest",
    ]


def reads_cost(steps: int) -> tuple[float, float, float]:
    """µs per sim step of SUMO's step, of reading every speed (as ``FleetRecorder`` does) and
    of the fleet's CO2 (``emissions.fleet_co2_rate``), each timed on its own."""
    from array import array

    import numpy as np
    from sim_throughput import WARMUP

    from perp_cli.config import ScenarioConfig
    from perp_cli.sim import network
    from perp_cli.sim.emissions import fleet_co2_rate
    from perp_cli.sim.ring_env import libsumo

    scenario = ScenarioConfig()
    files = network.build_ring(scenario)
    positions = network.initial_positions(scenario, np.random.default_rng(0))
    libsumo.start(network.sumo_command(files, scenario, 0))
    try:
        laps = network.route_laps(scenario, WARMUP + 3 * steps)
        network.populate(libsumo, files, scenario, positions, laps)
        libsumo.simulationStep(WARMUP * scenario.step_length)
        ids = network.vehicle_ids(scenario.num_vehicles, 1)
        get_speed, co2, buffer = libsumo.vehicle.getSpeed, fleet_co2_rate(files.edges), array("d")
        timed = []
        for read in (libsumo.simulation.step, lambda: buffer.extend(map(get_speed, ids)), co2):
            began = time.perf_counter()
            for _ in range(steps):
                read()
            timed.append((time.perf_counter() - began) / steps * 1e6)
        return timed[0], timed[1], timed[2]
    finally:
        libsumo.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, default=5, help="rollouts per policy")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=10000, help="sim steps of part 2")
    parser.add_argument("--conditions", default=",".join(CONDITIONS))
    parser.add_argument("--profile", default="", help="a directory for cProfile dumps")
    parser.add_argument("--child", default="", help=argparse.SUPPRESS)
    parser.add_argument("--child-profile", default="", help=argparse.SUPPRESS)
    args, rest = parser.parse_known_args()
    if args.child:
        child(Path(args.child), args.child_profile, rest[1:] if rest[:1] == ["--"] else rest)
        return
    conditions = [c for c in args.conditions.split(",") if c]
    runs: dict[str, list[dict]] = {c: [] for c in conditions}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for r in range(args.rounds):
            for condition in conditions:
                profile = ""
                if args.profile and r == 0:
                    Path(args.profile).mkdir(parents=True, exist_ok=True)
                    profile = str(Path(args.profile) / f"{condition}.prof")
                runs[condition].append(measure(condition, args.rollouts, work, profile))
    cores = len(_cores())
    print(
        f"claims eval job human-gap/eval-d20-s0 (PCP, V-RP, TA-RP, PeRP; 600 + 4,000 steps), "
        f"{args.rollouts} rollouts per policy, {args.rounds} round(s), medians; "
        f"2 lanes on {cores} cores; load average {os.getloadavg()[0]:.2f}"
    )
    for line in rollout_table(runs):
        print(line)
    print()
    for line in env_against_bare(args.steps, max(args.rounds, 3)):
        print(line)
    for name in ("perp", "pcp"):
        if args.profile and name in runs:
            _print_profile(Path(args.profile) / f"{name}.prof", CONDITIONS[name][0])
            break


def _cores() -> tuple[int, ...]:
    from perp_cli.runs.lanes import machine_cores

    return machine_cores()


def _print_profile(path: Path, label: str) -> None:
    import pstats

    print(f"\ncProfile of the eval job {label} ({path}), top 15 by own time:")
    pstats.Stats(str(path)).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()
