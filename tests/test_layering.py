"""The layering of STYLE.md, checked: stages are pure numpy (no mcap, rerun, kinlog.io/viz/tasks/cli),
io never imports rerun, every package imports only the layers below it (the contract of
pyproject.toml's ``[tool.importlinter]``, which ``lint-imports`` also checks in CI), no kinlog
module is imported by a name string, and nothing in the library prints."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "kinlog"
# modules that load a documented optional third-party device SDK by name (pykinect_azure,
# pykinect2: they exist on the capture PC only)
SDK_LOADERS = {"kinlog/adapters/capture/azure.py", "kinlog/adapters/capture/kinect2.py"}

FORBIDDEN = {
    "stages": ("mcap", "mcap_protobuf", "rerun", "kinlog.io", "kinlog.viz", "kinlog.tasks", "kinlog.cli",
               "kinlog.report", "kinlog.pipeline", "typer", "rich"),
    "metrics": ("mcap", "mcap_protobuf", "rerun", "kinlog.io", "kinlog.viz", "kinlog.tasks", "kinlog.cli", "typer"),
    "io": ("rerun", "kinlog.stages", "kinlog.viz", "kinlog.cli", "typer"),
}


def _imports(path: Path, module: str = "") -> list[str]:
    """Every module ``path`` imports, anywhere in it (function-local imports too); relative
    imports resolved against ``module`` (the file's dotted name) when it is given."""
    tree = ast.parse(path.read_text(), filename=str(path))
    # type-only imports (``if TYPE_CHECKING:``) are not dependencies at run time (as import-linter's
    # exclude_type_checking_imports)
    skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
            for n in ast.walk(node)}
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append(node.module)
        elif isinstance(node, ast.ImportFrom) and node.level and module:
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            out.append(".".join([*base, *([node.module] if node.module else [])]))
    return out


def _module_name(path: Path, pkg: Path) -> str:
    parts = path.relative_to(pkg.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def contract_layers(pyproject: Path = REPO / "pyproject.toml") -> list[list[str]]:
    """The layers contract of ``[tool.importlinter]``, top first; a layer's ``|`` siblings are independent."""
    contracts = tomllib.loads(pyproject.read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c["layers"] for c in contracts if c["type"] == "layers")
    return [[m.strip() for m in layer.split("|")] for layer in layers]


def _place(module: str, layers: list[list[str]]) -> tuple[int, str] | None:
    for i, layer in enumerate(layers):
        for m in layer:
            if module == m or module.startswith(m + "."):
                return i, m
    return None


def layer_violations(pkg: Path, layers: list[list[str]]) -> list[str]:
    """Imports of a higher layer or of an independent sibling, in every module under ``pkg``
    (a package folder; its own name is the root of ``layers``' names)."""
    bad = []
    for f in sorted(pkg.rglob("*.py")):
        mod = _module_name(f, pkg)
        src = _place(mod, layers)
        if src is None:
            continue
        for imp in _imports(f, mod):
            dst = _place(imp, layers)
            if dst is not None and (dst[0] < src[0] or (dst[0] == src[0] and dst[1] != src[1])):
                bad.append(f"{f.relative_to(pkg.parent)} ({src[1]}) imports {imp} ({dst[1]})")
    return bad


def name_string_imports(pkg: Path, allowed: set[str] = frozenset()) -> list[str]:
    """Calls of ``importlib.import_module`` / ``import_module`` / ``__import__`` under ``pkg``:
    all of them, except in ``allowed`` files (paths relative to the package's parent) whose
    argument is a literal name outside ``kinlog``."""
    bad = []
    for f in sorted(pkg.rglob("*.py")):
        rel = f.relative_to(pkg.parent).as_posix()
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            if not isinstance(node, ast.Call):
                continue
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else ""
            if name not in ("import_module", "__import__"):
                continue
            arg = node.args[0] if node.args else None
            literal = isinstance(arg, ast.Constant) and isinstance(arg.value, str)
            if rel in allowed and literal and not arg.value.startswith("kinlog"):  # type: ignore[union-attr]
                continue
            bad.append(f"{rel}:{node.lineno}")
    return bad


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports(layer):
    bad = []
    for f in sorted((PKG / layer).rglob("*.py")):
        for mod in _imports(f):
            if any(mod == x or mod.startswith(x + ".") for x in FORBIDDEN[layer]):
                bad.append(f"{f.relative_to(PKG.parent)} imports {mod}")
    assert not bad, "\n".join(bad)


def test_no_print_in_library():
    bad = []
    for f in sorted(PKG.rglob("*.py")):
        if "cli" in f.relative_to(PKG).parts or f.name.endswith("_pb2.py"):
            continue
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                bad.append(f"{f.relative_to(PKG.parent)}:{node.lineno}")
    assert not bad, "print() outside kinlog/cli: " + ", ".join(bad)


def test_every_package_imports_only_lower_layers():
    layers = contract_layers()
    listed = {m for layer in layers for m in layer}
    packages = {f"kinlog.{p.name}" for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert packages <= listed, f"packages outside the layers contract: {sorted(packages - listed)}"
    assert not (bad := layer_violations(PKG, layers)), "\n".join(bad)


def test_no_kinlog_module_is_imported_by_a_name_string():
    bad = name_string_imports(PKG, SDK_LOADERS)
    assert bad == [], bad


def _package(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    for d in [root, *[p for p in root.rglob("*") if p.is_dir()]]:
        (d / "__init__.py").touch()
    return root


def test_checkers_find_planted_violations(tmp_path):
    layers = [["kinlog.cli"], ["kinlog.pipeline"], ["kinlog.report", "kinlog.viz"], ["kinlog.stages"]]
    pkg = _package(tmp_path / "kinlog", {
        "stages/good.py": "import numpy\n",
        "stages/up.py": "def f():\n    from kinlog.pipeline import runner\n",  # function-local, upward
        "report/side.py": "from kinlog.viz import x\n",  # an independent sibling
        "report/rel.py": "from ..cli import main\n",  # relative, upward
        "pipeline/down.py": "import kinlog.stages.good\n",  # downward: fine
        "viz/typed.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from kinlog.report import R\n",
        "cli/dyn.py": "import importlib\nm = importlib.import_module('kinlog.cli.x')\n",
        "stages/sdk.py": "import importlib\nm = importlib.import_module('vendor_sdk')\n",
    })
    found = layer_violations(pkg, layers)
    assert sorted(found) == sorted([
        "kinlog/stages/up.py (kinlog.stages) imports kinlog.pipeline (kinlog.pipeline)",
        "kinlog/report/side.py (kinlog.report) imports kinlog.viz (kinlog.viz)",
        "kinlog/report/rel.py (kinlog.report) imports kinlog.cli (kinlog.cli)",
    ])
    assert name_string_imports(pkg) == ["kinlog/cli/dyn.py:2", "kinlog/stages/sdk.py:2"]
    # an allowed SDK loader may name a third-party module, never a kinlog one
    assert name_string_imports(pkg, {"kinlog/stages/sdk.py", "kinlog/cli/dyn.py"}) == ["kinlog/cli/dyn.py:2"]


def test_contract_file_has_the_layers_of_style_md():
    top = [layer[0] for layer in contract_layers()[:3]]
    assert top == ["kinlog.cli", "kinlog.pipeline", "kinlog.report"]
