"""kinlog/cli/_coercion.py: str, Path and bool values converted without pydantic give exactly
what typer's own (pydantic) conversion gives, errors included."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer.main

from kinlog.cli import _coercion

pytestmark = pytest.mark.skipif(not _coercion.HAVE_INTERNALS, reason="this typer has no parameter internals")


def _command():
    import kinlog.cli.main as m

    m._load()
    return typer.main.get_command(m.app)


def test_every_plain_parameter_gets_the_direct_conversion() -> None:
    cmd = _command()
    assert _coercion.convert_without_pydantic(cmd) > 20
    run = cmd.commands["run"]
    kinds = {p.name: type(p._runtime_param).__name__ for p in run.params}
    assert kinds["pipeline"] == kinds["session"] == kinds["reference"] == "DirectParam"
    batch = {p.name: p._runtime_param for p in cmd.commands["batch"].params}
    assert batch["workers"] is None  # an int: typer's own conversion, built when used


@pytest.mark.parametrize("value", ["default", "/no/such/folder", ".", "pipelines/paper.toml", ""])
def test_the_same_values_as_typers_conversion(value) -> None:
    from typer._coercion import build_runtime_param

    cmd = _command()
    _coercion.convert_without_pydantic(cmd)
    ctx = cmd.commands["run"].context_class(cmd.commands["run"])
    for p in cmd.commands["run"].params:
        if type(p._runtime_param).__name__ != "DirectParam" or p.type_descriptor.annotation is bool:
            continue
        ours = p._runtime_param.coerce(value, param=p, ctx=ctx)
        theirs = build_runtime_param(p.type_descriptor).coerce(value, param=p, ctx=ctx)
        assert ours == theirs and type(ours) is type(theirs), (p.name, value)
        assert p._runtime_param.coerce(None, param=p, ctx=ctx) is None


def test_other_values_go_to_typers_conversion() -> None:
    cmd = _command()
    _coercion.convert_without_pydantic(cmd)
    p = next(p for p in cmd.commands["run"].params if p.name == "session")
    ctx = cmd.commands["run"].context_class(cmd.commands["run"])
    assert p._runtime_param.coerce(Path("x"), param=p, ctx=ctx) == Path("x")
    with pytest.raises(typer.BadParameter):
        p._runtime_param.coerce(3.5, param=p, ctx=ctx)  # not a path: typer's converter refuses it
