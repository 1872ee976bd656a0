"""The package's shape: no import cycle between its modules, imports at the top of modules."""

from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fv_sb3"
LAZY_ALLOWED = {"matplotlib", "onnx", "onnxruntime", "ray", "scipy", "psycopg2", "PIL", "imageio", "imageio_ffmpeg",
                "torch.profiler", "optuna.visualization", "optuna.importance", "tensorboard", "rliable", "supersuit",
                "tqdm.rich"}
"""Optional or heavy dependencies a module may import inside the function that needs them."""
LAZY_MODULES = {"fv_sb3", "fv_sb3.machine", "fv_sb3.lifecycle"}
"""Modules that stay light by design and import the training stack only when called: ``import fv_sb3`` (its
``load_model``), ``fv_sb3.machine`` (the math mode is set before torch loads), ``fv_sb3.lifecycle`` (a worker's
first module, which guards it before anything heavy loads)."""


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


@functools.cache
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


# ---- the rooms: subpackages by concern, and the direction of their imports ----------------------------

ROOT_MODULES = {"fv_sb3", "fv_sb3.cli", "fv_sb3.inputs", "fv_sb3.io", "fv_sb3.lifecycle",
                "fv_sb3.machine", "fv_sb3.runtime", "fv_sb3.scheduler"}
"""The modules at the package root: shared helpers that import no room (``fv_sb3`` itself imports the
saved-model loader lazily, :data:`LAZY_MODULES`)."""
MAX_ROOT_MODULES = 8
ROOMS: dict[str, set[str]] = {
    "env": set(),
    "evaluation": {"env"},
    "marl": {"env"},
    "deploy": {"env", "marl"},
    "training": {"env", "marl", "evaluation", "deploy"},
    "tuning": {"env", "marl", "evaluation", "deploy", "training"},
    "study": {"env", "marl", "evaluation", "deploy", "training"},
    "analysis": {"env", "marl", "evaluation", "deploy", "training", "study"},
    "launch": {"env", "marl", "evaluation", "deploy", "training", "study", "tuning"},
    "dashboards": {"env", "marl", "evaluation", "deploy", "training", "study", "analysis", "tuning"},
    "data": {"env"},
    "commands": {"env", "marl", "evaluation", "deploy", "training", "study", "analysis", "tuning"},
}
"""Room -> the rooms it may import (every room may import the root modules). The direction:
``env`` <- ``evaluation``, ``marl`` <- ``deploy`` <- ``training`` <- ``tuning``, ``study`` <- ``analysis``,
``launch``; ``dashboards`` (TensorBoard views) reads training, analysis and tuning; ``commands`` (the
scripts' logic) reads every room but ``launch``, and no room reads it."""
DASHBOARDS_READ_BY = {"training", "analysis", "tuning"}
"""The only rooms that may import ``dashboards`` (the training callbacks, the study's reports, tuning's hooks)."""


def _room(module: str) -> str:
    return "root" if module in ROOT_MODULES else module.split(".")[1]


def test_the_root_holds_few_modules_and_every_other_module_lives_in_a_known_room():
    root = {m for m, p in MODULES.items() if p.parent == PACKAGE}
    assert root == ROOT_MODULES and len(root) <= MAX_ROOT_MODULES
    assert {_room(m) for m in MODULES} - {"root"} <= set(ROOMS), "a room missing from ROOMS"


@pytest.mark.parametrize("room", sorted(r for r in ROOMS if (PACKAGE / r / "__init__.py").exists()))
def test_each_room_says_what_it_holds_and_what_it_may_import(room):
    doc = ast.get_docstring(ast.parse((PACKAGE / room / "__init__.py").read_text())) or ""
    assert len(doc) > 80 and "may import" in doc, f"fv_sb3/{room}/__init__.py: a docstring naming what it may import"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_rooms(module):
    if module in LAZY_MODULES:
        pytest.skip("LAZY_MODULES")
    here = _room(module)
    allowed = {"root", here} if here == "root" else {"root", here, *ROOMS[here]}
    if here in DASHBOARDS_READ_BY:
        allowed.add("dashboards")
    wrong = sorted(d for d in _graph()[module] if _room(d) not in allowed)
    assert not wrong, f"{module} (room {here}) imports {wrong}; it may import the rooms {sorted(allowed)}"


def test_the_room_check_sees_a_known_edge():
    assert _room("fv_sb3.marl.saved_models") in ROOMS["deploy"]
    assert "fv_sb3.marl.saved_models" in _graph()["fv_sb3.deploy.model_policy"]


# ---- public names: one import path each, no private ones --------------------------------------------


def _defined(tree: ast.Module) -> set[str]:
    out = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                out |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
    return out


@pytest.mark.parametrize("module", sorted(m for m, p in MODULES.items() if p.name != "__init__.py"))
def test_all_lists_public_names_the_module_defines(module):
    """A module's ``__all__`` holds its own public names; a name is imported from where it is defined."""
    tree = ast.parse(MODULES[module].read_text())
    names = [v for n in tree.body if isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "__all__" for t in n.targets)
             for v in ast.literal_eval(n.value)]
    assert not [n for n in names if n.startswith("_")], f"{module}.__all__ lists private names"
    assert not set(names) - _defined(tree), f"{module}.__all__ re-exports {sorted(set(names) - _defined(tree))}"


def test_no_module_imports_a_private_name_of_another():
    found = []
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("fv_sb3"):
                found += [f"{module}: {node.module}.{a.name}" for a in node.names
                          if a.name.startswith("_") and not a.name.startswith("__")]
    assert not found, found


def test_the_drone_actor_module_loads_numpy_and_not_torch():
    code = ("import sys, fv_sb3.deploy.actor as a; a.DroneActor([([[1.0] * 3] * 16, [0.0] * 3)]).act([0.0] * 16); "
            "heavy = sorted(m for m in ('torch', 'stable_baselines3', 'gymnasium', 'pettingzoo') if m in sys.modules); "
            "assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=PACKAGE.parent, timeout=60)


# ---- the README's layout table is the tree ---------------------------------------------------------------


def test_the_readme_layout_table_names_every_room_and_root_module_and_nothing_that_is_not_there():
    readme = (PACKAGE.parent / "README.md").read_text()
    table = readme[readme.index("## Layout"):readme.index("## Documentation")]
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    named: set[str] = set()
    for row in rows:
        first, holds = row.split("|")[1], row.split("|")[2]
        paths = [p for p in first.split("`")[1::2]]
        base = paths[0].rsplit("/", 1)[0] if not paths[0].endswith("/") else paths[0].rstrip("/")
        for i, p in enumerate(paths):
            full = p.rstrip("/") if i == 0 or "/" in p else f"{base}/{p}".rstrip("/")
            named.add(full)
        if paths[0].startswith("fv_sb3/") and paths[0].endswith("/"):  # a room: the files it names are there
            named |= {f"{paths[0]}{f}".rstrip("/") for f in holds.split("`")[1::2]
                      if f.endswith((".py", "/")) and "/" not in f.rstrip("/")}
    missing_on_disk = sorted(p for p in named if not (PACKAGE.parent / p).exists())
    assert not missing_on_disk, f"the README's layout table names what is not in the tree: {missing_on_disk}"
    rooms = {f"fv_sb3/{p.name}" for p in PACKAGE.iterdir() if p.is_dir() and not p.name.startswith(("_", "."))}
    root = {f"fv_sb3/{p.name}" for p in PACKAGE.glob("*.py") if p.name != "__init__.py"}
    assert not (rooms | root) - named, f"the README's layout table leaves out {sorted((rooms | root) - named)}"
    for room in rooms - {"fv_sb3/data"}:
        files = {f"{room}/{p.name}" for p in (PACKAGE.parent / room).iterdir()
                 if (p.suffix == ".py" and p.name != "__init__.py") or (p.is_dir() and (p / "__init__.py").exists())}
        assert not {f.removesuffix("/") for f in files} - named, f"{room}: the table leaves out {sorted(files - named)}"


def test_the_api_page_lists_every_public_name_under_its_module():
    api = (PACKAGE.parent / "docs" / "api.md").read_text()
    sections = {s.split("`", 2)[1]: s for s in api.split("\n## ")[1:]}
    missing = []
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__" for t in node.targets):
                missing += [f"{module}.{n}" for n in ast.literal_eval(node.value) if f"- `{n}`" not in sections.get(module, "")]
    assert not missing, f"docs/api.md leaves out {missing}"


def test_the_api_page_is_what_its_script_writes():
    result = subprocess.run([sys.executable, str(PACKAGE.parent / "scripts" / "api_page.py"), "--check"])
    assert result.returncode == 0, "docs/api.md is stale: run python scripts/api_page.py"


# ---- short pieces -----------------------------------------------------------------------------------------

MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 700
MAX_SCRIPT_LINES = 300
SCRIPTS = sorted([*(PACKAGE.parent / "experiments").glob("*.py"), *(PACKAGE.parent / "hpo").glob("*.py")])


@pytest.mark.parametrize("path", [*MODULES.values(), *SCRIPTS], ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_no_function_is_longer_than_80_lines(path):
    long = [f"{f.name} ({f.end_lineno - f.lineno + 1} lines)" for f in ast.walk(ast.parse(path.read_text()))
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)) and f.end_lineno - f.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{path.name}: {long}"


def test_no_module_is_longer_than_700_lines_and_no_script_than_300():
    long = [f"{p.relative_to(PACKAGE.parent)} ({n})" for p in MODULES.values()
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES]
    long += [f"{p.relative_to(PACKAGE.parent)} ({n})" for p in SCRIPTS if (n := len(p.read_text().splitlines())) > MAX_SCRIPT_LINES]
    assert not long, long
