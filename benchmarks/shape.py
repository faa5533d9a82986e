"""The shape of the tree: lines per module, the largest classes and functions, and the imports
between the project's packages (cycles and upward imports are listed).

    python benchmarks/shape.py            # everything
    python benchmarks/shape.py --top 15   # the 15 largest classes and functions
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: the project's packages, lowest layer first (DESIGN.md: imports only go down this list)
LAYERS = ["engine", "protocol", "security", "cli", "agent", "coordinator", "sim", "viz", "experiments"]
DATA = ["maps", "reference", "analyses"]
RANK = {p: k for k, p in enumerate(LAYERS)}


def modules() -> list[Path]:
    """Every module of the package (the folders mapped into karma_dmapf)."""
    out = []
    for top in ["karma_dmapf", *LAYERS, *DATA]:
        d = ROOT / top
        if d.is_dir():
            out.extend(sorted(p for p in d.rglob("*.py") if "__pycache__" not in p.parts))
    return out


def package_of(path: Path) -> str:
    """The module's dotted name below karma_dmapf (engine.search.astar)."""
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "karma_dmapf":
        parts = parts[1:]
    if parts and parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def rank_of(module: str) -> int | None:
    """The layer a module belongs to (None: data, or not one of ours)."""
    # A ``*.cli`` module is a program's entry point (karma-sim, karma-keystore, ...): it sits above
    # every layer, free to import any of them and the shared options in cli/, wherever its folder
    # ranks; and nothing may import it back.
    if module.endswith(".cli"):
        return len(LAYERS)
    return RANK.get(module.split(".")[0])


def sizes(tree: ast.Module) -> list[tuple[int, str]]:
    """(lines, name) of every class and top-level or method function."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            kind = "class" if isinstance(node, ast.ClassDef) else "def"
            out.append((node.end_lineno - node.lineno + 1, f"{kind} {node.name}"))
    return out


def imports(tree: ast.Module, me: str) -> set[str]:
    """The project modules a module imports (anywhere in it, lazily or not)."""
    out = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level:
            base = me.split(".")[: -node.level] if me else []
            mod = ".".join(base + ([node.module] if node.module else []))
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for n in names:
            if n.startswith("karma_dmapf."):
                n = n[len("karma_dmapf."):]
            if n.split(".")[0] in LAYERS + DATA:
                out.add(n)
    return out


def strongly_connected(edges: dict[str, set[str]]) -> list[tuple[str, ...]]:
    """Every group of modules that import each other round a cycle (Tarjan's algorithm), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[tuple[str, ...]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(tuple(sorted(group)))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(out)


def report(top: int) -> dict:
    """Everything the script prints, as data (tests/test_shape.py checks it)."""
    mods, lines, largest, graph = {}, {}, [], {}
    for p in modules():
        name = package_of(p)
        text = p.read_text(encoding="utf-8")
        tree = ast.parse(text)
        mods[name] = p
        lines[name] = len(text.splitlines())
        largest.extend((n, f"{name}: {what}") for n, what in sizes(tree))
        graph[name] = imports(tree, name if p.name == "__init__.py" else name)
    known = set(mods)
    edges = {a: {b if b in known else b.rsplit(".", 1)[0] for b in bs} & known - {a} for a, bs in graph.items()}
    cycles = strongly_connected(edges)
    upward = []
    for a, bs in edges.items():
        ra = rank_of(a)
        for b in bs:
            rb = rank_of(b)
            if ra is not None and rb is not None and rb > ra:
                upward.append((a, b))
    largest.sort(reverse=True)
    return {"lines": lines, "largest": largest[:top], "cycles": sorted(cycles), "upward": sorted(upward),
            "edges": edges}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=20)
    args = ap.parse_args()
    r = report(args.top)
    per_package: dict[str, int] = {}
    for name, n in r["lines"].items():
        per_package[name.split(".")[0] or "karma_dmapf"] = per_package.get(name.split(".")[0] or "karma_dmapf", 0) + n
    print("lines per package:", ", ".join(f"{k} {v}" for k, v in sorted(per_package.items())),
          f"(total {sum(per_package.values())})")
    print("\nmodules over 300 lines:")
    for name, n in sorted(r["lines"].items(), key=lambda kv: -kv[1]):
        if n > 300:
            print(f"  {n:5d}  {name}")
    print(f"\nthe {args.top} largest classes and functions:")
    for n, what in r["largest"]:
        print(f"  {n:5d}  {what}")
    print("\nimport cycles between modules:", ", ".join(" <-> ".join(c) for c in r["cycles"]) or "none")
    print("upward imports (against DESIGN.md's layers):",
          ", ".join(f"{a} -> {b}" for a, b in r["upward"]) or "none")
    return 0


if __name__ == "__main__":
    sys.exit(main())
