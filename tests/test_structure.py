"""The package's structure: no import cycle at import time anywhere in oprl, none at all in
oprl_cli.rl (counting imports inside functions too), and ``oprl_cli.rl.common`` still offers
every name it did before it was split into modules."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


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
    """module -> the package's modules it imports (``lazy``: inside functions too)."""
    mods = {}
    for p in pkg.rglob("*.py"):
        name = ".".join(p.relative_to(pkg.parent).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = p
    graph: dict[str, set[str]] = {}
    for m, p in mods.items():
        deps = set()
        for n in _imports(ast.parse(p.read_text()), lazy):
            if isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                if n.module in mods:
                    deps.add(n.module)
                deps.update(f"{n.module}.{a.name}" for a in n.names
                            if f"{n.module}.{a.name}" in mods)
            elif isinstance(n, ast.Import):
                deps.update(a.name for a in n.names if a.name in mods)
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


def test_oprl_has_no_import_time_cycle():
    cycle = find_cycle(import_graph(ROOT / "oprl_cli", lazy=False))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_rl_has_no_import_cycle_even_inside_functions():
    graph = import_graph(ROOT / "oprl_cli")
    rl = {m: {d for d in deps if d.startswith("oprl_cli.rl")}
          for m, deps in graph.items() if m.startswith("oprl_cli.rl")}
    cycle = find_cycle(rl)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_rl_common_reexports_the_split_modules():
    from oprl_cli.rl import base, common, data, nets, optim, policy, runtime

    for name in common.__all__:
        obj = getattr(common, name)
        homes = [m for m in (base, data, nets, optim, policy, runtime)
                 if getattr(m, name, None) is obj]
        assert homes, f"{name} is not the object of one of the split modules"
    for name in ("Actor", "Algorithm", "ReplayBuffer", "FusedAdam", "td_lambda_returns",
                 "set_threads", "tune_allocator", "policy_from_config", "flatten_state"):
        assert name in common.__all__
