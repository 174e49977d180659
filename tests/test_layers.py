"""The application in layers (docs/design.md): one-way imports, no import circle, no borrowed private names.

Not physics: these check the architecture the physics relies on - analytic/ (the paper's model) never
imports the application or MuJoCo, the import graph of both packages (imports inside functions
included) has no cycle, no module imports another's private (_underscore) names, and rendering
holds no command-line parsing.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("analytic", "snake_mj")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            rel = p.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = p
    return out


def _imports(path: Path, name: str, modules: dict[str, Path]) -> list[tuple[str, list[str]]]:
    """(imported module, names taken from it) for every import statement in the file, at any depth."""
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            base = node.module
            if node.level:  # relative import
                base = ".".join(name.split(".")[:-node.level] + [node.module])
            names = [a.name for a in node.names]
            sub = [f"{base}.{n}" for n in names if f"{base}.{n}" in modules]
            found.append((base, [n for n in names if f"{base}.{n}" not in modules]))
            found += [(s, []) for s in sub]
    return found


def _graph() -> tuple[dict[str, set[str]], list[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    private = []
    for m, p in modules.items():
        for target, names in _imports(p, m, modules):
            if target in modules and target != m:
                graph[m].add(target)
                private += [f"{m} imports {target}.{n}" for n in names if n.startswith("_")]
    return graph, private


def test_analytic_never_imports_the_application_or_mujoco():
    """analytic/ is the paper's model: numpy/scipy (and numba) only - no snake_mj, no mujoco."""
    modules = _modules()
    for m, p in modules.items():
        if not m.startswith("analytic"):
            continue
        for target, _ in _imports(p, m, modules):
            assert not target.startswith(("snake_mj", "mujoco")), f"{m} imports {target}"


def test_import_graph_has_no_cycle():
    """The arrows go one way (physics -> drivers -> orbits -> studies -> report/CLI): no module reaches
    itself through imports, counting imports inside functions."""
    graph, _ = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_module_imports_another_modules_private_names():
    """A name with a leading underscore is its module's own business."""
    _, private = _graph()
    assert private == []


def test_rendering_has_no_command_line_parsing():
    """snake_mj/render/ draws and encodes; the `snake render` command lives in snake_mj/cli/."""
    for p in (ROOT / "snake_mj" / "render").rglob("*.py"):
        assert "argparse" not in p.read_text(), p
