"""The package's structure: no import cycles (counting imports inside functions too), and
``oprl_cli.rl.common`` still offers every name it did before it was split into modules."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def import_graph(pkg: Path) -> dict[str, set[str]]:
    """module -> the package's modules it imports anywhere (module level or inside functions)."""
    mods = {}
    for p in pkg.rglob("*.py"):
        name = ".".join(p.relative_to(pkg.parent).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = p
    graph: dict[str, set[str]] = {}
    for m, p in mods.items():
        deps = set()
        for n in ast.walk(ast.parse(p.read_text())):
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
    (pkg / "b.py").write_text("def f():\n    return 1\n")
    assert find_cycle(import_graph(pkg)) is None


def test_oprl_has_no_import_cycle():
    cycle = find_cycle(import_graph(ROOT / "oprl_cli"))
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
