"""The folders are the architecture: imports go one way (no cycles between modules, no package
importing one above it), counting lazy imports inside functions too, since they are cycles all the same,
and counting what is loaded by name: a registry's table of module names (the games, the engines) is an
import of each module it names."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "grammars", "backends", "agent", "comparison", "training", "kspserver")
# what each package may import of ours (besides itself): the layering, bottom up
ALLOWED = {"sim": set(), "grammars": set(), "backends": {"grammars"}, "agent": {"sim", "grammars", "backends"},
           "comparison": {"sim", "grammars", "backends", "agent"},  # the study system: `agent compare`, by entry point
           "training": {"sim", "grammars", "backends", "agent"},
           "kspserver": {"sim"}}  # a kRPC server over the simulator; only the `agent serve` entry point loads it


# module that loads by name (importlib) -> (the module holding its table, the table's name): each
# string in the table ("pkg.mod" or "pkg.mod:Class") is an import of that module by the loader; a
# module that only reads the names (models.toml checking engine names, say) imports none of them
REGISTRIES = {"agent.games": ("agent.games", "REGISTRY"), "sim.games": ("sim.games", "GAMES"),
              "backends": ("backends.engines", "ENGINES"),
              "comparison.running.executors": ("comparison.running.executors", "EXECUTORS")}
# modules that load a module named at run time by the user (not ours): the worker's `prepare` hook
LOADS_USERS_CODE = {"comparison.running.worker"}
# inside a package: rooms that may not import another (running writes results, reading reads them,
# the command uses both)
SUBLAYERS = {"comparison.running": {"comparison.reading", "comparison.cli"}, "comparison.reading": {"comparison.cli"}}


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


def _registry(path: Path, table: str) -> set[str]:
    """The module names in the module-level assignment to `table` in `path` (strings, ":Class" cut)."""
    for node in ast.parse(path.read_text()).body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        if any(isinstance(t, ast.Name) and t.id == table for t in targets) and node.value is not None:
            return {c.value.partition(":")[0] for c in ast.walk(node.value)
                    if isinstance(c, ast.Constant) and isinstance(c.value, str) and "." in c.value}
    raise AssertionError(f"{path} has no table {table}")


def _loaded_by_name(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Each registry's module -> the modules its table names (edges the AST of an import cannot show)."""
    out = {}
    for owner, (holder, table) in REGISTRIES.items():
        names = _registry(mods[holder], table)
        unknown = {n for n in names if n not in mods}
        assert not unknown, f"{owner}.{table} names modules that do not exist: {sorted(unknown)}"
        out[owner] = names
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def _full_graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(the import graph with registry edges, the registry edges alone)."""
    graph, by_name = _graph(), _loaded_by_name(_modules())
    for owner, names in by_name.items():
        graph[owner] |= names
    return graph, by_name


def _cycles(graph: dict[str, set[str]], keep: dict[str, set[str]] | None = None) -> list[list[str]]:
    """Import cycles. A package's __init__ re-exporting its submodules is the package's face, not a
    dependency of those submodules on each other: edges from a package to its own children are
    dropped, except those in `keep` (a registry loading its children by name is a real dependency)."""
    keep = keep or {}
    graph = {m: {t for t in ts if not t.startswith(m + ".") or t in keep.get(m, ())} for m, ts in graph.items()}
    cycles, state = [], {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    return cycles


def test_no_package_imports_one_above_it():
    graph, _ = _full_graph()
    bad = [(m, t) for m, ts in graph.items() for t in ts
           if t.split(".")[0] != m.split(".")[0] and t.split(".")[0] not in ALLOWED[m.split(".")[0]]]
    assert bad == []


def test_no_room_inside_a_package_imports_one_above_it():
    graph, _ = _full_graph()
    bad = [(m, t) for m, ts in graph.items() for t in ts for room, above in SUBLAYERS.items()
           if (m == room or m.startswith(room + ".")) and any(t == a or t.startswith(a + ".") for a in above)]
    assert bad == []


def test_no_top_level_package_holds_over_a_third_of_the_code():
    lines = {pkg: sum(len(p.read_text().splitlines()) for p in (ROOT / pkg).rglob("*.py")) for pkg in PACKAGES}
    total = sum(lines.values())
    assert {pkg: n for pkg, n in lines.items() if n > total / 3} == {}, lines


def test_no_import_cycles_between_modules():
    graph, by_name = _full_graph()
    assert _cycles(graph, by_name) == []


def test_every_load_by_name_is_a_registry_the_check_reads():
    """`importlib.import_module` only where a table of names is read above (or a user's own module
    is named at run time), so no module is loaded by a name this check cannot see."""
    loaders = set()
    for m, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr == "import_module" or (
                    isinstance(node, ast.Name) and node.id == "import_module"):
                loaders.add(m)
    assert loaders <= set(REGISTRIES) | LOADS_USERS_CODE, sorted(loaders - set(REGISTRIES) - LOADS_USERS_CODE)


def test_the_check_sees_a_cycle_through_a_registry(tmp_path):
    """A cycle planted through loading by name: a game's baseline that asks the games' registry (as
    `agent.games.pe1.policies` once did, through `make_policy(game=)`) closes
    policies -> agent.games -> (REGISTRY) agent.games.pe1 -> policies."""
    graph, by_name = _full_graph()
    planted = tmp_path / "policies.py"
    planted.write_text((ROOT / "agent/games/pe1/policies.py").read_text()
                       + "\n\ndef _ask(name):\n    from agent import games\n\n    return games.get(name)\n")
    copy = {m: set(ts) for m, ts in graph.items()}
    copy["agent.games.pe1.policies"] = _imports("agent.games.pe1.policies", planted, set(graph))
    cycles = _cycles(copy, by_name)
    assert any({"agent.games", "agent.games.pe1.policies"} <= set(c) for c in cycles), cycles
    # without the registry's edges the same planted import hides the cycle: what the old check missed
    blind = {m: set(ts) for m, ts in copy.items()}
    for owner, names in by_name.items():
        blind[owner] = _graph()[owner]
    assert _cycles(blind) == []


def test_the_check_sees_a_lazy_import_cycle(tmp_path):
    """The checker itself: an import inside a function is an edge."""
    a = tmp_path / "a.py"
    a.write_text("def f():\n    from grammars import free\n")
    assert _imports("grammars.formats", a, {"grammars", "grammars.free"}) == {"grammars", "grammars.free"}
