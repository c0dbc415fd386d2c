"""Data flows down the layers (docs/architecture.md): no module imports from a layer above its own,
and no two modules import each other, directly or round a circle. Imports inside functions count too:
a lazy import that runs up is still an arrow up."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "demolearn"
LAYERS = ("errors,progress,fileio,configs", "envs", "data", "demos,models", "algos", "train", "study", "demo,cli")
"""Lowest first; names in one layer may import each other (`demos` and `models` never do)."""
RANK = {name: i for i, group in enumerate(LAYERS) for name in group.split(",")}


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = p.relative_to(PKG.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imports(path: Path, name: str, known: set[str]) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert not node.level, f"{path}: write imports as `from demolearn...`, not relative"
            base = node.module or ""
            targets = [base, *(f"{base}.{a.name}" for a in node.names)]
        else:
            continue
        found.update(t for t in targets if t in known and t != name)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: _imports(p, m, set(mods)) for m, p in mods.items()}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "demolearn"


def test_no_import_runs_up() -> None:
    up = [
        f"{m} -> {t}"
        for m, targets in _graph().items()
        for t in targets
        if _layer(m) in RANK and _layer(t) in RANK and RANK[_layer(t)] > RANK[_layer(m)]
    ]
    assert not up, "imports running up the layers:\n" + "\n".join(sorted(up))


def test_every_layer_is_declared() -> None:
    undeclared = sorted({_layer(m) for m in _modules()} - set(RANK) - {"demolearn"})
    assert not undeclared, f"add these to LAYERS and to docs/architecture.md: {undeclared}"


def test_no_import_circle() -> None:
    graph = _graph()
    state: dict[str, int] = {}
    circles: list[str] = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                circles.append(" -> ".join([*path[path.index(t) :], t]))
            elif t not in state:
                visit(t, [*path, t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    # a package's __init__ importing its own submodule is not a circle for this rule
    circles = [c for c in circles if not all(part.startswith(c.split(" -> ")[0]) for part in c.split(" -> "))]
    assert not circles, "import circles:\n" + "\n".join(circles)
