"""The kinds of artifact, declared once (design §8): what each is called, how its id reads,
what it is made from, the code whose version is in its id, and how it is made again.

Every part of perp that names a kind reads this table: the store's folders and listings
(``KIND_NAMES``), the manifest's ``Kind`` and the trust rules' id patterns
(``manifest_rules``), the code versions (``versions.KIND_COMPONENTS``), the stage graph
(``perp_cli.pipeline``, whose ``STAGES`` must cover exactly the kinds with a ``command``), the
plan's builders, ``perp artifacts reproduce`` (``rebuilt``) and a sweep's order
(``training_order``). Adding a kind is one entry here plus its stage: a check at import
names whatever was left out.

Pure data and the names it needs: nothing here reads a store or imports a stage.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from perp_cli.names import VARIANTS

#: An id's hold-length part and its hash: ``<prefix>-<12 hex>``, the prefix per kind.
DELTA_PATTERN = r"d[1-9][0-9]*"
HEX_PATTERN = r"[0-9a-f]{12}"


@dataclass(frozen=True)
class KindSpec:
    """One kind of artifact."""

    name: str
    #: The regex of an id before its ``-<12 hex>``: the prefix its stage gives it.
    prefix_pattern: str
    #: The kinds an artifact of this kind may stand on (its manifest's inputs).
    inputs: tuple[str, ...]
    #: The code-version components in its id (``perp_cli/store/code_versions.json``).
    components: tuple[str, ...]
    #: The ``perp`` command that computes one from its config; None for what is not
    #: computed from a config (a person's drive, recorded) or renders others (a report).
    command: str | None
    #: The files it holds (a folder ends in "/"); the stages' file constants are held to it.
    files: tuple[str, ...]
    #: Where a sweep's plan puts it within one seed: training first, then what reads it.
    training_order: int
    #: Whether other artifacts are made from it: a node of the stage graph
    #: (``perp_cli.pipeline.STAGES``), computed or recorded.
    node: bool
    #: Why it is what it is: what ``perp artifacts reproduce`` and the docs say of it.
    about: str
    #: For a kind it does not rebuild, what ``perp artifacts reproduce`` says to do instead.
    instead: str = ""

    @property
    def rebuilt(self) -> bool:
        """Whether ``perp artifacts reproduce`` can make it again from its config."""
        return self.command is not None


_VARIANTS = "|".join(VARIANTS)

#: In dependency order, but for ``drive``: a drive (``perp drive``, design §12) is recorded
#: from a person, not computed; it may stand on a residual, and a DTI may read it
#: (``dti.drives``).
KINDS: dict[str, KindSpec] = {
    spec.name: spec
    for spec in (
        KindSpec(
            "pcp",
            rf"pcp-{DELTA_PATTERN}(?:-authors)?",
            inputs=(),
            components=("env", "policies", "pcp"),
            command="train-pcp",
            # An imported PCP holds the authors' weights and release config instead.
            files=(
                "model.zip",
                "training_curve.parquet",
                "tensorboard/",
                "authors_pcp.npz",
                "release_config.yaml",
            ),
            training_order=0,
            node=True,
            about="a piecewise-constant policy, trained (or the authors', imported)",
        ),
        KindSpec(
            "dataset",
            rf"dataset-{DELTA_PATTERN}",
            inputs=("pcp",),
            components=("env", "policies", "dti", "dataset"),
            command="collect",
            files=("windows.parquet",),
            training_order=1,
            node=True,
            about="the DTI's windows, collected under a PCP's advice",
        ),
        KindSpec(
            "dti",
            r"dti",
            inputs=("dataset", "drive"),
            components=("dti", "train_dti"),
            command="train-dti",
            files=(
                "model.pt",
                "model.json",
                "loss_curves.parquet",
                "latent.png",
                "drive_latents.parquet",
            ),
            training_order=1,
            node=True,
            about="the driver trait inference, an LSTM VAE",
        ),
        KindSpec(
            "residual",
            rf"(?:{_VARIANTS})-{DELTA_PATTERN}",
            inputs=("pcp", "dti"),
            components=("env", "policies", "dti", "residual"),
            command="train-perp",
            files=("model.zip", "training_curve.parquet", "tensorboard/"),
            training_order=2,
            node=True,
            about="a residual policy on a PCP (PeRP, V-RP or TA-RP)",
        ),
        KindSpec(
            "eval",
            rf"eval-{DELTA_PATTERN}",
            inputs=("pcp", "residual"),
            components=("env", "emissions", "policies", "dti", "eval"),
            command="eval",
            files=("rollouts.parquet", "trajectories.parquet"),
            training_order=2,
            node=True,
            about="paired SUMO rollouts of policies and baselines",
        ),
        KindSpec(
            "report",
            r"report",
            inputs=("eval", "drive"),
            components=("report",),
            command=None,
            # Its tables and figures, per format and δ: declared by ``perp_cli.report.files``.
            files=(),
            training_order=3,
            node=False,
            about="a rendering of evals, not a computation",
            instead="rerun `perp report` on its evals instead.",
        ),
        KindSpec(
            "drive",
            # Its hex is drawn, not hashed from a config: each drive is a person's own data.
            rf"drive-(?:none|osl|(?:pcp|perp)-{DELTA_PATTERN})",
            inputs=("pcp", "residual", "dti"),
            # What a drive's rows depend on besides the person: the ring, the advice, the DTI.
            components=("env", "policies", "dti", "drive"),
            command=None,
            files=("steps.parquet", "ring.parquet", "simulated.parquet"),
            training_order=3,
            node=True,
            about="a person's drive, recorded, not computed",
            instead="there is nothing to rebuild it from, and `perp artifacts verify` checks its "
            "files.",
        ),
        KindSpec(
            "tune",
            r"tune",
            inputs=("pcp",),
            components=("policies", "twin", "tune"),
            # A search: `perp tune FILE` again reuses every trial's PCP and its journal.
            command=None,
            files=(
                "study.journal",
                "trials.parquet",
                "best.toml",
                "history.png",
                "importance.png",
            ),
            training_order=3,
            node=False,
            about="an Optuna search over a PCP's recipe, its trials' PCPs its inputs",
            instead="rerun `perp tune` on its tune file (each trial's PCP is reused) and `perp "
            "artifacts reproduce` a trial's PCP instead.",
        ),
    )
}
_unsaid = [name for name, spec in KINDS.items() if not spec.rebuilt and not spec.instead]
if _unsaid:  # a bug in perp: reproduce would refuse these without saying what to do
    raise RuntimeError(f"perp_cli.store.kinds: {_unsaid} need an `instead` sentence.")
#: The kinds' names in dependency order (a store's folders, ``--kind``'s choices).
KIND_NAMES: tuple[str, ...] = tuple(KINDS)


def check_covers(what: str, kinds: Iterable[str], expected: Iterable[str] | None = None) -> None:
    """Raise (a bug in perp, not the user's) unless ``kinds`` names exactly the ``expected``
    kinds (every kind by default): a table keyed by kind that missed one, or kept a kind
    that is gone."""
    want = set(KIND_NAMES if expected is None else expected)
    have = set(kinds)
    if have != want:
        raise RuntimeError(
            f"{what} covers the kinds {sorted(have)}, but perp_cli.store.kinds declares "
            f"{sorted(want)}: add or remove the missing ones there or here."
        )


def computed() -> tuple[str, ...]:
    """The kinds a stage computes from a config (``command`` set), in dependency order."""
    return tuple(name for name, spec in KINDS.items() if spec.rebuilt)
