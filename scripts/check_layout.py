#!/usr/bin/env python
"""Check the package layout: at most 12 modules directly under ``jaxface/``, no module over 400
lines, no import circle between modules (imports inside functions count too), and imports
between the stages going down only (the order in ``STAGES``).

    python scripts/check_layout.py [--json]

Exit 0 when the layout holds, 1 with one line per finding. ``jaxface/_moved.py`` (the old
paths of 0.3, resolved by name at run time) is the one module left out of the graph.
"""

from __future__ import annotations

import argparse
import ast
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1] / "jaxface"
MAX_TOP = 12
MAX_LINES = 400
#: the stages from the bottom up: a module may import its own stage and those below it
STAGES = ["base", "utils", "capture", "face", "datasets", "io", "deform", "solve", "evaluate",
          "viz", "batch", "commands", "cli"]
#: top-level modules by stage (the rest of the top level is "base")
TOP = {"cli": "cli"}
LEFT_OUT = {"jaxface._moved"}


def module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules() -> dict[str, pathlib.Path]:
    return {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def imports(name: str, path: pathlib.Path, known: set[str]) -> set[str]:
    """The jaxface modules that ``name`` imports, at any depth of its code."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("jaxface"):
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                out.add(sub if sub in known else target)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("jaxface"))
    # a package's own __init__ is imported with any of its modules: not a circle of its own
    return {m for m in out if m in known and m != name and not name.startswith(m + ".")}


def stage(name: str) -> str:
    parts = name.split(".")
    if len(parts) == 1:
        return "base"
    if name in {f"jaxface.{s}" for s in STAGES} or len(parts) > 2:
        return TOP.get(parts[1], parts[1])
    return TOP.get(parts[1], "base")


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, on, stack, out, n = {}, {}, set(), [], [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def check() -> dict:
    mods = {m: p for m, p in modules().items() if m not in LEFT_OUT}
    known = set(mods)
    graph = {m: imports(m, p, known) for m, p in mods.items()}
    top = sorted(p.name for p in ROOT.glob("*.py"))
    long = {m: len(p.read_text().splitlines()) for m, p in mods.items()}
    long = {m: n for m, n in long.items() if n > MAX_LINES}
    rank = {s: i for i, s in enumerate(STAGES)}
    upward = sorted((a, b) for a, deps in graph.items() for b in deps
                    if rank[stage(b)] > rank[stage(a)])
    findings = []
    if len(top) > MAX_TOP:
        findings.append(f"{len(top)} modules directly under jaxface/ (at most {MAX_TOP}): "
                        f"{', '.join(top)}")
    findings += [f"{m}: {n} lines (at most {MAX_LINES})" for m, n in sorted(long.items())]
    findings += [f"import circle: {' -> '.join(c)}" for c in cycles(graph)]
    findings += [f"{a} ({stage(a)}) imports {b} ({stage(b)}), a later stage" for a, b in upward]
    return {"modules": len(mods), "top_level": top, "edges": sum(map(len, graph.values())),
            "longest": max((len(p.read_text().splitlines()), m) for m, p in mods.items()),
            "findings": findings}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    r = check()
    if a.json:
        print(json.dumps(r, indent=1))
    else:
        print(f"{r['modules']} modules, {len(r['top_level'])} at the top level, {r['edges']} "
              f"import edges; longest {r['longest'][1]} ({r['longest'][0]} lines)")
        for f in r["findings"]:
            print(f)
    return 1 if r["findings"] else 0


if __name__ == "__main__":
    sys.exit(main())
