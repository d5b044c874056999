"""The package's shape (design §11): no import cycle, no import upwards through the layers
(the library never imports the CLI), no module over 450 lines, and no function over 80
lines unless its docstring says why it is long ("long because …", "long: …"). Pure logic
over the source's AST."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import perp_cli

PACKAGE = Path(__file__).resolve().parent.parent / "perp_cli"
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 80

#: The layers as the package declares them (``perp_cli.LAYERS``), as full module names.
LAYERS: tuple[tuple[str, ...], ...] = tuple(
    tuple(f"perp_cli.{path}" if path else "perp_cli" for path in layer) for layer in perp_cli.LAYERS
)
#: The package's face and the few names every layer shares: nothing else stays loose.
MAX_LOOSE_MODULES = 6


def _modules() -> dict[str, Path]:
    modules = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


MODULES = _modules()


def _imports(name: str, source: str, is_package: bool = False) -> set[str]:
    """perp_cli modules ``name`` imports, at any depth of its code: lazy imports and
    ``TYPE_CHECKING`` blocks included (a cycle through a function's import, or through a
    type, is still two modules that need each other). ``from package import submodule``
    imports the submodule; a package's ``__init__`` is a module like any other."""
    found: set[str] = set()
    package = name if is_package else name.rpartition(".")[0]

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in MODULES)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                child = f"{base}.{alias.name}"
                found.add(child if child in MODULES else base)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(source))
    return {m for m in found if m in MODULES and m != name}


GRAPH = {
    name: _imports(name, path.read_text(encoding="utf-8"), path.name == "__init__.py")
    for name, path in MODULES.items()
}


def _cycle(graph: dict[str, set[str]] = GRAPH) -> list[str] | None:
    """A cycle of ``graph`` (every edge counts, a package's ``__init__`` gathering its
    submodules included), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def walk(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := walk(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for name in sorted(graph):
        if name not in state and (found := walk(name)):
            return found
    return None


def test_no_import_cycle():
    cycle = _cycle()
    assert cycle is None, " → ".join(cycle)


def test_the_library_never_imports_the_cli():
    offenders = [
        name
        for name, imports in GRAPH.items()
        if not name.startswith(("perp_cli.cli", "perp_cli.__main__"))
        and any(m.startswith("perp_cli.cli") for m in imports)
    ]
    assert offenders == []


def _layer(name: str) -> int:
    best, found = -1, None
    for level, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            inside = prefix != "perp_cli" and name.startswith(prefix + ".")
            if (name == prefix or inside) and len(prefix) > best:
                best, found = len(prefix), level
    assert found is not None, f"{name} is in no layer of LAYERS"
    return found


def test_no_import_goes_up_a_layer():
    upward = [
        f"{name} (layer {_layer(name)}) imports {other} (layer {_layer(other)})"
        for name, imports in GRAPH.items()
        for other in sorted(imports)
        # A package's __init__ gathering its submodules is not an arrow between concerns.
        if _layer(other) > _layer(name) and other.rpartition(".")[0] != name
    ]
    assert upward == []


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_is_over_450_lines(name):
    lines = len(MODULES[name].read_text(encoding="utf-8").splitlines())
    assert lines <= MAX_MODULE_LINES, f"{MODULES[name].name} has {lines} lines: split it"


#: How a long function's docstring says why it is long: "… is long because …" or "Long: …"
#: (a docstring that merely holds the word, "belongs" or "a long ring", does not).
SAYS_WHY = re.compile(r"\blong(?: because\b|:)", re.IGNORECASE)


def _unexplained(source: str) -> list[str]:
    """The functions of ``source`` over ``MAX_FUNCTION_LINES`` whose docstring does not say
    why they are long (``SAYS_WHY``)."""
    return [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
        and not SAYS_WHY.search(ast.get_docstring(node) or "")
    ]


@pytest.mark.parametrize("name", sorted(MODULES))
def test_a_long_function_says_why(name):
    unexplained = _unexplained(MODULES[name].read_text(encoding="utf-8"))
    assert unexplained == [], f"{name}: a function over {MAX_FUNCTION_LINES} lines says why"


@pytest.mark.parametrize(
    ("docstring", "explained"),
    [
        ("It belongs here.", False),
        ("Drives a long ring.", False),
        ("", False),
        ("It is long because every branch is one case of the protocol.", True),
        ("Long: one case per kind, in the order the table lists them.", True),
    ],
)
def test_says_why_takes_only_a_reason(docstring, explained):
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES))
    source = f"def f():\n    {docstring!r}\n{body}"
    assert (_unexplained(source) == []) is explained


def test_the_rules_can_fail():
    # The checks above would pass on a package without long code; these could not.
    assert _layer("perp_cli.cli.stage_commands") > _layer("perp_cli.stages.plan")
    assert _layer("perp_cli.viz.ring") < _layer("perp_cli.viz.replay")
    assert _layer("perp_cli.sim.ring_env") < _layer("perp_cli.policies.trpo")
    assert _layer("perp_cli.report.tables") < _layer("perp_cli.sim.metrics")


def test_a_cycle_through_a_type_or_a_package_init_counts():
    # A submodule that takes a name from its package's __init__, which imports it back.
    assert _cycle({"perp_cli.sim": {"perp_cli.sim.vec"}, "perp_cli.sim.vec": {"perp_cli.sim"}})
    typed = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from perp_cli.store.manifest import M\n"
    )
    assert _imports("perp_cli.store.manifest_rules", typed) == {"perp_cli.store.manifest"}
    # `from package import submodule` names the submodule, not the package's own names.
    assert _imports("perp_cli.sim.vec", "from perp_cli.sim import network\n") == {
        "perp_cli.sim.network"
    }


def test_the_graph_is_read():
    # The checks above would pass on an empty graph; this one could fail.
    assert "perp_cli.sim.options" in GRAPH["perp_cli.sim.ring_env"]
    assert "perp_cli.store.manifest" in GRAPH["perp_cli.store"]


def test_few_modules_are_loose_at_the_top():
    loose = sorted(path.name for path in PACKAGE.glob("*.py"))
    assert len(loose) <= MAX_LOOSE_MODULES, f"perp_cli/ holds {len(loose)} loose modules: {loose}"


def test_every_package_is_in_a_layer():
    # A new package placed in no layer would fail _layer for its modules; this names it.
    packages = sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists())
    placed = {path.split(".")[0] for layer in perp_cli.LAYERS for path in layer}
    assert [p for p in packages if p not in placed] == []
