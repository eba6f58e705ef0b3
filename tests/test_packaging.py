"""pyproject.toml against the code: the version in one place, and run-time dependencies that are
exactly the third-party packages kinlog imports (optional ones in an extra)."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib

import pytest

import kinlog
from tests.conftest import REPO

PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def _dist(requirement: str) -> str:
    """Normalized distribution name of a requirement string ("rerun-sdk>=0.41" -> "rerun_sdk")."""
    name = re.match(r"[A-Za-z0-9._-]+", requirement)
    assert name, requirement
    return re.sub(r"[-_.]+", "_", name.group(0)).lower()


def _imported_top_level() -> set[str]:
    """Top-level names of every module kinlog imports: import statements and the literal names
    given to ``importlib.import_module`` (the optional device SDKs), stdlib and kinlog aside."""
    names: set[str] = set()
    for path in (REPO / "kinlog").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                  and node.func.attr == "import_module" and node.args
                  and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
                names.add(node.args[0].value.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != "kinlog"}


def _distributions_of(module: str) -> set[str]:
    """Normalized distributions that provide a top-level module (its own name when not installed)."""
    found = importlib.metadata.packages_distributions().get(module)
    return {_dist(d) for d in found} if found else {_dist(module)}


def test_version_is_written_once():
    assert "version" not in PROJECT and "version" in PROJECT["dynamic"]
    assert importlib.metadata.version("kinlog") == kinlog.__version__


def test_licence_is_an_spdx_expression_with_its_text():
    assert PROJECT["license"] == "Apache-2.0"
    for name in PROJECT["license-files"]:
        assert (REPO / name).read_text().lstrip().startswith("Apache License")


@pytest.mark.slow  # maps every import of the package to its distribution (~8 s)
def test_dependencies_are_exactly_what_kinlog_imports():
    required = {_dist(r) for r in PROJECT["dependencies"]}
    extras = {_dist(r) for k, reqs in PROJECT["optional-dependencies"].items() if k != "dev" for r in reqs}
    provided = {m: _distributions_of(m) for m in _imported_top_level()}
    undeclared = sorted(m for m, dists in provided.items() if not dists & (required | extras))
    assert not undeclared, f"imported but not declared in [project] dependencies or an extra: {undeclared}"
    imported = set().union(*provided.values())
    unused = sorted(required - imported)
    assert not unused, f"declared run-time dependencies that kinlog never imports: {unused}"
