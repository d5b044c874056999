"""Code versions: the part of an artifact id that follows the code, not the config.

An id hashes the stage's config and its inputs' ids; that alone cannot see a change to the
code that turns config into results (a new way to place cars, a fixed reward). So each
*component* of the package has an integer version in ``code_versions.json``, and an artifact's
id also hashes the versions of the components its kind runs (``KIND_COMPONENTS``). Bump a
component (``perp versions bump env``, plus a CHANGELOG line) when a change can
change results: every id built on it changes, and the old artifacts are never served again.

The JSON also records, per component, the fingerprints of the source that a version was
accepted for: a hash of each module's syntax tree with docstrings removed, so that comments,
docstrings and formatting never count. ``tests/store/test_code_versions.py`` fails when a
component's source no longer matches any fingerprint of its version. A change that keeps
results exactly (a refactor, checked by rerunning ``perp eval --quick``) is recorded with
``perp versions accept COMPONENT``; any other with ``bump``.

Reading the versions is cheap (one small JSON) and imports nothing heavy; fingerprints are
computed only by the test and this module's command line.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import sys
from pathlib import Path

from perp_cli.store.kinds import KINDS

# The components' globs are relative to the package; the versions live beside this module.
PACKAGE_DIR = Path(__file__).resolve().parent.parent
VERSIONS_FILE = Path(__file__).resolve().parent / "code_versions.json"

#: The modules of each component, as globs relative to the package directory.
COMPONENTS: dict[str, tuple[str, ...]] = {
    # The ring, the driver, the env and its metrics: everything a rollout's numbers depend on
    # (but its emissions, below).
    # ``names.py``: the PCP's levels (``pcp_speed``) turn an action into advice.
    "env": ("sim/*.py", "seeding.py", "names.py"),
    # The fleet's CO2 and fuel: only an eval keeps an emission figure.
    "emissions": ("sim/emissions.py",),
    # Frozen advisors and TRPO training: how a policy artifact turns states into advice.
    "policies": ("policies/*.py",),
    "dti": ("dti/*.py",),
    # The trainers' one trial loop (``stages/trials.py``) is in both PCP's and the residuals'.
    "pcp": ("stages/train_pcp.py", "stages/import_pcp.py", "stages/trials.py"),
    "dataset": ("stages/collect.py",),
    "train_dti": ("stages/train_dti.py",),
    "residual": ("stages/train_perp.py", "stages/trials.py"),
    "eval": ("stages/evaluate.py", "pipeline/rollouts.py"),
    # The rollouts of several advised cars (``scenario.advised`` > 1): in the id of such an
    # eval only (``pipeline.eval_config``), so a change to them never touches a one-car eval.
    "advised_eval": ("pipeline/rollouts.py",),
    # A ring of several lanes (``scenario.lanes`` > 1, trained on or judged on): in the id of
    # such an eval only, so a change to its code (its OSL speed, its leader, its lane
    # changes) never touches a one-lane eval. Globs, not names: a module named outright
    # would leave ``env``'s and ``policies``' globs, and these stay theirs too.
    "lanes_eval": (
        "policies/osl.p[y]",
        "sim/network.p[y]",
        "sim/sumo_ring.p[y]",
        "sim/metrics.p[y]",
    ),
    # ``names.py``: the display names and the metrics' labels and decimals a table prints.
    "report": (
        "stages/report.py",
        "stages/latest.py",
        "stages/drive_report.py",
        "report/*.py",
        "names.py",
    ),
    # The numpy twin of the ring: in the id of what it trained only (``component_version``),
    # so a twin change never touches a SUMO-trained artifact.
    "twin": ("twin/*.py",),
    # perp's TRPO update (``update = "fast"``): likewise only in the id of what it trained.
    "fast_trpo": ("fast_trpo/*.py",),
    # A person's drive (``perp drive``): the sim loop, the advice, the page, the recording.
    "drive": ("drive/*.py", "drive/page.html", "stages/drive.py"),
    # ``perp tune``: the search space, the loop, its twin score and its files.
    "tune": ("tune/*.py",),
}

#: The components whose code makes an artifact of each kind (``perp_cli.store.kinds``).
KIND_COMPONENTS: dict[str, tuple[str, ...]] = {
    name: spec.components for name, spec in KINDS.items()
}


@functools.cache
def _recorded() -> dict[str, dict]:
    return json.loads(VERSIONS_FILE.read_text())


def code_versions(kind: str) -> dict[str, int]:
    """``{component: version}`` for the components an artifact of ``kind`` is made by."""
    recorded = _recorded()
    return {name: int(recorded[name]["version"]) for name in KIND_COMPONENTS[kind]}


def component_version(name: str) -> int:
    """One component's version (for a stage that depends on it only under some config)."""
    return int(_recorded()[name]["version"])


# --------------------------------------------------------------------------- fingerprints


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if (
                body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)
            ):
                node.body = body[1:] or [ast.Pass()]
    return tree


def component_files(component: str) -> list[Path]:
    """The component's modules. A module a component names outright (no wildcard) leaves
    the globs of every component that does not (``sim/emissions.py`` is not ``env``'s); one
    that several name outright is each of theirs (``stages/trials.py``)."""

    def named(patterns) -> set[Path]:
        return {PACKAGE_DIR / p for p in patterns if not any(c in p for c in "*?[")}

    claimed = set().union(*(named(p) for n, p in COMPONENTS.items() if n != component))
    files: set[Path] = set()
    for pattern in COMPONENTS[component]:
        files.update(PACKAGE_DIR.glob(pattern))
    return sorted(files - (claimed - named(COMPONENTS[component])))


def fingerprint(component: str) -> str:
    """A hash of the component's code: its modules' syntax trees without docstrings (and any
    other file it names, such as a page, as bytes)."""
    digest = hashlib.sha256()
    for path in component_files(component):
        digest.update(path.relative_to(PACKAGE_DIR).as_posix().encode())
        if path.suffix != ".py":
            # A file that is no Python (the drive's page) counts byte for byte.
            digest.update(path.read_bytes())
            continue
        tree = _strip_docstrings(ast.parse(path.read_text(encoding="utf-8")))
        digest.update(ast.dump(tree, include_attributes=False).encode())
    return digest.hexdigest()[:16]


def unrecorded() -> list[str]:
    """One line per component whose code matches no fingerprint of its recorded version."""
    recorded = json.loads(VERSIONS_FILE.read_text())
    problems = []
    for component in COMPONENTS:
        entry = recorded.get(component)
        if entry is None:
            problems.append(f"{component}: not in {VERSIONS_FILE.name}")
        elif fingerprint(component) not in entry["fingerprints"]:
            problems.append(
                f"{component}: its code changed since version {entry['version']} was recorded: "
                f"`perp versions bump {component}` if results can change (and a CHANGELOG "
                f"line), `perp versions accept {component}` if they cannot"
            )
    return problems


def _write(recorded: dict) -> None:
    VERSIONS_FILE.write_text(json.dumps(recorded, indent=2, sort_keys=True) + "\n")


def main(argv: list[str]) -> int:
    usage = "usage: perp versions check | bump COMPONENT | accept COMPONENT"
    if not argv or argv[0] not in ("check", "bump", "accept"):
        print(usage, file=sys.stderr)
        return 2
    recorded = json.loads(VERSIONS_FILE.read_text())
    if argv[0] == "check":
        problems = unrecorded()
        for line in problems:
            print(line)
        if not problems:
            print("ok: every component's code matches its recorded version.")
        return 1 if problems else 0
    if len(argv) != 2 or argv[1] not in COMPONENTS:
        print(f"{usage}; components: {', '.join(COMPONENTS)}", file=sys.stderr)
        return 2
    component = argv[1]
    entry = recorded.setdefault(component, {"version": 0, "fingerprints": []})
    current = fingerprint(component)
    if argv[0] == "bump":
        entry["version"] = int(entry["version"]) + 1
        entry["fingerprints"] = [current]
    elif current not in entry["fingerprints"]:
        entry["fingerprints"].append(current)
    _write(recorded)
    print(f"{component}: version {entry['version']}, fingerprint {current}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
