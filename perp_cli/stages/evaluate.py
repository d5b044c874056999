"""``perp eval``: every requested policy on the same seeded rollouts, one artifact per δ.

Rollout i of every policy at a δ uses the same episode seed and the same trait
(``TRAITS[i % 5]``: cycled evenly), so differences between policies are paired (common
random numbers). Per-rollout metrics go to Parquet; one rollout per policy also keeps
every vehicle's trajectory for the time–space diagram. The CLI then runs the report stage
on the evals (this module never imports it).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from perp_cli import pipeline
from perp_cli.config import TRAITS, judged_scenario
from perp_cli.errors import UserError
from perp_cli.pipeline import Need, eval_config, ordered_policies
from perp_cli.pipeline.rollouts import PolicySpec, RolloutTask, run_rollouts
from perp_cli.pipeline.runtime import Run
from perp_cli.progress import progress_bar
from perp_cli.seeding import episode_seeds
from perp_cli.stages import train_perp
from perp_cli.stages.common import build, existing
from perp_cli.store import Artifact

ROLLOUTS_FILE = "rollouts.parquet"
TRAJECTORIES_FILE = "trajectories.parquet"


def episode_root(run: Run) -> int:
    """The root of an eval's episode seeds: ``eval.seed`` when set, else the root seed."""
    return run.cfg.seed if run.cfg.eval.seed is None else run.cfg.eval.seed


def eval_id(run: Run, delta: int, policies: Sequence[str]) -> str:
    return pipeline.artifact_id(run, pipeline.evaluation(delta, policies))


def evaluate_deltas(
    run: Run, deltas: list[int] | None, policies: list[str], need: Need
) -> list[Artifact]:
    """One eval artifact per δ (the config's ``eval.deltas``, else every δ with a PCP)."""
    deltas = deltas or list(run.cfg.eval.deltas or []) or _deltas_in_store(run)
    if not deltas:
        raise UserError(
            f"no PCP in {run.store.root} to evaluate: train one with "
            f"`{pipeline.command(run, pipeline.pcp(20))}`, pass --delta with --build-missing, "
            "or try `perp eval --quick`."
        )
    return [evaluate_delta(run, delta, policies, need) for delta in deltas]


def latest(run: Run) -> list[Artifact]:
    """The newest eval of each δ made under this config (its id recomputed for the policies
    it holds), so that one table never mixes configs, seeds or code versions."""
    newest: dict[int, str] = {}
    for manifest in run.store.manifests("eval"):
        delta = int(manifest.config["delta"])
        if manifest.id == eval_id(run, delta, manifest.config["policies"]):
            newest[delta] = manifest.id
    return [run.store.open("eval", aid) for _, aid in sorted(newest.items())]


def _deltas_in_store(run: Run) -> list[int]:
    """Every δ whose PCP under this config is in the store (or its read-only layers)."""
    found = set()
    for manifest in run.store.manifests("pcp"):
        delta = manifest.config.get("delta")
        if isinstance(delta, int) and manifest.id == pipeline.artifact_id(run, pipeline.pcp(delta)):
            found.add(delta)
    return sorted(found)


def policy_specs(
    run: Run, delta: int, policies: Sequence[str], need: Need
) -> tuple[list[PolicySpec], list]:
    """The specs of the policies at ``delta`` and the artifacts they come from, in the tables'
    row order (the trained ones from ``need``)."""
    from perp_cli.policies import pcp as pcp_policy
    from perp_cli.policies import residual as residual_policy
    from perp_cli.policies.osl import equilibrium_speed

    specs, inputs = [], []
    # The ring the policies are judged on (eval.scenario over [scenario]); the trained ones
    # are still those of [scenario], and OSL's constant is the judged ring's own.
    judged = judged_scenario(run.cfg.scenario, run.cfg.eval.scenario)
    scenario = {"scenario": judged}
    for name in ordered_policies(policies):
        if name == "human":
            specs.append(PolicySpec("human", "none", scenario))
        elif name == "osl":
            specs.append(PolicySpec("osl", "constant", scenario, advice=equilibrium_speed(judged)))
        elif name == "osl-oracle":
            v_eq = equilibrium_speed(judged)
            specs.append(PolicySpec(name, "constant", scenario, advice=v_eq, oracle=True))
        elif name in ("fs", "pi", "fs-oracle"):
            advisor = wave_damper(run, delta, name.removesuffix("-oracle"))
            oracle = name.endswith("-oracle")
            specs.append(PolicySpec(name, "controller", scenario, advisor=advisor, oracle=oracle))
        elif name == "pcp":
            pcp = need(pipeline.pcp(delta))
            inputs.append(pcp)
            advisor = pcp_policy.load(pcp, scenario=judged)
            levels = getattr(advisor, "env_kwargs", {})  # an authors' PCP has the paper's 18
            specs.append(PolicySpec("pcp", "pcp", scenario | levels, advisor=advisor))
        else:
            node = pipeline.residual(delta, name)
            residual = need(node)
            upstream = [need(i) for i in pipeline.inputs(run, node)]
            kwargs = train_perp.env_kwargs(run, delta, name, upstream, scenario=judged)
            inputs.append(residual)
            # Its DTI's latent size, so that a PeRP's first layer is checked before any rollout.
            advisor = residual_policy.load(residual, latent_dim=kwargs.get("latent_dim"))
            specs.append(PolicySpec(name, "residual", kwargs, advisor=advisor))
    return specs, inputs


def wave_damper(run: Run, delta: int, name: str):
    """The FollowerStopper (``fs``) or PI with saturation (``pi``) of this config at ``delta``:
    called once per decision, so PI's memory counts decisions of δ sim steps each."""
    from perp_cli.policies import wave_dampers
    from perp_cli.policies.osl import equilibrium_speed

    scenario = judged_scenario(run.cfg.scenario, run.cfg.eval.scenario)
    ring = {"circumference": scenario.circumference, "v_max": scenario.max_speed}
    if name == "fs":
        fs = run.cfg.fs
        params = wave_dampers.FollowerStopperParams(
            base_gaps=fs.base_gaps, decelerations=fs.decelerations
        )
        desired = fs.desired_speed or equilibrium_speed(scenario)
        return wave_dampers.FollowerStopper(desired, params=params, **ring)
    params = wave_dampers.PISaturationParams(**run.cfg.pi.model_dump())
    return wave_dampers.PISaturation(dt=delta * scenario.step_length, params=params, **ring)


def evaluate_delta(run: Run, delta: int, policies: Sequence[str], need: Need) -> Artifact:
    """Evaluate (or reuse) ``policies`` at ``delta``; the trained ones from ``need``."""
    aid = eval_id(run, delta, policies)
    cached = existing(run, "eval", aid) if not run.force else None
    if cached is not None:
        run.log(f"cached: eval {aid}")
        return cached
    specs, inputs = policy_specs(run, delta, policies, need)
    artifact, cached = build(
        run,
        "eval",
        aid,
        eval_config(run, delta, policies),
        inputs,
        lambda directory: _evaluate(run, delta, specs, directory, aid),
    )
    run.log(f"{'cached' if cached else 'evaluated'}: eval {aid}")
    return artifact


def rollout_tasks(run: Run, delta: int, specs: list[PolicySpec]) -> tuple[list[int], list]:
    """An eval's episode seeds at ``delta`` and its rollouts: every spec on every episode
    (the same seeds, so the policies pair), the traits in turn."""
    e = run.cfg.eval
    seeds = episode_seeds(episode_root(run), f"eval-d{delta}", e.rollouts)
    tasks = [
        RolloutTask(
            policy=spec,
            delta=delta,
            rollout=i,
            seed=seed,
            trait_mu=TRAITS[i % len(TRAITS)],
            warmup_steps=e.warmup_steps,
            horizon=e.horizon,
            trajectory=i == e.trajectory_rollout,
            driver=e.driver,
            driver_params=run.cfg.driver,
        )
        for spec in specs
        for i, seed in enumerate(seeds)
    ]
    return seeds, tasks


def _evaluate(run: Run, delta: int, specs: list[PolicySpec], directory: Path, aid: str) -> dict:
    import time

    import numpy as np
    import pandas as pd

    e = run.cfg.eval
    seeds, tasks = rollout_tasks(run, delta, specs)
    started = time.perf_counter()
    with progress_bar(run.progress, f"eval δ={delta}", len(tasks)) as advance:
        results = run_rollouts(tasks, e.jobs, on_done=advance)
    wall = time.perf_counter() - started
    rows = pd.DataFrame([row for row, _ in results])
    rows["collided"] = rows["collided"].astype(bool)
    rows["collision_step"] = rows["collision_step"].astype("int64")
    _write_parquet(rows, directory / ROLLOUTS_FILE, aid)
    frames = [
        _trajectory_frame(task, trajectory, e.trajectory_stride)
        for task, (_, trajectory) in zip(tasks, results, strict=True)
        if trajectory is not None
    ]
    if frames:
        _write_parquet(pd.concat(frames, ignore_index=True), directory / TRAJECTORIES_FILE, aid)
    per_policy = {
        name: {
            "avg_speed_mean": float(group.loc[~group.collided, "avg_speed"].mean())
            if (~group.collided).any()
            else None,
            "collisions": int(group.collided.sum()),
        }
        for name, group in rows.groupby("policy", sort=False)
    }
    sim_steps = len(tasks) * (e.warmup_steps + e.horizon)
    return {
        "rollouts": e.rollouts,
        "policies": per_policy,
        "seed_min": int(np.min(seeds)),
        "seed_max": int(np.max(seeds)),
        "wall_seconds": wall,
        "sim_steps": sim_steps,
        "sim_steps_per_second": sim_steps / wall if wall > 0 else None,
    }


def _trajectory_frame(task: RolloutTask, trajectory: dict, stride: int):
    """Every vehicle's position and speed every ``stride`` sim steps: waves last tens of
    seconds, so one sample a second (the default stride of 10) draws the same diagram at a
    tenth of the bytes."""
    import numpy as np
    import pandas as pd

    position = np.asarray(trajectory["position"], dtype=np.float32)[::stride]
    speed = np.asarray(trajectory["speed"], dtype=np.float32)[::stride]
    steps, vehicles = position.shape
    lanes = {}
    if "lane" in trajectory:  # several lanes: a panel per lane in the time–space diagram
        lanes["lane"] = np.asarray(trajectory["lane"], dtype=np.int8)[::stride].reshape(-1)
    return pd.DataFrame(
        {
            "policy": task.policy.name,
            "delta": np.int32(task.delta),
            "step": np.repeat(np.arange(steps, dtype=np.int32) * stride, vehicles),
            "vehicle": np.tile(np.arange(vehicles, dtype=np.int16), steps),
            "position": position.reshape(-1),
            "speed": speed.reshape(-1),
            "is_ego": np.tile(np.arange(vehicles) == trajectory["ego_index"], steps),
            **lanes,
        }
    )


def _write_parquet(frame, path: Path, artifact_id_: str) -> None:
    """Same rows → same bytes: no pandas index, fixed compression, the id in the metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata({b"perp.artifact_id": artifact_id_.encode()})
    pq.write_table(table, path, compression="zstd", compression_level=3)
