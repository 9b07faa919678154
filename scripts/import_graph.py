"""Draw symfactor's own import graph and count what a maintainer would check.

    python3 scripts/import_graph.py            # counts, loops, function-level imports
    python3 scripts/import_graph.py --mermaid  # the module graph as a Mermaid diagram

Counts modules and import edges between our own modules (grimp, the library import-linter is
built on), lists every import loop between modules (strongly connected components of the graph),
and counts imports made inside functions (``ast``), split into our own modules and others.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

import grimp

ROOTS = ("symfactor_core", "symfactor_app")
ROOT_DIRS = {"symfactor_core": Path("symfactor_core"), "symfactor_app": Path("app")}


def _cycles(graph: grimp.ImportGraph, modules: list[str]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    edges = {m: sorted(graph.find_modules_directly_imported_by(m) & set(modules)) for m in modules}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for start in modules:
        if start in index:
            continue
        work = [(start, iter(edges[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(edges[w])))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return out


def _function_imports(root: Path) -> tuple[int, int]:
    own = other = 0
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom):
                    mod = node.module or ""
                    own += node.level > 0 or mod.startswith(ROOTS)
                    other += not (node.level > 0 or mod.startswith(ROOTS))
                elif isinstance(node, ast.Import):
                    for a in node.names:
                        own += a.name.startswith(ROOTS)
                        other += not a.name.startswith(ROOTS)
    return own, other


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mermaid", action="store_true", help="print the graph as a Mermaid flowchart")
    args = p.parse_args(argv)
    graph = grimp.build_graph(*ROOTS)
    modules = sorted(m for m in graph.modules if m.startswith(ROOTS))
    n_edges = sum(len(graph.find_modules_directly_imported_by(m) & set(modules)) for m in modules)
    if args.mermaid:
        print("flowchart TD")
        for m in modules:
            for d in sorted(graph.find_modules_directly_imported_by(m) & set(modules)):
                print(f"  {m.replace('.', '_')}[{m}] --> {d.replace('.', '_')}[{d}]")
        return 0
    print(f"command: python3 {' '.join(sys.argv)}")
    print(f"modules: {len(modules)}  imports between our modules: {n_edges}")
    cycles = _cycles(graph, modules)
    print(f"import loops: {len(cycles)}")
    for c in cycles:
        print("  " + " <-> ".join(c))
    for root, folder in ROOT_DIRS.items():
        own, other = _function_imports(folder)
        print(f"imports inside functions in {root}: {own} of our own modules, {other} of others")
    return 1 if cycles else 0


if __name__ == "__main__":
    sys.exit(main())
