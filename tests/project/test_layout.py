"""The package layout (docs/architecture.md): the import graph of offboard/ and sim_bridge/,
read with ``ast`` from the source (nothing imported).

- Module-level imports (the ones at the top of a module, run when it is imported) form no
  cycle between modules, and neither do all imports (lazy ones inside functions included):
  two modules that need each other share a third below both.
- All imports, including those inside functions (the CLI imports its commands lazily, to
  start fast), form no cycle between packages, and every arrow between two packages points
  down the layers: an edge imports the core, never the other way.
- No module is over 650 lines; the top level of ``offboard/`` holds packages and the entry
  modules only.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import REPO

ROOTS = ("offboard", "sim_bridge")
MAX_LINES = 650
TOP_LEVEL_MODULES = {"__init__.py", "__main__.py", "config.py", "controllers.py"}

# The layers, lowest first: a package may import its own modules and those of lower layers only.
# offboard.config (the preset loader, YAML files in) sits between the pure laws and the edges.
LAYERS = (
    ("offboard.core",),  # geometry, params, types, trajectories, allocation, metrics: pure
    ("offboard.control",),  # the paper's cascade and the baselines: pure
    ("offboard.config",),
    ("offboard.controllers",),  # the controllers by name (the registry; reads the paper preset)
    ("offboard.mavlink", "offboard.bus"),  # the two edges to the outside, independent of each other
    ("offboard.process",),  # real time, child processes, the garbage collector off the deadlines
    # the bundled vehicle by concept: its physics, its emulated autopilots, its wire faces, its process
    ("sim_bridge.physics",),
    ("sim_bridge.autopilots",),
    ("sim_bridge.faces",),
    ("sim_bridge",),
    ("offboard.flight",),  # the loop, the mission, the outputs (above the bundled vehicle, never below)
    ("offboard.lab",),  # compare, faults, relay, tune, SITL harness, plots
    ("offboard.cli",),
    ("offboard", "offboard.__main__"),  # the lazy public API and `python -m offboard`
)
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _modules() -> dict[str, Path]:
    found = {}
    for root in ROOTS:
        for p in sorted((REPO / root).rglob("*.py")):
            parts = list(p.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = p
    return found


MODULES = _modules()


def _target(name: str) -> str | None:
    """The project module an imported dotted name lives in (longest known prefix)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        cand = ".".join(parts[:n])
        if cand in MODULES:
            return cand
    return None


def _imports(module: str, path: Path) -> list[tuple[str, bool]]:
    """(imported project module, at module level) for every import statement of ``module``."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(node) for node in tree.body}
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_pkg else module.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in MODULES else mod for a in node.names]
        for n in names:
            t = _target(n)
            if t is not None and t != module:
                out.append((t, id(node) in top))
    return out


def _package(module: str) -> str:
    """offboard.X.y -> offboard.X, sim_bridge.X.y -> sim_bridge.X; a top-level module of offboard
    (config, __main__) is its own, one of sim_bridge (the vehicle process) is sim_bridge."""
    parts = module.split(".")
    if parts[0] == "sim_bridge":
        is_sub = len(parts) > 1 and (REPO / "sim_bridge" / parts[1]).is_dir()  # physics, autopilots, faces
        return ".".join(parts[:2]) if is_sub else "sim_bridge"
    if len(parts) == 1:
        return "offboard"
    return ".".join(parts[:2])


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of a directed graph as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


EDGES = {m: _imports(m, p) for m, p in MODULES.items()}


def test_the_walk_sees_the_project():
    """The graph is not empty by accident: known modules and known arrows are in it."""
    assert {"offboard.core.params", "offboard.control.cascade", "offboard.mavlink.transport",
            "offboard.flight.mavlink_flight", "offboard.cli.main", "sim_bridge.physics.dynamics",
            "offboard.process.rt"} <= set(MODULES)
    assert ("offboard.core.params", True) in EDGES["offboard.control.cascade"]
    assert ("offboard.cli.fly", False) in EDGES["offboard.cli.main"]  # a lazy import is seen too


def test_no_cycle_between_modules_at_import_time():
    graph = {m: {t for t, top in e if top} for m, e in EDGES.items()}
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_no_cycle_between_modules_counting_lazy_imports():
    graph = {m: {t for t, _top in e} for m, e in EDGES.items()}
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_lazy_cycle_check_can_fail():
    """The walk sees a cycle made only of lazy imports (as one between cli.fly and cli.sitl
    would be)."""
    assert _cycle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]
    assert ("offboard.cli.sitl", False) in EDGES["offboard.cli.fly"]


def test_no_cycle_between_packages_counting_lazy_imports():
    graph: dict[str, set[str]] = {}
    for m, e in EDGES.items():
        for t, _top in e:
            a, b = _package(m), _package(t)
            if a != b:
                graph.setdefault(a, set()).add(b)
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_arrows_point_down_the_layers():
    assert set(RANK) >= {_package(m) for m in MODULES}, "a package without a layer: add it to LAYERS"
    wrong = sorted(f"{m} -> {t}" for m, e in EDGES.items() for t, _top in e
                   if _package(m) != _package(t) and RANK[_package(t)] >= RANK[_package(m)])
    assert not wrong, "\n".join(wrong)


def test_the_pure_core_imports_no_io():
    """offboard.core and offboard.control: no sockets, files, clocks, processes or pymavlink."""
    banned = {"socket", "select", "subprocess", "time", "os", "pymavlink", "zenoh", "yaml", "threading"}
    found = []
    for m, p in MODULES.items():
        if _package(m) not in ("offboard.core", "offboard.control"):
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            found += [f"{m}: {n}" for n in names if n.split(".")[0] in banned]
    assert not found, found


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_over_the_limit(module):
    n = len(MODULES[module].read_text().splitlines())
    assert n <= MAX_LINES, f"{MODULES[module].relative_to(REPO)}: {n} lines (limit {MAX_LINES}): split it"


def test_the_top_level_holds_packages_and_entry_modules():
    top = REPO / "offboard"
    modules = {p.name for p in top.glob("*.py")}
    assert modules <= TOP_LEVEL_MODULES, sorted(modules - TOP_LEVEL_MODULES)
    packages = {p.name for p in top.iterdir() if (p / "__init__.py").is_file()}
    assert packages == {"core", "control", "mavlink", "flight", "bus", "lab", "cli", "process"}


def test_the_bundled_vehicle_is_below_the_flight():
    """sim_bridge/ is a vehicle, not a controller: nothing in it imports ``offboard.flight``
    (lazily neither), and its modules live in the concept packages (only the process entry at
    the top)."""
    up = sorted(f"{m} -> {t}" for m, e in EDGES.items() for t, _top in e
                if m.startswith("sim_bridge") and t.startswith("offboard.flight"))
    assert not up, up
    top = {p.name for p in (REPO / "sim_bridge").glob("*.py")}
    assert top == {"__init__.py", "__main__.py", "cli.py"}, sorted(top)
    assert {_package(m) for m in MODULES if m.startswith("sim_bridge")} == {
        "sim_bridge", "sim_bridge.physics", "sim_bridge.autopilots", "sim_bridge.faces"}


def test_the_wheel_lists_every_package():
    """pyproject's explicit package list names every package of the tree (a missing one would
    leave its modules out of the wheel; tests/project/test_packaging.py runs the built wheel)."""
    tomllib = pytest.importorskip("tomllib")
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    tree = {".".join(p.parent.relative_to(REPO).parts) for root in ROOTS for p in (REPO / root).rglob("__init__.py")}
    assert tree <= listed, sorted(tree - listed)


TEST_LAYERS = {"core", "control", "sim", "edges", "flight", "lab", "sitl", "project"}


def test_the_tests_are_in_folders_by_layer():
    """tests/<layer>/test_*.py; tests/ itself holds the shared helpers only (conftest.py: the
    builders and fakes; the conformance scripts)."""
    tests = REPO / "tests"
    assert not sorted(p.name for p in tests.glob("test_*.py"))
    folders = {p.name for p in tests.iterdir() if p.is_dir() and not p.name.startswith((".", "__"))}
    assert folders == TEST_LAYERS
    assert all(list((tests / f).glob("test_*.py")) for f in folders)
