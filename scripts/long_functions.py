"""List the functions longer than issue 13's rule: more than 80 lines of body, docstring not counted.

    python scripts/long_functions.py                 # kinlog/, limit 80
    python scripts/long_functions.py --limit 60 kinlog/stages tests

Each line: ``path:line name body=N total=M args=K`` (body: first to last line of the body
without its docstring; total: the whole ``def`` with decorators left out; args: parameters
including keyword-only ones). Exit 1 when any function is over the limit, 0 otherwise.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines from the first statement after the docstring to the end of the function."""
    body = node.body
    first = body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        body = body[1:]
    if not body:
        return 0
    return (node.end_lineno or node.lineno) - body[0].lineno + 1


def long_functions(paths: list[Path], limit: int) -> Iterator[str]:
    """One line per function of the ``.py`` files under ``paths`` whose body exceeds ``limit`` lines."""
    for top in paths:
        for path in sorted(top.rglob("*.py")) if top.is_dir() else [top]:
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and body_lines(node) > limit:
                    a = node.args
                    n_args = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
                    total = (node.end_lineno or node.lineno) - node.lineno + 1
                    yield f"{path}:{node.lineno} {node.name} body={body_lines(node)} total={total} args={n_args}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="*", type=Path, default=[ROOT / "kinlog"])
    ap.add_argument("--limit", type=int, default=80, help="most body lines allowed (default 80)")
    args = ap.parse_args(argv)
    found = list(long_functions(args.paths, args.limit))
    for line in found:
        print(line)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
