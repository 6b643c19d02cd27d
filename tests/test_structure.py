"""The package's structure: imports point one way.

Every module of ``oprl_cli`` sits in one layer of :data:`LAYERS` (bottom first): the file
formats and the process basics, then the environments, then the domain (reward learning, RL,
rendering and the stages built on them), then the use cases (the Python API, the tables), then
the faces (the commands, the terminal prompt, the labelling page and the package's lazy
facade). An import may point down or sideways, never up, and no module imports itself through
others -- counting the imports inside function bodies too, so that a lazy import cannot hide a
cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]

#: bottom first; a module belongs to the first entry that is it or a package above it
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("formats and process basics", (
        "oprl_cli.version", "oprl_cli.errors", "oprl_cli.runtime", "oprl_cli.device",
        "oprl_cli.paths", "oprl_cli.locking", "oprl_cli.registry", "oprl_cli.executors",
        "oprl_cli.formats", "oprl_cli.runs", "oprl_cli.fused")),
    ("environments", ("oprl_cli.envs",)),
    ("domain: reward, rl, render and the stages on them", (
        "oprl_cli.reward", "oprl_cli.rl", "oprl_cli.render", "oprl_cli.checks",
        "oprl_cli.collectors", "oprl_cli.relabelling",
        "oprl_cli.lineage", "oprl_cli.presets")),
    ("use cases", ("oprl_cli.api", "oprl_cli.tables", "oprl_cli.inspect")),
    ("faces", ("oprl_cli.cli", "oprl_cli.interactive", "oprl_cli.web", "oprl_cli.__main__",
               "oprl_cli")),
]


def _imports(tree, lazy: bool):
    """Import statements of a module: all of them, or (``lazy=False``) those that run when it
    is imported (not inside function bodies)."""
    stack = list(ast.iter_child_nodes(tree))
    while stack:
        n = stack.pop()
        if not lazy and isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        if isinstance(n, (ast.Import, ast.ImportFrom)):
            yield n
        stack.extend(ast.iter_child_nodes(n))


def import_graph(pkg: Path, lazy: bool = True) -> dict[str, set[str]]:
    """module -> the package's modules it imports (``lazy``: inside functions too).

    ``from P import m`` where ``P.m`` is a module counts as importing ``P.m``, and as importing
    the package ``P`` for names that are not modules. Importing ``P.m`` from outside ``P`` also
    runs ``P``'s ``__init__``, so it counts as importing ``P`` (a cycle through a package's
    ``__init__`` is a real one); the top package is left out of that rule: its ``__init__``
    (the lazy facade) runs first in every process, and imports only ``runtime`` and
    ``version`` when it does (:func:`test_the_facade_imports_only_the_process_basics`)."""
    mods = {}
    for p in pkg.rglob("*.py"):
        name = ".".join(p.relative_to(pkg.parent).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = p
    packages = {m for m, p in mods.items() if p.name == "__init__.py" and "." in m}
    graph: dict[str, set[str]] = {}
    for m, p in mods.items():
        deps = set()
        for n in _imports(ast.parse(p.read_text()), lazy):
            if isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                subs = {f"{n.module}.{a.name}" for a in n.names}
                found = subs & set(mods)
                deps.update(found)
                if n.module in mods and len(found) < len(subs):
                    deps.add(n.module)
            elif isinstance(n, ast.Import):
                deps.update(a.name for a in n.names if a.name in mods)
        deps |= {a for d in deps for a in packages
                 if d.startswith(a + ".") and not (m == a or m.startswith(a + "."))}
        graph[m] = deps - {m}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state and (c := visit(w)):
                return c
        path.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (c := visit(v)):
            return c
    return None


def layer_of(module: str, layers=LAYERS) -> int | None:
    for i, (_, prefixes) in enumerate(layers):
        if any(module == p or module.startswith(p + ".") for p in prefixes if p != "oprl_cli"):
            return i
    for i, (_, prefixes) in enumerate(layers):
        if module in prefixes:
            return i
    return None


def upward_edges(graph: dict[str, set[str]], layers=LAYERS) -> list[tuple[str, str]]:
    return sorted((m, d) for m, deps in graph.items() for d in deps
                  if layer_of(d, layers) > layer_of(m, layers))


def test_find_cycle_sees_lazy_imports(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import f\n")
    (pkg / "b.py").write_text("def f():\n    from pkg import a\n    return a\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    assert find_cycle(import_graph(pkg)) == ["pkg.a", "pkg.b", "pkg.a"]
    assert find_cycle(import_graph(pkg, lazy=False)) is None
    (pkg / "b.py").write_text("def f():\n    return 1\n")
    assert find_cycle(import_graph(pkg)) is None


def test_upward_edges_are_found_inside_functions(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "low").mkdir(parents=True)
    for f in ("__init__.py", "low/__init__.py", "top.py"):
        (pkg / f).write_text("")
    (pkg / "low" / "x.py").write_text("def f():\n    from pkg import top\n")
    layers = [("low", ("pkg.low",)), ("top", ("pkg.top", "pkg"))]
    assert upward_edges(import_graph(pkg), layers) == [("pkg.low.x", "pkg.top")]
    (pkg / "low" / "x.py").write_text("from pkg.low import y\n")
    (pkg / "low" / "y.py").write_text("")
    assert upward_edges(import_graph(pkg), layers) == []


def test_a_cycle_through_a_package_init_is_found(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from pkg.sub.b import f\n")
    (pkg / "sub" / "b.py").write_text("from pkg.c import g\n")
    (pkg / "c.py").write_text("from pkg.sub.other import h\n")
    (pkg / "sub" / "other.py").write_text("")
    assert find_cycle(import_graph(pkg)) == ["pkg.c", "pkg.sub", "pkg.sub.b", "pkg.c"]


def test_the_facade_imports_only_the_process_basics():
    tree = ast.parse((ROOT / "oprl_cli" / "__init__.py").read_text())
    eager = {n.module for n in _imports(tree, lazy=False) if isinstance(n, ast.ImportFrom)}
    assert eager <= {"oprl_cli.runtime", "oprl_cli.version"}, eager


def test_every_module_has_a_layer():
    assert [m for m in import_graph(ROOT / "oprl_cli") if layer_of(m) is None] == []


def test_oprl_has_no_import_cycle_even_inside_functions():
    cycle = find_cycle(import_graph(ROOT / "oprl_cli"))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_import_points_up_a_layer():
    up = [f"{m} ({LAYERS[layer_of(m)][0]}) -> {d} ({LAYERS[layer_of(d)][0]})"
          for m, d in upward_edges(import_graph(ROOT / "oprl_cli"))]
    assert up == [], "imports pointing up:\n" + "\n".join(up)
