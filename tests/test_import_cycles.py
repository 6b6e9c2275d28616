"""No import circles in ``skin_shading/`` or ``evaluation/``.

Every module's imports are read with ``ast`` -- at module level and inside functions and classes alike (a
function-level import is still a dependency: it only hides the circle until the function runs) --
relative imports resolved against the module's package.  An edge goes to the deepest module the import
names: ``from . import material`` and ``from .material import PLAN_KEY`` both to
``skin_shading.blender.material``; ``from ..core.effects import X`` to ``skin_shading.core.effects``; a
name that is not a module (``from . import something_defined_in_init``) to the package.  Packages whose
``__init__`` runs on the way (``skin_shading`` for ``skin_shading.core.lut``) are not edges: a package
importing its own submodules would otherwise count as a circle with each of them.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("skin_shading", "evaluation")


def _modules(root: Path, packages=PACKAGES) -> dict[str, Path]:
    """{dotted module name: file} for every .py file of ``packages`` under ``root``."""
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _imported(name: str, path: Path, modules: dict) -> set[str]:
    """The modules of ``modules`` that the module ``name`` (file ``path``) imports anywhere in its body."""
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    out = set()

    def deepest(dotted: str):
        while dotted:
            if dotted in modules:
                return dotted
            dotted = dotted.rpartition(".")[0]
        return None

    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = deepest(alias.name)
                if target is not None:
                    out.add(target)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                if node.level > 1:
                    base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                full = f"{base}.{alias.name}"
                target = full if full in modules else deepest(base)
                if target is not None:
                    out.add(target)
    out.discard(name)
    return out


def import_graph(root: Path = REPO, packages=PACKAGES) -> dict[str, set[str]]:
    modules = _modules(root, packages)
    return {name: _imported(name, path, modules) for name, path in modules.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as a sorted list."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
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
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_the_finder_sees_a_function_level_circle(tmp_path):
    """The finder itself: a circle closed only by a relative import inside a function is found, and the
    same modules without it are not a circle."""
    pkg = tmp_path / "skin_shading"
    (pkg / "blender").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from . import blender\n")
    (pkg / "blender" / "__init__.py").write_text("")
    (pkg / "blender" / "a.py").write_text("from . import b\n")
    (pkg / "blender" / "b.py").write_text("def f():\n    from .a import X\n    return X\n")
    (pkg / "blender" / "c.py").write_text("from ..blender.a import Y\nimport skin_shading.blender.b\n")
    graph = import_graph(tmp_path, ("skin_shading",))
    assert graph["skin_shading.blender.b"] == {"skin_shading.blender.a"}
    assert graph["skin_shading.blender.c"] == {"skin_shading.blender.a", "skin_shading.blender.b"}
    assert find_cycles(graph) == [["skin_shading.blender.a", "skin_shading.blender.b"]]
    (pkg / "blender" / "b.py").write_text("X = 1\n")
    assert find_cycles(import_graph(tmp_path, ("skin_shading",))) == []


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_circles(package):
    graph = import_graph()
    cycles = [c for c in find_cycles(graph) if any(m.split(".")[0] == package for m in c)]
    assert not cycles, "import circles (function-level imports included): " + "; ".join(
        " <-> ".join(c) for c in cycles)
