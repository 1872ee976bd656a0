"""Saved models: the module layout of the suite, loading and checking model files, the env settings a model carries."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fv_sb3"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """fv_sb3 module -> the fv_sb3 modules it imports anywhere in its file (functions included)."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # `from fv_sb3 import algorithms` imports the submodule; `from fv_sb3.x import f`, module x
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in files else node.module for a in node.names]
            graph[mod] |= {t for t in targets if t in files and t != mod}
    return graph


def test_fv_sb3_has_no_import_cycles():
    graph = _import_graph()
    assert {"fv_sb3.train", "fv_sb3.deploy", "fv_sb3.models"} <= set(graph)
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            assert state.get(n) != 1, "import cycle: " + " -> ".join([*path, m, n][path.index(n) if n in path else 0:])
            if n not in state:
                visit(n, [*path, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_model_loading_lives_in_one_module_that_train_and_deploy_share():
    graph = _import_graph()
    assert "fv_sb3.models" in graph["fv_sb3.train"] and "fv_sb3.models" in graph["fv_sb3.deploy"]
    assert "fv_sb3.train" not in graph["fv_sb3.deploy"]
    import fv_sb3.deploy
    import fv_sb3.models
    import fv_sb3.train

    assert fv_sb3.train.load_model is fv_sb3.models.load_model is fv_sb3.deploy.load_model
