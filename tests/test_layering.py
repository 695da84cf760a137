"""The folders are the architecture: imports go one way (no cycles between modules, no package
importing one above it), counting lazy imports inside functions too, since they are cycles all the same."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "grammars", "backends", "agent", "training", "kspserver")
# what each package may import of ours (besides itself): the layering, bottom up
ALLOWED = {"sim": set(), "grammars": set(), "backends": {"grammars"}, "agent": {"sim", "grammars", "backends"},
           "training": {"sim", "grammars", "backends", "agent"},
           "kspserver": {"sim"}}  # a kRPC server over the simulator; only the `agent serve` entry point loads it


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Our modules that `name` imports anywhere in its file (a package import counts as its __init__)."""
    found = set()
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def test_no_package_imports_one_above_it():
    bad = [(m, t) for m, ts in _graph().items() for t in ts
           if t.split(".")[0] != m.split(".")[0] and t.split(".")[0] not in ALLOWED[m.split(".")[0]]]
    assert bad == []


def test_no_import_cycles_between_modules():
    graph = _graph()
    # a package's __init__ re-exporting its submodules is the package's face, not a dependency
    # of those submodules on each other: drop edges from a package to its own children
    for m, ts in graph.items():
        graph[m] = {t for t in ts if not t.startswith(m + ".")}
    cycles, state = [], {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert cycles == []


def test_the_check_sees_a_lazy_import_cycle(tmp_path):
    """The checker itself: an import inside a function is an edge."""
    a = tmp_path / "a.py"
    a.write_text("def f():\n    from grammars import free\n")
    assert _imports("grammars.formats", a, {"grammars", "grammars.free"}) == {"grammars", "grammars.free"}
