"""The pipeline, declared once: for each kind of artifact, what its id hashes, what it is
made from and the command that makes it (design §8.2).

A *node* names one artifact by what varies between artifacts of its kind (the PCP of δ = 20,
the vrp residual of δ = 50, the eval of some policies at δ = 20); ``STAGES`` says, per kind,
its config (what the id hashes besides the code versions), its inputs (nodes), the ``perp``
command that builds it and how a sentence names it. Everything else reads this one table:
each stage computes its id and asks for its inputs by node, ``stages/plan.py`` says and
builds what a command needs, and ``perp sweep`` and ``perp study`` turn the nodes into jobs.

Pure functions of the config: no store is read and nothing is built here (a kind's build
function is its stage module's; ``stages/plan.py``, above the stages, maps kinds to them).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from perp_cli.config import driver_parameters, judged_scenario, portable, stage_config
from perp_cli.names import POLICIES, VARIANTS
from perp_cli.pipeline.runtime import Run
from perp_cli.policies.residual import OBSERVE
from perp_cli.policies.trpo import training_code
from perp_cli.store.kinds import KINDS, check_covers
from perp_cli.store.manifest import artifact_id as hashed_id
from perp_cli.store.versions import component_version

if TYPE_CHECKING:
    from perp_cli.store import Artifact


@dataclass(frozen=True)
class Node:
    """One artifact of the graph: its kind and what tells it from others of that kind."""

    kind: str
    delta: int | None = None
    variant: str | None = None
    policies: tuple[str, ...] = ()
    #: The id of an artifact recorded rather than computed (a drive): it is its own name.
    recorded: str | None = None

    @property
    def label(self) -> str:
        """ "pcp-d20", "dataset-d20", "dti", "vrp-d20", "eval-d20": a sweep's job key and,
        but for an imported PCP, the id's prefix."""
        if self.recorded is not None:
            return self.recorded
        if self.kind == "dti":
            return "dti"
        name = {"residual": self.variant, "eval": "eval"}.get(self.kind, self.kind)
        return f"{name}-d{self.delta}"


#: What a stage is handed to get its inputs: the artifact of a node, found or (under
#: ``--build-missing``) built; ``stages/plan.need`` makes one.
Need = Callable[[Node], "Artifact"]


def pcp(delta: int) -> Node:
    return Node("pcp", delta)


def dataset(delta: int) -> Node:
    return Node("dataset", delta)


def dti() -> Node:
    return Node("dti")


def residual(delta: int, variant: str) -> Node:
    return Node("residual", delta, variant)


def drive(drive_id: str) -> Node:
    """A person's drive (``perp drive``, design §12): data, named by its id, never built."""
    return Node("drive", recorded=drive_id)


def evaluation(delta: int, policies: Sequence[str]) -> Node:
    """The eval of ``policies`` (as given: the command's --policy first) at ``delta``."""
    return Node("eval", delta, policies=tuple(policies))


# --------------------------------------------------------------------------- configs


def pcp_config(run: Run, delta: int) -> dict:
    """What the PCP artifact depends on: its id is a hash of this (and the code versions).

    An imported PCP (``pcp.source = "authors"``) depends on nothing but its hold length:
    its weights come from outside, and ``perp import-pcp`` refuses to put other weights
    under an id that already holds some (unless --force, which makes what stands on it stale).
    """
    if run.cfg.pcp.source == "authors":
        return {"delta": delta, "source": "authors"}
    config = {"delta": delta, "seed": run.cfg.seed, **stage_config(run.cfg, "scenario", "pcp")}
    return (
        config
        | training_code(run.cfg.pcp)
        | driver_tag(run, run.cfg.pcp.driver)
        | portable.tag(run.cfg)
    )


def driver_tag(run: Run, driver: str) -> dict:
    """The ``[driver]`` keys a stage driven by ``driver`` depends on, only where any is away
    from its default: the paper's driver, and every id made before the driver models, add
    nothing."""
    params = driver_parameters(run.cfg, driver)
    return {"driver": params} if params else {}


def dataset_config(run: Run, delta: int) -> dict:
    config = {"delta": delta, "seed": run.cfg.seed, **stage_config(run.cfg, "scenario", "collect")}
    return config | portable.tag(run.cfg)


def dti_config(run: Run) -> dict:
    return {"seed": run.cfg.seed, **stage_config(run.cfg, "dti")} | portable.tag(run.cfg)


def residual_config(run: Run, delta: int, variant: str) -> dict:
    return (
        {
            "delta": delta,
            "variant": variant,
            "seed": run.cfg.seed,
            **stage_config(run.cfg, "scenario", "residual"),
        }
        | training_code(run.cfg.residual)
        | driver_tag(run, run.cfg.residual.driver)
        | portable.tag(run.cfg)
    )


def ordered_policies(policies: Sequence[str]) -> list[str]:
    """``policies`` in the tables' row order (``names.POLICIES``)."""
    return [p for p in POLICIES if p in policies]


def eval_config(run: Run, delta: int, policies: Sequence[str]) -> dict:
    # The eval keys that change no rollout (jobs, the report's bootstrap) are NotHashed.
    section = stage_config(run.cfg, "scenario", "eval")
    config = {
        "delta": delta,
        "seed": run.cfg.seed,
        "policies": ordered_policies(policies),
        **section,
    }
    if run.cfg.eval.seed is not None:
        # The episodes then follow eval.seed alone, and a trained policy's root seed is in
        # its input's id: an eval of the baselines is one artifact for every training seed.
        del config["seed"]
    config |= driver_tag(run, run.cfg.eval.driver) | portable.tag(run.cfg)
    judged = judged_scenario(run.cfg.scenario, run.cfg.eval.scenario)
    if judged.advised != 1:
        config["advised_eval_code"] = component_version("advised_eval")
    if judged.lanes != 1:
        config["lanes_eval_code"] = component_version("lanes_eval")
    # A wave damper's settings change its rollouts: hashed only when it is evaluated.
    for name in ("fs", "pi"):
        if name in policies or f"{name}-oracle" in policies:
            config[name] = stage_config(run.cfg, name)[name]
    return config


# --------------------------------------------------------------------------- the graph


@dataclass(frozen=True)
class Stage:
    """One kind's entry in the graph; every field a function of (run, node)."""

    config: Callable[[Run, Node], dict]
    inputs: Callable[[Run, Node], list[Node]]
    #: The ``perp`` arguments that build exactly this artifact (a sweep's job runs them).
    argv: Callable[[Run, Node], tuple[str, ...]]
    #: How a sentence names it: "no {what} in …: run `…`".
    what: Callable[[Run, Node], str]
    prefix: Callable[[Run, Node], str] = lambda run, node: node.label
    #: The command a plan line or a refusal names, when not ``perp`` + ``argv``.
    command: Callable[[Run, Node], str] | None = None
    #: Whether a refusal names the commands of its missing inputs first.
    names_missing_inputs: bool = False


def _residual_inputs(run: Run, node: Node) -> list[Node]:
    """Its frozen PCP, and the DTI if it observes the DTI's latent (PeRP)."""
    return [pcp(node.delta), *([dti()] if "latent" in OBSERVE[node.variant] else [])]


def _eval_inputs(run: Run, node: Node) -> list[Node]:
    """The PCP and the residuals among the policies (the rest learn nothing), in the order a
    plan line lists them: the PCP, then ``names.VARIANTS``. (The eval itself builds and
    records them in its tables' row order; the id sorts its inputs, so either order is it.)"""
    found = [pcp(node.delta)] if "pcp" in node.policies else []
    return found + [residual(node.delta, v) for v in VARIANTS if v in node.policies]


def _eval_argv(run: Run, node: Node) -> tuple[str, ...]:
    first, *others = node.policies
    return ("eval", "--delta", str(node.delta), "--policy", first, "--baselines", ",".join(others))


def _pcp_argv(run: Run, node: Node) -> tuple[str, ...]:
    if run.cfg.pcp.source == "authors":
        return ("import-pcp", "DIR", "--delta", str(node.delta))
    return ("train-pcp", "--delta", str(node.delta))


STAGES: dict[str, Stage] = {
    "pcp": Stage(
        config=lambda run, node: pcp_config(run, node.delta),
        inputs=lambda run, node: [],
        argv=_pcp_argv,
        what=lambda run, node: f"PCP for hold length {node.delta}",
        prefix=lambda run, node: (
            node.label + ("-authors" if run.cfg.pcp.source == "authors" else "")
        ),
    ),
    "dataset": Stage(
        config=lambda run, node: dataset_config(run, node.delta),
        inputs=lambda run, node: [pcp(node.delta)],
        argv=lambda run, node: ("collect", "--delta", str(node.delta)),
        what=lambda run, node: f"DTI dataset for hold length {node.delta}",
    ),
    "dti": Stage(
        config=lambda run, node: dti_config(run),
        # The protocol's δ set under this config, never whatever datasets the store holds;
        # then the drives whose trait it infers (none by default).
        inputs=lambda run, node: [
            *(dataset(d) for d in run.cfg.dti.deltas),
            *(drive(i) for i in run.cfg.dti.drives),
        ],
        argv=lambda run, node: ("train-dti",),
        what=lambda run, node: (
            f"DTI trained on the datasets of δ = {','.join(map(str, run.cfg.dti.deltas))}"
        ),
        # It needs them all: a refusal names every collect still to run, datasets first.
        names_missing_inputs=True,
    ),
    "residual": Stage(
        config=lambda run, node: residual_config(run, node.delta, node.variant),
        inputs=_residual_inputs,
        argv=lambda run, node: (
            "train-perp",
            "--delta",
            str(node.delta),
            "--variant",
            node.variant,
        ),
        what=lambda run, node: f"{node.variant} residual for hold length {node.delta}",
    ),
    "eval": Stage(
        config=lambda run, node: eval_config(run, node.delta, node.policies),
        inputs=_eval_inputs,
        argv=_eval_argv,
        what=lambda run, node: f"eval of {', '.join(node.policies)} at hold length {node.delta}",
        # A plan line names the `perp eval` being run: its --policy and --baselines are the
        # user's own.
        command=lambda run, node: f"perp eval --delta {node.delta}",
    ),
    # Recorded, not computed: its id is drawn when a person drives (``Node.recorded``).
    "drive": Stage(
        config=lambda run, node: {},
        inputs=lambda run, node: [],
        argv=lambda run, node: ("drive",),
        what=lambda run, node: f"drive {node.recorded}",
    ),
}


# Every kind other artifacts are made from has its stage here, and no other kind.
check_covers("perp_cli.pipeline.STAGES", STAGES, [k for k, spec in KINDS.items() if spec.node])


def inputs(run: Run, node: Node) -> list[Node]:
    """The nodes ``node`` is made from, under this config."""
    return STAGES[node.kind].inputs(run, node)


def artifact_id(run: Run, node: Node) -> str:
    """The id ``node`` has under this config: a hash of its config, the code versions of its
    kind and its inputs' ids (each computed here, so none needs to be on disk)."""
    if node.recorded is not None:
        return node.recorded
    stage = STAGES[node.kind]
    ids = [artifact_id(run, i) for i in stage.inputs(run, node)]
    return hashed_id(node.kind, stage.config(run, node), ids, stage.prefix(run, node))


def argv(run: Run, node: Node) -> tuple[str, ...]:
    return STAGES[node.kind].argv(run, node)


def command(run: Run, node: Node) -> str:
    """The command that makes ``node``, as a plan line or a refusal names it: the stage's own
    arguments, then the options that made this run's config and store (``run.flags``), so
    that, pasted, it builds this very artifact and not the default config's."""
    stage = STAGES[node.kind]
    typed = stage.command(run, node) if stage.command else " ".join(("perp", *argv(run, node)))
    return " ".join((typed, *run.flags))


def closure(run: Run, targets: Sequence[Node]) -> list[Node]:
    """Every node the targets need and the targets, once each, each after its inputs (depth
    first, inputs in their declared order)."""
    seen: list[Node] = []

    def visit(node: Node) -> None:
        if node not in seen:
            for needed in inputs(run, node):
                visit(needed)
            seen.append(node)

    for target in targets:
        visit(target)
    return seen


def node_of(kind: str, config: dict) -> Node:
    """The node an artifact of ``kind`` with this manifest config is."""
    if kind == "eval":
        return evaluation(config["delta"], config["policies"])
    return Node(kind, config.get("delta"), config.get("variant"))
