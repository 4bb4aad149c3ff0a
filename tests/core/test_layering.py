"""The house's stairs point down: nothing in ``onboard`` imports ``experiments`` or ``sim_vehicle``
(function-local imports included), and the core's modules form no import circle."""
from __future__ import annotations

import ast
from pathlib import Path

import onboard

ROOT = Path(onboard.__file__).resolve().parent


def _imports(path: Path) -> set[str]:
    """Every module a file imports, anywhere in it (relative imports resolved to onboard.*)."""
    pkg = ".".join(path.relative_to(ROOT.parent).with_suffix("").parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
                out.add(mod)
                out |= {f"{mod}.{a.name}" for a in node.names}
            else:
                out.add(node.module)
    return out


def test_onboard_imports_neither_experiments_nor_sim_vehicle():
    bad = {}
    for f in sorted(ROOT.rglob("*.py")):
        up = {m for m in _imports(f) if m.split(".")[0] in ("experiments", "sim_vehicle")}
        if up:
            bad[str(f.relative_to(ROOT.parent))] = sorted(up)
    assert not bad, bad


def test_core_modules_form_no_import_circle():
    core = ROOT / "core"
    graph = {f.stem: {m.split(".")[2] for m in _imports(f)
                      if m.startswith("onboard.core.") and m.split(".")[2] != f.stem
                      and (core / f"{m.split('.')[2]}.py").exists()}
             for f in core.glob("*.py") if f.stem != "__init__"}
    assert graph["renewal"] and "samples" in graph["renewal"]  # the walk sees the imports

    def reaches(a: str, b: str, seen: set) -> bool:
        return any(n == b or (n not in seen and reaches(n, b, seen | {n})) for n in graph.get(a, ()))

    circles = sorted(m for m in graph if reaches(m, m, {m}))
    assert not circles, {m: sorted(graph[m]) for m in circles}
