"""The package's shape: no import cycle between its modules, imports at the top of modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fv_sb3"
LAZY_ALLOWED = {"matplotlib", "onnx", "onnxruntime", "ray", "scipy", "psycopg2", "PIL", "imageio", "imageio_ffmpeg",
                "torch.profiler", "optuna.visualization", "optuna.importance", "tensorboard", "rliable", "supersuit",
                "tqdm.rich"}
"""Optional or heavy dependencies a module may import inside the function that needs them."""
LAZY_MODULES = {"fv_sb3"}
"""``import fv_sb3`` stays light: its ``load_model`` imports the training stack when called."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(module imported, whether at the module's top level) for every import statement of ``path`` that runs
    (imports under ``if TYPE_CHECKING:`` are for the type checker only, and left out)."""
    tree = ast.parse(path.read_text())
    type_only = {id(n) for node in tree.body if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
                 for n in ast.walk(node)}
    in_function = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                   for n in ast.walk(f)}
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if id(node) in type_only:
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) not in in_function) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            for a in node.names:  # `from fv_sb3.marl import fast` imports the module fv_sb3.marl.fast
                sub = f"{base}.{a.name}"
                out.append((sub if sub in MODULES else base, id(node) not in in_function))
    return out


def _graph() -> dict[str, set[str]]:
    return {m: {i for i, _ in _imports(p) if i in MODULES and i != m} for m, p in MODULES.items()}


def test_the_package_has_no_import_cycle():
    graph, cycles = _graph(), []
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if n == m.rpartition(".")[0] or m.startswith(n + "."):
                continue  # a submodule importing its own package: Python initialises the package first
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, [*stack, n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_are_at_the_top_of_the_module(module):
    """Inside a function only optional or heavy dependencies (:data:`LAZY_ALLOWED`)."""
    if module in LAZY_MODULES:
        pytest.skip(f"{module} imports the training stack lazily by design (LAZY_MODULES)")
    inner = [name for name, at_top in _imports(MODULES[module]) if not at_top]
    late = [n for n in inner if not any(n == a or n.startswith(a + ".") for a in LAZY_ALLOWED)]
    assert not late, f"{module} imports inside functions: {sorted(set(late))}"


def test_the_graph_sees_known_edges():
    """The checks above read real imports (a parser that found none would pass them)."""
    graph = _graph()
    assert "fv_sb3.env.config" in graph["fv_sb3.env.fieldvision"]
    assert "fv_sb3.marl.fast.flat_adam" in graph["fv_sb3.marl.fast.algorithms"]
    assert "fv_sb3.marl.algorithms" in graph["fv_sb3.marl.fast.algorithms"]
