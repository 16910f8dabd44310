"""The package's import structure, read from the source (nothing is imported): no import cycles,
and the simulator (`sitl/`) reached only where a verb genuinely simulates."""

import ast
from pathlib import Path

from .conftest import REPO

PACKAGE = REPO / "companion"

# The only places the product may import the simulator (sitl/): functions that run only for
# their verb, never a module's top level, so that `companion run` with a real camera, and every
# import of the library, loads none of it.
SIMULATOR_USERS = {
    "companion.cli.flight:sim": "flies the landing against the fake autopilot",
    "companion.cli.flight:safety_study": "flies seeded random safety scenarios",
    "companion.cli.flight:campaign": "flies a randomized campaign of simulated landings",
    "companion.cli.flight:rendered_frame_source": "run --camera render:mavlink: the simulator's camera renders",
    "companion.cli.observer:observe_in_simulation": "observe --sim: the node over a simulated scenario",
    "companion.cli.observer:ranging": "ranging against views rendered by the simulator",
    "companion.bench:render_descent": "the bench's input, rendered by the simulator's camera",
    "companion.bench:render_safety_views": "the safety stages' input, rendered with obstacles",
    "companion.bench:render_zone_views": "the landing-zone check's input, a rendered approach with solid obstacles",
}


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(name: str):
    """(imported module, the function it is imported in or None at top level) for every import
    in the module, relative ones resolved; `from X import y` counts X, and X.y where y is a module."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []

    def visit(node, function):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                visit(child, child.name if function is None else function)
                continue
            if isinstance(child, ast.Import):
                found.extend((alias.name, function) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")[: len(package.split(".")) - child.level + 1]
                    target = ".".join([*base, *([child.module] if child.module else [])])
                else:
                    target = child.module
                found.append((target, function))
                found.extend((f"{target}.{a.name}", function) for a in child.names if f"{target}.{a.name}" in MODULES)
            visit(child, function)

    visit(ast.parse(path.read_text(), str(path)), None)
    return found


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan's algorithm)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def connect(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return found


def import_graph(unit) -> dict[str, set[str]]:
    """Who imports whom among the package's modules (lazy imports inside functions count too: they
    are cycles waiting for a caller), each module named by unit(module)."""
    graph: dict[str, set[str]] = {}
    for name in MODULES:
        for target, _ in imports(name):
            if target in MODULES and unit(target) != unit(name):
                graph.setdefault(unit(name), set()).add(unit(target))
    return graph


def edges_within(graph, component):
    return sorted(f"{a} -> {b}" for a in component for b in graph.get(a, ()) if b in component)


def test_no_module_imports_itself_through_others():
    graph = import_graph(lambda m: m)
    found = cycles(graph)
    assert not found, [edges_within(graph, c) for c in found]


def test_no_two_parts_of_the_package_import_each_other():
    """A part is a subpackage (companion.observer) or a top-level module (companion.config): the
    layers must form a hierarchy, not only the single modules."""
    graph = import_graph(lambda m: ".".join(m.split(".")[:2]))
    found = cycles(graph)
    assert not found, [edges_within(graph, c) for c in found]


def test_the_cycle_check_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_product_imports_the_simulator_only_in_its_simulating_verbs():
    users = {f"{name}:{function}" for name in MODULES for target, function in imports(name)
             if target == "sitl" or target.startswith("sitl.")}
    assert not users - SIMULATOR_USERS.keys(), sorted(users - SIMULATOR_USERS.keys())
    assert not SIMULATOR_USERS.keys() - users, "allowed but no longer there: drop from the list"
