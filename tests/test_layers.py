"""The package's imports point one way: ui -> api -> blender -> physics, with no circle.

Read with ast from the source (every import, those inside functions included), so the test
needs no bpy and sees imports that only run later.
"""

import ast
import os

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "rain_addon")
PKG = "rain_addon"


def _modules() -> dict[str, str]:
    out = {}
    for d, _, files in os.walk(ROOT):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(d, f)
                rel = os.path.relpath(path, os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                out[rel[:-len(".__init__")] if rel.endswith(".__init__") else rel] = path
    return out


def _imports(name: str, path: str, known: set[str]) -> set[str]:
    """The package's own modules that ``name`` imports anywhere in its source."""
    is_pkg = path.endswith("__init__.py")
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    tree = ast.parse(open(path, encoding="utf-8").read())
    # imports under `if TYPE_CHECKING:` never run: they are no edge of the import graph
    typing_only = {id(n) for b in ast.walk(tree) if isinstance(b, ast.If)
                   and getattr(b.test, "id", getattr(b.test, "attr", "")) == "TYPE_CHECKING"
                   for s in b.body for n in ast.walk(s)}
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parent = base[:len(base) - node.level + 1]
                mod = ".".join(parent + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import mod` imports the module; `from mod import name` the module
            subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in known]
            targets = subs or [mod]
        else:
            continue
        for t in targets:
            if t in known and t != name:
                found.add(t)
    return found


def graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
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

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def _layer(mod: str) -> int:
    parts = mod.split(".")
    sub = parts[1] if len(parts) > 1 else ""
    return {"physics": 0, "log": 0, "blender": 1, "api": 2}.get(sub, 3)


def test_the_graph_reads_the_imports_it_should():
    # a known edge of each kind: relative module, relative name from a package, package parent
    g = graph()
    assert "rain_addon.physics.sky" in g["rain_addon.physics.illuminance"]
    assert "rain_addon.blender.keys" in g["rain_addon.blender.map_store"]
    assert "rain_addon.blender.map_store" in g["rain_addon.api"]


def test_no_import_circle():
    assert _cycles(graph()) == []


def test_a_circle_is_seen():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c"]]


def test_layers_point_only_down():
    """physics (and the logger) import nothing above them, blender/ never the API or the UI,
    the API never the UI or the batch entry."""
    up = [(m, t) for m, ts in graph().items() for t in ts
          if _layer(t) > _layer(m) and _layer(m) < 3]
    assert up == []
