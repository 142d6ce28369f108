"""The import graph between the rooms (subpackages) is the one docs/architecture.md shows, and has no cycle."""

import ast
import re
from collections import defaultdict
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
