"""The import graph between the rooms (subpackages) is the one docs/architecture.md shows, and has no cycle;
no two modules import each other, directly or around a loop; no function is longer than
:data:`MAX_STATEMENTS` statements."""

import ast
import os
import re
from collections import defaultdict, deque
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("parksim", "datagen", "model")


def room(module: str) -> str | None:
    """The room of a dotted module name: ``parksim``, ``datagen.<sub>``, ``model.<sub>`` or a top-level
    module of ``model`` (``model.configs``, ``model.predict``); None outside the project."""
    parts = module.split(".")
    if parts[0] == "parksim":
        return "parksim"
    if parts[0] in PACKAGES and len(parts) >= 2:
        return f"{parts[0]}.{parts[1]}"
    return None


def _is_ours(module: str) -> bool:
    path = ROOT.joinpath(*module.split("."))
    return path.is_dir() or path.with_suffix(".py").is_file()


def actual_graph() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = defaultdict(set)
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            mod = ".".join(f.relative_to(ROOT).with_suffix("").parts)
            src = room(mod.removesuffix(".__init__"))
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
                elif isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                else:
                    continue
                for n in names:
                    dst = room(n)
                    if dst and dst != src and _is_ours(n):
                        edges[src].add(dst)
    return dict(edges)


def documented_graph() -> dict[str, set[str]]:
    text = (ROOT / "docs" / "architecture.md").read_text()
    block = re.search(r"```import-graph\n(.*?)```", text, re.S)
    assert block, "docs/architecture.md has no ```import-graph block"
    edges = {}
    for line in block.group(1).strip().splitlines():
        src, _, dsts = line.partition("->")
        edges[src.strip()] = {d.strip() for d in dsts.split(",") if d.strip()}
    return edges


def test_the_documented_import_graph_is_the_real_one():
    actual, documented = actual_graph(), documented_graph()
    lines = []
    for src in sorted(set(actual) | set(documented)):
        extra = actual.get(src, set()) - documented.get(src, set())
        stale = documented.get(src, set()) - actual.get(src, set())
        lines += [f"{src} -> {d}: in the code, not in docs/architecture.md" for d in sorted(extra)]
        lines += [f"{src} -> {d}: in docs/architecture.md, not in the code" for d in sorted(stale)]
    assert not lines, "\n".join(lines)


def test_parksim_imports_nothing_above_it_and_rooms_have_no_cycle():
    graph = actual_graph()
    assert not graph.get("parksim"), f"parksim imports {graph.get('parksim')}"
    state: dict[str, int] = {}

    def visit(node, path):
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            assert state.get(nxt) != 1, f"import cycle: {' -> '.join(path + [nxt])}"
            if nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])


# ------------------------------------------------------------------------------------------------ modules
def _module_name(f: Path) -> str:
    return ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _is_module(module: str) -> bool:
    path = ROOT.joinpath(*module.split("."))
    return (path / "__init__.py").is_file() or path.with_suffix(".py").is_file()


def _type_checking_only(tree: ast.AST) -> set[int]:
    """The ids of the nodes inside ``if TYPE_CHECKING:`` blocks (imports for annotations only)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            t = node.test
            if (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
                    isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"):
                skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return skip


def module_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports anywhere in its file (function-local imports included,
    ``if TYPE_CHECKING:`` imports not). ``from pkg import name`` imports ``pkg.name`` when that is a
    module, else ``pkg``."""
    graph: dict[str, set[str]] = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            src = _module_name(f)
            tree = ast.parse(f.read_text())
            skip = _type_checking_only(tree)
            dsts: set[str] = set()
            for node in ast.walk(tree):
                if id(node) in skip:
                    continue
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    for a in node.names:
                        full = f"{node.module}.{a.name}"
                        if _is_module(full):
                            dsts.add(full)
                        elif _is_module(node.module):
                            dsts.add(node.module)
                elif isinstance(node, ast.Import):
                    dsts.update(a.name for a in node.names if _is_module(a.name))
            dsts.discard(src)
            graph[src] = dsts
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            comp = []
            while True:
                m = stack.pop()
                on_stack.discard(m)
                comp.append(m)
                if m == node:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return out


def a_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """The shortest import cycle through the first module of ``component`` (breadth first), closed."""
    start, inside = component[0], set(component)
    came: dict[str, str] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for nxt in sorted(graph[node] & inside):
            if nxt == start:
                path = [node]
                while path[-1] != start:
                    path.append(came[path[-1]])
                return [*reversed(path), start]
            if nxt not in came:
                came[nxt] = node
                queue.append(nxt)
    raise AssertionError(f"{component} is not strongly connected")


def test_no_module_import_cycle():
    graph = module_graph()
    cycles = [" -> ".join(a_cycle(graph, comp)) for comp in strongly_connected(graph)]
    assert not cycles, "import cycles between modules:\n" + "\n".join(cycles)


# ------------------------------------------------------------------------------------------------ functions
MAX_STATEMENTS = 60
NOT_CHECKED = {"tests", "bench"}  # top-level folders whose functions may be longer


def statement_count(body: list[ast.stmt]) -> int:
    """The statements of ``body``, recursively (an ``if``'s, a loop's, a ``with``'s, a ``try``'s and a
    ``match``'s inner statements count too); a nested function or class counts as one statement here,
    its own body counts for itself."""
    n = 0
    for stmt in body:
        n += 1
        if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            continue
        for name in ("body", "orelse", "finalbody"):
            n += statement_count(getattr(stmt, name, []))
        for part in getattr(stmt, "handlers", []) + getattr(stmt, "cases", []):
            n += statement_count(part.body)
    return n


def _checked_sources() -> list[Path]:
    out = []
    for folder, dirs, files in os.walk(ROOT):
        here = Path(folder)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and d not in ("__pycache__", "node_modules")
                         and not (here == ROOT and d in NOT_CHECKED))
        out += [here / f for f in sorted(files) if f.endswith(".py")]
    return out


def long_functions(limit: int = MAX_STATEMENTS) -> list[str]:
    """``path:line name (n statements)`` of every function or method over ``limit`` statements."""
    out = []
    for f in _checked_sources():
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = statement_count(node.body)
                if n > limit:
                    out.append(f"{f.relative_to(ROOT)}:{node.lineno} {node.name} ({n} statements)")
    return out


def test_statement_count_counts_nested_blocks_but_not_nested_definitions():
    fn = ast.parse("""
def f(x):
    a = 1
    if x:
        b = 2
    else:
        for i in range(3):
            c = i
    try:
        d = 4
    except ValueError:
        e = 5
    finally:
        g = 6
    with open(x) as h:
        k = 7
    match x:
        case 1:
            m = 8
    def inner():
        n = 9
        o = 10
    class C:
        p = 11
    return a
""").body[0]
    # a, if, b, for, c, try, d, e, g, with, k, match, m, def inner, class C, return
    assert statement_count(fn.body) == 16
    inner = fn.body[-3]
    assert statement_count(inner.body) == 2


def test_no_function_is_longer_than_the_limit():
    long = long_functions()
    assert not long, f"functions over {MAX_STATEMENTS} statements (split them into helpers):\n" + "\n".join(long)
