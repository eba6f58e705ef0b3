"""The generated protobuf modules match schemas/*.proto (regenerate: make schemas)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from tests.conftest import REPO


def test_generated_modules_match_proto():
    if importlib.util.find_spec("grpc_tools") is None:
        pytest.skip("grpcio-tools not installed (pip install -e '.[dev]')")
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "gen_schemas.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_every_proto_message_is_in_the_module():
    from kinlog.schemas import kinlog_pb2

    text = (REPO / "schemas" / "kinlog.proto").read_text()
    names = [line.split()[1] for line in text.splitlines() if line.startswith("message ")]
    assert names and set(names) == set(kinlog_pb2.DESCRIPTOR.message_types_by_name)


def test_type_stub_declares_every_field_of_every_message():
    import ast

    from kinlog.schemas import kinlog_pb2

    stub = ast.parse((REPO / "kinlog" / "schemas" / "kinlog_pb2.pyi").read_text())
    declared = {node.name: {a.target.id for a in node.body if isinstance(a, ast.AnnAssign)
                            and isinstance(a.target, ast.Name)}
                for node in stub.body if isinstance(node, ast.ClassDef)}
    for name, desc in kinlog_pb2.DESCRIPTOR.message_types_by_name.items():
        assert name in declared, f"kinlog_pb2.pyi has no class {name} (make schemas)"
        assert {f.name for f in desc.fields} <= declared[name], name
