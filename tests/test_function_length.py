"""No function in kinlog longer than 80 lines (issue 13).

A function's length is its body without the docstring: from its first statement after the
docstring to its last line, blank lines and comments included (decorators and the signature
are not counted). Nested functions and methods count on their own (and inside their parent).
"""

from __future__ import annotations

import ast
from pathlib import Path

import kinlog

MAX_LINES = 80
PACKAGE = Path(kinlog.__file__).parent



def body_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of ``fn``'s body without its docstring (0 for a docstring-only body)."""
    body = fn.body
    first = body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        if len(body) == 1:
            return 0
        first = body[1]
    assert fn.end_lineno is not None
    return fn.end_lineno - first.lineno + 1


def function_lengths(source: str) -> dict[str, int]:
    """Qualified name (``Class.method``, ``outer.inner``) -> body lines, every function of a module."""
    out: dict[str, int] = {}

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{prefix}{child.name}"
                out[name] = max(out.get(name, 0), body_lines(child))
                visit(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return out


def long_functions() -> dict[str, int]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        for name, n in function_lengths(path.read_text(encoding="utf-8")).items():
            if n > MAX_LINES:
                out[f"{rel}::{name}"] = n
    return out


def test_body_lines_by_hand() -> None:
    src = (
        "def f():\n"
        '    """Doc\n    string."""\n'
        "    a = 1\n"
        "\n"
        "    # a comment\n"
        "    return a\n"
        "class C:\n"
        "    def m(self):\n"
        "        def inner():\n"
        "            pass\n"
        "        return inner\n"
        "def g():\n"
        '    """Only a docstring."""\n'
    )
    assert function_lengths(src) == {"f": 4, "C.m": 3, "C.m.inner": 1, "g": 0}


def test_no_function_is_longer_than_80_lines() -> None:
    long = long_functions()
    assert not long, f"split these along their steps (body lines without the docstring > {MAX_LINES}): {long}"

