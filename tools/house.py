"""The house's figures, for a before/after report of a restructuring.

    .venv/bin/python tools/house.py [--json]

Per package: code lines (not blank, comment or docstring), the validation share (raise
statements, except handlers and `if` tests whose body only raises, over code lines), module
docstring lines; functions over 60 lines, files over 600 lines; the import graph between the
project's modules (circles, imports up a layer of LAYERS, and what importing `master.tick` and
`slave.tick` loads).
"""

from __future__ import annotations

import argparse
import ast
import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SKIP = {"tests", "bench", "tools", "docs", ".venv", "build", "out"}


def packages() -> list[str]:
    return sorted(
        p.name for p in ROOT.iterdir() if (p / "__init__.py").exists() and p.name not in SKIP
    )


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _docstring_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                if isinstance(body[0].value.value, str):
                    lines.update(range(body[0].lineno, body[0].end_lineno + 1))
    return lines


def _only_raises(body: list[ast.stmt]) -> bool:
    return all(isinstance(s, ast.Raise) for s in body)


def file_figures(path: Path) -> dict[str, object]:
    text = path.read_text()
    tree = ast.parse(text)
    doc = _docstring_lines(tree)
    code = 0
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s and not s.startswith("#") and i not in doc:
            code += 1
    checks = 0
    long_functions = []
    imports: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) or isinstance(node, ast.ExceptHandler):
            checks += 1
        elif isinstance(node, ast.If) and _only_raises(node.body):
            checks += 1
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            n = node.end_lineno - node.lineno + 1
            if n > 60:
                long_functions.append((node.name, n))
        if isinstance(node, ast.Import):
            imports.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            imports.add(node.module)
            imports.update(f"{node.module}.{a.name}" for a in node.names)
    mod = tree.body[0] if tree.body else None
    mod_doc = (
        mod.end_lineno - mod.lineno + 1
        if isinstance(mod, ast.Expr) and isinstance(mod.value, ast.Constant)
        else 0
    )
    return {
        "lines": len(text.splitlines()),
        "code": code,
        "checks": checks,
        "module_doc": mod_doc,
        "long_functions": long_functions,
        "imports": imports,
    }


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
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

    sys.setrecursionlimit(10000)
    for v in list(graph):
        if v not in index:
            visit(v)
    return out


# The layers, lowest first: a module may import its own layer and those below (the longest
# matching prefix decides; the paper's laws are master.* and slave.* but for their processes).
LAYERS = (
    ("core",),
    ("master", "slave"),
    ("link",),
    ("channel",),
    ("world",),
    ("probe", "sessions"),
    ("master.node", "slave.node", "webui"),
    ("quadteleop",),
)


def layer(module: str) -> int:
    best, at = -1, -1
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, at = len(prefix), i
    return at


def upward(graph: dict[str, set[str]]) -> list[str]:
    """Imports of a module from a layer above its own."""
    return sorted(f"{a} -> {b}" for a, deps in graph.items() for b in deps if layer(b) > layer(a))


def loads(module: str, pkgs: list[str]) -> list[str]:
    code = (
        f"import sys, {module}; "
        f"print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] in {pkgs!r})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return out.stdout.split()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    pkgs = packages()
    per: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    long_functions: list[str] = []
    big_files: list[str] = []
    graph: dict[str, set[str]] = {}
    files = sorted(f for p in pkgs for f in (ROOT / p).rglob("*.py"))
    modules = {module_name(f) for f in files}
    for f in files:
        fig = file_figures(f)
        pkg = f.relative_to(ROOT).parts[0]
        for key in ("code", "checks", "module_doc"):
            per[pkg][key] += fig[key]  # type: ignore[operator]
        per[pkg]["files"] += 1
        rel = str(f.relative_to(ROOT))
        long_functions += [f"{rel}:{name} ({n})" for name, n in fig["long_functions"]]  # type: ignore[attr-defined]
        if fig["lines"] > 600:  # type: ignore[operator]
            big_files.append(f"{rel} ({fig['lines']})")
        graph[module_name(f)] = {m for m in fig["imports"] if m in modules}  # type: ignore[attr-defined]
    total_code = sum(v["code"] for v in per.values())
    total_checks = sum(v["checks"] for v in per.values())
    report = {
        "packages": {
            p: {
                "files": v["files"],
                "code_lines": v["code"],
                "validation_share": round(v["checks"] / max(1, v["code"]), 3),
                "module_docstring_lines": v["module_doc"],
            }
            for p, v in sorted(per.items())
        },
        "code_lines": total_code,
        "validation_share": round(total_checks / max(1, total_code), 3),
        "module_docstring_lines": sum(v["module_doc"] for v in per.values()),
        "functions_over_60_lines": len(long_functions),
        "files_over_600_lines": len(big_files),
        "import_circles": _cycles(graph),
        "upward_imports": upward(graph),
        "master.tick loads": loads("master.tick", pkgs),
        "slave.tick loads": loads("slave.tick", pkgs),
        "long_functions": long_functions,
        "big_files": big_files,
    }
    if args.json:
        print(json.dumps(report, indent=1))
        return
    for p, v in report["packages"].items():  # type: ignore[union-attr]
        print(
            f"{p:12s} {v['files']:3d} files {v['code_lines']:6d} code lines, validation "
            f"{100 * v['validation_share']:4.1f} %, module docstrings {v['module_docstring_lines']}"
        )
    for key in (
        "code_lines",
        "validation_share",
        "module_docstring_lines",
        "functions_over_60_lines",
        "files_over_600_lines",
    ):
        print(f"{key}: {report[key]}")
    print("import circles:", report["import_circles"] or "none")
    print("imports up a layer:", report["upward_imports"] or "none")
    print("master.tick loads:", " ".join(report["master.tick loads"]))  # type: ignore[arg-type]
    print("slave.tick loads:", " ".join(report["slave.tick loads"]))  # type: ignore[arg-type]


if __name__ == "__main__":
    main()
