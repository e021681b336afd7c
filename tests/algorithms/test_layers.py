"""The layers of ``algorithms/`` import only downward, with no import circle, and the maths needs no Ray."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# Lower layers first: a module may import its own layer's modules and those of layers before it.
LAYERS = [
    "algorithms.ops",
    "algorithms.rllib_compat",
    "algorithms.sampling",
    "algorithms.transport",
    "algorithms.vtrace_ppo",
]


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """Module → the ``algorithms.*`` modules it imports (at any depth of its code); ``from P import m``
    counts as importing the module ``P.m`` where that is a module."""
    paths = list((ROOT / "algorithms").rglob("*.py"))
    modules = {_module_name(p) for p in paths}
    graph: dict[str, set[str]] = {}
    for path in paths:
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("algorithms"):
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    deps.add(sub if sub in modules else node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith("algorithms"))
        graph[_module_name(path)] = deps
    return graph


def _layer(module: str) -> int | None:
    for i, prefix in enumerate(LAYERS):
        if module == prefix or module.startswith(prefix + "."):
            return i
    return None


def test_layers_import_only_downward():
    upward = []
    for module, deps in _imports().items():
        own = _layer(module)
        if own is None:
            continue
        upward += [f"{module} -> {d}" for d in deps if (_layer(d) or 0) > own]
    assert not upward, upward


def test_no_import_circle():
    graph = _imports()
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for dep in sorted(graph.get(module, ())):
            if dep == "algorithms" or dep not in graph:
                continue
            if state.get(dep) == 1:
                raise AssertionError("import circle: " + " -> ".join([*path, module, dep]))
            if dep not in state:
                visit(dep, [*path, module])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])


def test_the_maths_imports_without_ray_or_rllib():
    code = (
        "import sys\n"
        "import algorithms.ops.vtrace, algorithms.ops.losses, algorithms.ops.popart, algorithms.vtrace_ppo.settings\n"
        "bad = sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.'))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=120)
