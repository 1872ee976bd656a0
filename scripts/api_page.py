"""Write ``docs/api.md``: every public name of the package under its module, with its docstring's first line.

    python scripts/api_page.py            # rewrite docs/api.md
    python scripts/api_page.py --check    # exit 1 if docs/api.md is not what this script writes

Reads the source only (``ast``): nothing is imported, so it runs without the training stack.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "fv_sb3"
PAGE = ROOT / "docs" / "api.md"
HEAD = """# Public API

Every public name of the package, module by module: what each module's `__all__` exports, with the first
line of its docstring. Import each name from the module it is listed under (one import path per name);
`fv_sb3.env` and `fv_sb3.tuning` also export their rooms' main names from the package itself.
"""


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def first_line(doc: str | None) -> str:
    """The docstring's first paragraph on one line, without its final full stop."""
    return " ".join((doc or "").strip().split("\n\n", 1)[0].split()).rstrip(".")


def exported(tree: ast.Module) -> list[str]:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__" for t in node.targets):
            return list(ast.literal_eval(node.value))
    return []


def docs_of(tree: ast.Module) -> dict[str, str]:
    """The docstring of each top-level def and class, and of each constant (the string literal after it)."""
    out: dict[str, str] = {}
    body = tree.body
    for i, node in enumerate(body):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out[node.name] = first_line(ast.get_docstring(node))
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            nxt = body[i + 1] if i + 1 < len(body) else None
            doc = (nxt.value.value if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                   and isinstance(nxt.value.value, str) else "")
            for t in targets:
                if isinstance(t, ast.Name):
                    out[t.id] = first_line(doc)
    return out


def page() -> str:
    paths = sorted(PACKAGE.rglob("*.py"), key=lambda p: (p.parent != PACKAGE, module_name(p)))
    parts = [HEAD]
    for path in paths:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = exported(tree)
        if not names:
            continue
        docs = docs_of(tree)
        lines = [f"## `{module_name(path)}`", "", " ".join((ast.get_docstring(tree) or "").strip().split("\n\n", 1)[0].split()), ""]
        lines += [f"- `{n}`" + (f": {docs[n]}" if docs.get(n) else "") for n in sorted(names, key=str.lower)]
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="compare with docs/api.md instead of writing it")
    a = p.parse_args()
    text = page()
    if a.check:
        sys.exit(0 if PAGE.read_text(encoding="utf-8") == text else 1)
    PAGE.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
