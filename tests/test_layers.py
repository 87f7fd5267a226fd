"""The package's layers: ``core`` -> ``blender`` -> ``harness`` -> ``reports`` -> ``jobs`` -> ``cli``,
every import pointing down (or within its own layer). Read from the source with ``ast``, so a
lazy import inside a function counts like one at the top."""
import ast

import pytest

from conftest import ROOT

PACKAGE = ROOT / "addon" / "perturbed_brdf"
RANK = {"core": 0, "blender": 1, "harness": 2, "reports": 3, "jobs": 4, "cli": 5}
ENTRY = 6  # the package itself (its register): it imports blender, so importing it goes up


def rank(module: str) -> int:
    return RANK.get(layer(module), ENTRY)


def layer(module: str) -> str:
    """The layer of a dotted module name inside the package (``__init__`` is the add-on's
    entry point, so it sits with ``blender``)."""
    parts = module.split(".")
    return "blender" if len(parts) == 1 or parts[1] == "__init__" else parts[1]


def package_imports(source: str, here: list[str]) -> list[tuple[int, str]]:
    """(line, absolute dotted name) of every import of the package in one module's source;
    ``here`` is the module's package as a list (``["perturbed_brdf", "core"]``)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = here[: len(here) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            if node.module is None:  # from . import a, b: each name is a module
                out += [(node.lineno, f"{target}.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, target))
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module]
            out += [(node.lineno, n) for n in names if n and n.split(".")[0] == "perturbed_brdf"]
    return out


def modules():
    return sorted(PACKAGE.rglob("*.py"))


def test_the_layer_walk_sees_every_layer():
    seen = {layer(".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts)) for p in modules()}
    assert seen == set(RANK), seen


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down_the_layers(path):
    me = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    mine = RANK[layer(me)]
    here = list(path.relative_to(PACKAGE.parent).parts[:-1])
    wrong = [f"line {ln}: {target}" for ln, target in package_imports(path.read_text(encoding="utf-8"), here)
             if rank(target) > mine]
    assert not wrong, f"{me} ({layer(me)}) imports a higher layer: {wrong}"


def test_an_upward_import_is_caught():
    # The check has power: a lazy import in a core function reaching into blender, and the
    # one scene_build used to have (the package's own register), are both seen and placed.
    found = package_imports("def f():\n    from ..blender import material\n", ["perturbed_brdf", "core"])
    assert found == [(2, "perturbed_brdf.blender")] and rank(found[0][1]) > RANK["core"]
    found = package_imports("from .. import register\n", ["perturbed_brdf", "blender"])
    assert found == [(1, "perturbed_brdf.register")] and rank(found[0][1]) > RANK["blender"]


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports (a ``from x import y`` of a module y counts as y)."""
    names = {".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts) for p in modules()}
    graph = {}
    for path in modules():
        me = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        here = list(path.relative_to(PACKAGE.parent).parts[:-1])
        graph[me] = {t for _, t in package_imports(path.read_text(encoding="utf-8"), here) if t in names and t != me}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan)."""
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))
    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_two_modules_import_each_other():
    # e.g. verify_osl and verify_nodes did, through a lazy import of the other's report code
    assert cycles(import_graph()) == []
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]  # the check has power
