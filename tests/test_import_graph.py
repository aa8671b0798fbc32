"""The shape of the `pipeline` package: layer folders whose imports only go down, no import cycles between
its modules (type-checking imports included), and no overlong module.

Layers: LAYERS lists the folders of pipeline/ in the order of the DVC graph (docs/DESIGN.md draws it); a
module may import its own layer and the layers before it, never one after it.

Import graph: every module is parsed with `ast` (nothing is imported); an edge is any `import pipeline.x`
or `from pipeline.x import y` (relative ones resolved), at module level or inside a function, class or
try block, so a lazy import counts like any other; imports under `if TYPE_CHECKING:` count too where the
caller asks (`type_checking=True`: a cycle through annotations is still one a reader must untangle).
`from pipeline.pkg import name` is an edge to the module `pipeline.pkg.name` when there is one, else to
the package `pipeline.pkg` (its `__init__.py`); a missing module resolves to its nearest existing parent.
A cycle is printed as `a -> b -> a`, each step with the file and line of its import.

Module size: a module of more than MAX_MODULE_LINES lines must say why in its docstring, on a line that
contains LONG_BECAUSE ("long because ..."); otherwise split it at its seams.
"""

from __future__ import annotations

import ast
from collections import deque
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pipeline"
MAX_MODULE_LINES = 800
LONG_BECAUSE = "long because"


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every .py of the package (a package is its __init__.py)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_nodes(tree: ast.AST, type_checking: bool = False):
    """Every Import / ImportFrom node, at any depth; the bodies of `if TYPE_CHECKING:` only if asked."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test) and not type_checking:
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def import_graph(type_checking: bool = False) -> dict[str, dict[str, tuple[Path, int]]]:
    """module -> {imported pipeline module: (file, line of the first such import)}."""
    mods = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, dict[str, tuple[Path, int]]] = {}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        edges: dict[str, tuple[Path, int]] = {}
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in _import_nodes(tree, type_checking):
            targets: list[str | None] = []
            if isinstance(node, ast.Import):
                targets = [resolve(a.name) for a in node.names if a.name.split(".")[0] == "pipeline"]
            else:
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - node.level + 1]
                    source = ".".join([*base, node.module] if node.module else base)
                else:
                    source = node.module or ""
                if source.split(".")[0] != "pipeline":
                    continue
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    targets.append(sub if sub in mods else resolve(source))
            for target in targets:
                if target is not None and target != mod:
                    edges.setdefault(target, (path, node.lineno))
        graph[mod] = edges
    return graph


def _cycles(graph: dict[str, dict[str, tuple[Path, int]]]) -> list[list[str]]:
    """One shortest cycle per strongly connected component of more than one module (Tarjan, then BFS)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:  # the package has a few dozen modules: recursion is fine
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for comp in components:
        start, members = comp[0], set(comp)
        prev: dict[str, str] = {}
        queue = deque([start])
        while queue:
            v = queue.popleft()
            if start in graph[v]:
                path = [v]
                while path[-1] != start:
                    path.append(prev[path[-1]])
                cycles.append([*reversed(path), start])
                break
            for w in sorted(graph[v]):
                if w in members and w not in prev and w != start:
                    prev[w] = v
                    queue.append(w)
    return cycles


def _describe(cycle: list[str], graph: dict[str, dict[str, tuple[Path, int]]]) -> str:
    steps = []
    for a, b in zip(cycle, cycle[1:], strict=False):
        path, line = graph[a][b]
        steps.append(f"  {a} -> {b}   ({path.relative_to(ROOT)}:{line})")
    return " -> ".join(cycle) + "\n" + "\n".join(steps)


def test_pipeline_has_no_import_cycles():
    graph = import_graph(type_checking=True)
    assert "pipeline.dbc" in graph and graph["pipeline.dbc"], "the graph sees package __init__ imports"
    cycles = _cycles(graph)
    report = "\n\n".join(_describe(c, graph) for c in cycles)
    if report:
        print(f"import cycles in pipeline/:\n{report}")
    assert not cycles, f"{len(cycles)} import cycle(s) in pipeline/:\n{report}"


def test_cycle_finder_finds_a_lazy_cycle():
    """The checker itself: a cycle through an import inside a function is found and printed."""
    p = Path("x.py")
    graph = {"a": {"b": (p, 1)}, "b": {"c": (p, 2)}, "c": {"a": (p, 9)}, "d": {"a": (p, 1)}}
    assert _cycles(graph) == [["a", "b", "c", "a"]]
    tree = ast.parse("def f():\n    from pipeline import x\nif TYPE_CHECKING:\n    import pipeline.y\n")
    assert [n.lineno for n in _import_nodes(tree)] == [2]
    assert sorted(n.lineno for n in _import_nodes(tree, type_checking=True)) == [2, 4]


# The layers of pipeline/, bottom first: the order of the DVC graph (docs/DESIGN.md, "Layers").
LAYERS = ("core", "scale", "frames", "dbc", "vehicle", "ingest", "video", "timeline", "quality", "udacity",
          "sim", "dataset", "models", "learn", "control", "evaluate", "report", "project", "cli")
MAX_TOP_MODULES = 2  # modules directly in pipeline/ besides __init__.py
FACADES = ("frames", "dbc", "quality", "sim", "models", "control", "cli")  # their __init__ re-exports


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def layer_violations(graph: dict[str, dict[str, tuple[Path, int]]]) -> list[str]:
    """Every import that goes up the layer order, as `a -> b (file:line)`."""
    out = []
    for mod, edges in sorted(graph.items()):
        here = _layer(mod)
        for target, (path, line) in sorted(edges.items()):
            there = _layer(target)
            if here and there and LAYERS.index(there) > LAYERS.index(here):
                out.append(f"{mod} ({here}) -> {target} ({there})   ({path.relative_to(ROOT)}:{line})")
    return out


def test_every_module_lives_in_a_layer_folder():
    folders = sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists())
    assert folders == sorted(LAYERS), f"pipeline/ folders {folders} differ from the layer list {LAYERS}"
    top = sorted(p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py")
    assert len(top) <= MAX_TOP_MODULES, f"modules directly in pipeline/: {top}"
    for layer in LAYERS:
        init = PACKAGE / layer / "__init__.py"
        if layer not in FACADES:
            tree = ast.parse(init.read_text(encoding="utf-8"))
            assert not list(_import_nodes(tree, True)), f"{init} imports: a stage's start-up would pay for it"


def test_imports_only_go_down_the_layers():
    bad = layer_violations(import_graph(type_checking=True))
    assert not bad, "imports going up the layer order (LAYERS):\n  " + "\n  ".join(bad)


def test_the_layer_check_sees_an_upward_import():
    p = Path(ROOT / "x.py")
    graph = {"pipeline.core.atomic": {"pipeline.report.build": (p, 3)},
             "pipeline.cli.main": {"pipeline.core.atomic": (p, 1)}}
    want = "pipeline.core.atomic (core) -> pipeline.report.build (report)   (x.py:3)"
    assert layer_violations(graph) == [want]


def long_modules() -> dict[str, int]:
    """Modules over MAX_MODULE_LINES lines whose docstring does not say why they are long."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        n = text.count("\n") + (not text.endswith("\n") and bool(text))
        if n <= MAX_MODULE_LINES:
            continue
        doc = ast.get_docstring(ast.parse(text)) or ""
        if not any(LONG_BECAUSE in line.lower() for line in doc.splitlines()):
            out[str(path.relative_to(ROOT))] = n
    return out


def test_no_module_is_overlong_without_a_reason():
    offenders = long_modules()
    listing = "\n".join(f"  {p}: {n} lines" for p, n in sorted(offenders.items(), key=lambda kv: -kv[1]))
    assert not offenders, (
        f"modules over {MAX_MODULE_LINES} lines; split them, or say in the module docstring why not "
        f"(a line with {LONG_BECAUSE!r}):\n{listing}"
    )
