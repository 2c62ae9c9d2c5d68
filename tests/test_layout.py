"""The package's architecture: no import cycle, deferred imports included."""

from __future__ import annotations

import ast
from pathlib import Path

import mecc_nlp

PACKAGE = Path(mecc_nlp.__file__).parent


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """Every module of the package and the package modules it imports, at any depth of its
    code (imports inside functions count: a deferred import only hides a cycle)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        base = name.split(".") if is_pkg else name.split(".")[:-1]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    root = base[: len(base) - node.level + 1]
                    mod = ".".join(root + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
            for t in targets:
                if (t in modules or t.startswith("mecc_nlp.scenarios")) and t != name:
                    deps.add(t)
        # the package's own __init__ is imported with every submodule: not an edge of the design
        deps.discard("mecc_nlp")
        graph[name] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v) :] + [v]
            if state.get(v) is None:
                found = visit(v)
                if found:
                    return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if state.get(u) is None:
            found = visit(u)
            if found:
                return found
    return None


def test_the_package_has_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_check_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_methods_do_not_import_the_driver_or_each_other():
    g = import_graph()
    builtin = {"mecc_nlp.methods.nlp", "mecc_nlp.methods.reduced", "mecc_nlp.methods.gradient"}
    for m in builtin:
        assert "mecc_nlp.driver" not in g[m], m
        assert not (g[m] & (builtin - {m})), (m, g[m] & builtin)


def test_the_library_imports_no_scenario():
    # the scenario loader finds scenarios by name, and the command line's paper reproduction (an
    # RPV study) is loaded from beside the RPV scenario when that command runs; nothing else may
    allowed = {"mecc_nlp.model.scenario", "mecc_nlp.cli"}
    graph = import_graph()
    assert "mecc_nlp.scenarios" in graph["mecc_nlp.model.scenario"]  # the check sees scenario imports
    for name, deps in graph.items():
        if name.startswith("mecc_nlp.scenarios") or name in allowed:
            continue
        assert not any(d.startswith("mecc_nlp.scenarios") for d in deps), (name, deps)


def test_every_subpackage_is_installed():
    # setuptools installs only the packages listed: a subpackage missing there is missing from a
    # normal (non-editable) install, while an editable one still finds it
    import tomllib

    listed = set(tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {_module_name(p.parent / "__init__.py") for p in PACKAGE.rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)
